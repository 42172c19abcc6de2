"""Formation diagrams rewired the way users rewire them, for the tests that draw or simulate them."""

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, ConstantVectorSource

from flexform_drake.sim.diagram import add_formation


def push_through_adder(scenario, arm, push=0.3, extra=None):
    """controller -> sum_<arm> -> plant for arm ``arm`` (0-based), a constant ``push`` (N m on each
    active joint) as the sum's second input; ``extra(builder, handles)`` adds more before the build."""
    builder = DiagramBuilder()
    handles = add_formation(builder, scenario)
    controller, plant = handles.controllers[arm], handles.plants[arm]
    size = scenario.manipulators[arm].num_active
    builder.Disconnect(controller.GetOutputPort("actuation"), plant.GetInputPort("actuation"))
    adder = builder.AddNamedSystem(f"sum_{arm + 1}", Adder(2, size))
    source = builder.AddNamedSystem("push", ConstantVectorSource(np.full(size, push)))
    builder.Connect(controller.GetOutputPort("actuation"), adder.get_input_port(0))
    builder.Connect(source.get_output_port(), adder.get_input_port(1))
    builder.Connect(adder.get_output_port(), plant.GetInputPort("actuation"))
    if extra is not None:
        extra(builder, handles)
    return handles.build(builder)
