"""The compiled twin checked against its interpreted diagram: derivatives at random states."""

import numpy as np

from flexform_drake.sim.compile import compile_formation


def twin_of(handles):
    twin = compile_formation(handles)
    assert twin is not None, "the twin should compile here"
    return twin


def random_state(num_states, rng):
    return rng.uniform(-np.pi, np.pi, num_states) * rng.uniform(0.2, 1.0, num_states)


def assert_derivatives_equal(handles, rng, samples=4, time=0.0):
    """The twin's ẋ equals the diagram's at ``samples`` random states at ``time`` (s); returns the twin."""
    twin = twin_of(handles)
    context = handles.diagram.CreateDefaultContext()
    twin_context = twin.diagram.CreateDefaultContext()
    context.SetTime(time)
    twin_context.SetTime(time)
    for _ in range(samples):
        x = random_state(context.num_continuous_states(), rng)
        context.SetContinuousState(x)
        twin.system.GetMyMutableContextFromRoot(twin_context).SetContinuousState(x)
        expected = handles.diagram.EvalTimeDerivatives(context).CopyToVector()
        actual = twin.diagram.EvalTimeDerivatives(twin_context).CopyToVector()
        scale = max(1.0, float(np.max(np.abs(expected))))
        np.testing.assert_allclose(actual, expected, rtol=0, atol=1e-12 * scale)
    return twin
