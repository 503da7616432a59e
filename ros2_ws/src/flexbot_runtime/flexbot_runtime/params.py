"""Parameter descriptors with ranges, shared by the nodes.

A range in the descriptor is the ROS way to bound a parameter: rclpy checks it on the
overrides a node starts with (an out-of-range value raises InvalidParameterValueException,
which flexbot_runtime.spinning.start_or_exit_code turns into one FATAL line and exit 2) and on
every later ``ros2 param set`` (refused with the reason), and ``ros2 param describe`` shows it.
"""
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor


def describe(text, low=None, high=None, **kw):
    """ParameterDescriptor with ``description=text`` (and ``kw``, e.g. read_only). With
    ``low`` and ``high`` (inclusive) it gets an integer range when both are ints, else a
    floating-point range, and the description names the range."""
    if (low is None) != (high is None):
        raise ValueError('describe: give both low and high, or neither')
    if low is not None:
        if not low <= high:
            raise ValueError(f'describe: low {low!r} > high {high!r}')
        if isinstance(low, int) and isinstance(high, int):
            kw['integer_range'] = [IntegerRange(from_value=low, to_value=high, step=1)]
        else:
            kw['floating_point_range'] = [FloatingPointRange(
                from_value=float(low), to_value=float(high), step=0.0)]
        text = f'{text} (range {low} .. {high})'
    return ParameterDescriptor(description=text, **kw)
