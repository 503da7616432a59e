"""flexbot_runtime.params.describe: the ranges reach rclpy's checks."""
import pytest
import rclpy
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from flexbot_runtime.params import describe


@pytest.fixture
def ctx():
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)


def test_a_float_range_refuses_a_set_outside_it_and_keeps_the_value(ctx):
    node = Node('params_probe', context=ctx)
    try:
        node.declare_parameter('timeout', 10.0, describe('a timeout [s]', 0.1, 60.0))
        assert not node.set_parameters([Parameter('timeout', value=-1.0)])[0].successful
        assert node.get_parameter('timeout').value == 10.0
        assert node.set_parameters([Parameter('timeout', value=60.0)])[0].successful  # inclusive
        d = node.describe_parameter('timeout')
        assert d.floating_point_range[0].from_value == 0.1 and '0.1 .. 60.0' in d.description
    finally:
        node.destroy_node()


def test_an_int_range_and_a_start_override_outside_it(ctx):
    node = Node('params_probe2', context=ctx, parameter_overrides=[Parameter('n', value=0)])
    try:
        with pytest.raises(InvalidParameterValueException):
            node.declare_parameter('n', 20, describe('samples', 2, 1000))
    finally:
        node.destroy_node()
    assert describe('x', 1, 5).integer_range[0].to_value == 5
    assert not describe('x', 1, 5).floating_point_range


def test_bad_ranges_are_refused():
    with pytest.raises(ValueError):
        describe('x', 1.0)
    with pytest.raises(ValueError):
        describe('x', 2.0, 1.0)
