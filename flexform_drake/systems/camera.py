"""The motion-tracking camera of one arm as a Drake Diagram: noise, sampling and delay."""

from __future__ import annotations

import numpy as np
from pydrake.common import RandomDistribution, RandomGenerator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Adder, Gain, LinearSystem, PassThrough, RandomSource

from flexform_drake.scenario.disturbances import Disturbances


class Camera(Diagram):
    """The motion-tracking camera that shows arm j to its neighbours, with its non-idealities.

    Ports:
        camera_measurement (input, 4, m): the true [x_end, x_mid] of arm j (from the plant).
        measurement (output, 4, m): what j's neighbours receive.

    Inside, each stage only when switched on, in this order: ``noise`` (RandomSource, standard
    normal, redrawn every 1/noise_rate s) scaled by ``noise_gain`` (Gain, std in m) and added by
    ``add_noise`` (Adder); then either ``sample`` (a zero-order hold at camera_rate: frame k, taken at
    t_k = k / rate, is seen on [t_k, t_k+1)) or, with a delay, ``delay`` (a delay line at
    camera_rate: frame k is seen on [t_k + delay, t_k+1 + delay)). The hold and the delay line are
    discrete LinearSystems (x⁺ = A x + B u with 0/1 entries: bit for bit Drake's ZeroOrderHold and
    DiscreteTimeDelay) because those take a default state: ``initial_measurement`` (the arm rested
    at q(0) before t = 0), so the neighbours never see a zero measurement, also in a fresh context.
    ``set_initial_state`` seeds the noise (pydrake's RandomSource takes no default seed) and fills
    the hold and the delay line.
    """

    def __init__(self, disturbances: Disturbances, seed: int, initial_measurement=None):
        Diagram.__init__(self)
        self.disturbances = d = disturbances
        self.seed = int(seed)
        builder = DiagramBuilder()
        self._noise = self._sample = self._delay = None
        entry = builder.AddNamedSystem("input", PassThrough(4)) if d.camera_noise == 0 else None
        if d.camera_noise > 0:
            self._noise = builder.AddNamedSystem(
                "noise", RandomSource(RandomDistribution.kGaussian, 4, 1.0 / d.noise_rate))
            gain = builder.AddNamedSystem("noise_gain", Gain(d.camera_noise, 4))
            entry = builder.AddNamedSystem("add_noise", Adder(2, 4))
            builder.Connect(self._noise.get_output_port(), gain.get_input_port())
            builder.Connect(gain.get_output_port(), entry.get_input_port(1))
        builder.ExportInput(entry.get_input_port(0), "camera_measurement")
        out = entry.get_output_port()
        if d.delay_steps:
            # The delay line samples its input every period itself and outputs the frame taken
            # delay_steps periods earlier (a hold in front of it would add one more period).
            self._delay = builder.AddNamedSystem("delay", _delay_line(1.0 / d.camera_rate, d.delay_steps,
                                                                      initial_measurement))
            builder.Connect(out, self._delay.get_input_port())
            out = self._delay.get_output_port()
        elif d.camera_rate is not None:
            self._sample = builder.AddNamedSystem("sample", _delay_line(1.0 / d.camera_rate, 0, initial_measurement))
            builder.Connect(out, self._sample.get_input_port())
            out = self._sample.get_output_port()
        builder.ExportOutput(out, "measurement")
        builder.BuildInto(self)

    def set_initial_state(self, context, measurement) -> None:
        """Seeds the noise and fills the hold and delay line of this camera's ``context``."""
        measurement = np.asarray(measurement, dtype=float)
        if self._noise is not None:
            sub = self.GetMutableSubsystemContext(self._noise, context)
            self._noise.SetRandomContext(sub, RandomGenerator(self.seed))
        if self._sample is not None:
            self.GetMutableSubsystemContext(self._sample, context).SetDiscreteState(measurement)
        if self._delay is not None:
            sub = self.GetMutableSubsystemContext(self._delay, context)
            sub.SetDiscreteState(np.tile(measurement, self.disturbances.delay_steps + 1))


def _delay_line(period: float, steps: int, initial=None, size: int = 4) -> LinearSystem:
    """Frames of ``size`` taken every ``period`` s, output ``steps`` periods late (0: a zero-order hold).

    State [f_0, ..., f_steps], oldest first; each update shifts it and appends the input; the output
    is f_0 (as Drake's DiscreteTimeDelay; with steps = 0, as its ZeroOrderHold). Default state: every
    frame ``initial`` (zeros if None).
    """
    n = (steps + 1) * size
    A = np.zeros((n, n))
    A[:-size, size:] = np.eye(n - size)
    B = np.zeros((n, size))
    B[-size:] = np.eye(size)
    C = np.zeros((size, n))
    C[:, :size] = np.eye(size)
    line = LinearSystem(A, B, C, np.zeros((size, size)), period)
    if initial is not None:
        line.configure_default_state(np.tile(np.asarray(initial, dtype=float), steps + 1))
    return line

