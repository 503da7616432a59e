"""Remapping a per-sample topic (issue 9 item 3): the fast path publishes on the resolved name.

`--ros-args -r /flexbot/motor/encoders:=/x` on the sim moves its encoder stream to /x; a servo
remapped the same way answers it and the lockstep keeps stepping. In the composed stack (one
context with the remap) the recorder's in-process taps record the stream under /x.
"""
import time

import pytest
from sensor_msgs.msg import JointState

from harness import wait_for

pytest.importorskip('flexbot_sim.sim_node')

from flexbot_control.servo_node import ServoLoop  # noqa: E402
from flexbot_runtime.codecs import JointStateCodec  # noqa: E402
from flexbot_runtime.qos import STREAM_QOS  # noqa: E402
from flexbot_sim.sim_node import SimNode  # noqa: E402

NAMES = [f'joint_{i}' for i in range(1, 7)]
REMAP = ['--ros-args', '-r', '/flexbot/motor/encoders:=/x']


def probe(graph, topic):
    got = []
    node = graph.create_node('probe_' + topic.strip('/').replace('/', '_'))
    node.create_subscription(JointState, topic, got.append, STREAM_QOS, raw=True)
    return got


def test_remapped_sim_and_servo_keep_the_lockstep(graph):
    on_x, on_literal = probe(graph, '/x'), probe(graph, '/flexbot/motor/encoders')
    sim = graph.add(SimNode(context=graph.context, cli_args=REMAP))
    assert sim.p_enc.topic_name == '/x'
    wait_for(lambda: len(on_x) > 20, 20, 'encoder samples on /x')
    codec = JointStateCodec(NAMES)
    s = codec.decode(on_x[-1])            # the sim's samples, by value
    assert s.position.shape == (6,) and (s.sec, s.nanosec) != (0, 0)
    assert sim.free_running                # no servo yet: streaming on the wall clock
    servo = graph.add(ServoLoop(context=graph.context, cli_args=REMAP))
    assert [sp.topic_name for sp in servo.sample_publishers] == ['/flexbot/motor/command']
    # the remapped servo answers /x: the sim leaves the wall clock for the lockstep ...
    wait_for(lambda: not sim.free_running and servo.samples > 100, 30,
             'the lockstep with the remapped servo')
    # ... and keeps stepping on its commands, nothing missed, late or rejected
    k0, n0, missing0 = sim.k, servo.samples, sim.missing
    time.sleep(1.0)
    assert sim.k - k0 > 200, 'the lockstep stalled'
    assert servo.samples - n0 > 200
    assert not sim.free_running and sim.missing == missing0
    assert sim.rejected == 0 and servo.undecodable == 0
    assert on_literal == [], 'samples on the literal topic name: the remap was ignored'


def test_stack_records_the_remapped_stream_through_taps(ros_env, tmp_path):
    """One context with the remap (as `ros2 run flexbot_control stack --ros-args -r ...`):
    the direct coupling's recorder taps follow the resolved name."""
    import rclpy
    from rclpy.experimental import EventsExecutor

    from flexbot_control import stack
    ctx = rclpy.Context()
    rclpy.init(args=['stack'] + REMAP, context=ctx, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    out = tmp_path / 'remap.mcap'
    nodes, sup = stack.build_stack(context=ctx, record=out)
    sim, loop, rec = nodes
    executor = EventsExecutor(context=ctx)
    try:
        assert sim.p_enc.topic_name == '/x'
        assert len(sim.p_enc.taps) == 1                   # the recorder's tap
        for n in nodes:
            executor.add_node(n)
        end = time.monotonic() + 20
        while rec.topic_counts().get('/x', 0) < 200:
            executor.spin_once(timeout_sec=0.01)
            assert time.monotonic() < end, f'recorded: {rec.topic_counts()}'
        _, counts = rec.stop_recording()
    finally:
        executor.shutdown()
        for n in [sup] + nodes:
            n.destroy_node()
        ctx.try_shutdown()
    assert counts['/x'] >= 200
    assert '/flexbot/motor/encoders' not in counts
    assert counts['/flexbot/motor/command'] > 0          # the servo's tap, by its own name
