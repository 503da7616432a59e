"""Record a composed-stack iteration; read the bare .mcap with rosbags' AnyReader.

Every message of every topic deserialises with the types taken from the file alone (the custom
flexbot_msgs types included), and what was recorded is exactly what was published: for the
per-sample topics the recorded CDR bytes equal the published bytes, message for message, from
the recorder's first message on (no gap, nothing reordered); other messages decode to the
published values.
"""
import collections
import threading
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('flexbot_msgs.srv')
stack = pytest.importorskip('flexbot_control.stack')

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.experimental import EventsExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402

from flexbot_control.bag import schema  # noqa: E402
from flexbot_control.bag.recorder_node import Recorder  # noqa: E402
from harness import allocate_domain_id as domain_id  # tests/harness.py (pytest.ini pythonpath)

SAMPLE_TOPICS = ['/flexbot/motor/encoders', '/flexbot/imu', '/flexbot/load/joint_states',
                 '/flexbot/load/tool_pose', '/clock', '/flexbot/motor/command']



def same_values(ros_msg, rb_msg):
    for name in ros_msg.get_fields_and_field_types():
        a, b = getattr(ros_msg, name), getattr(rb_msg, name)
        if hasattr(a, 'get_fields_and_field_types'):
            same_values(a, b)
        elif isinstance(a, list) and a and hasattr(a[0], 'get_fields_and_field_types'):
            assert len(a) == len(b)
            for x, y in zip(a, b):
                same_values(x, y)
        elif isinstance(a, (list, tuple, np.ndarray)) or type(a).__name__ == 'array':
            np.testing.assert_array_equal(np.asarray(list(a)), np.asarray(list(b)))
        else:
            assert a == b, name


@pytest.mark.parametrize('how', ['subscriptions', 'taps'])
def test_stack_iteration_recorded_completely(tmp_path, monkeypatch, how):
    """how: the recorder subscribes to every topic, or (as `stack` composes it with the
    direct coupling) takes the per-sample topics through in-process taps."""
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    from flexbot_control.servo_node import spin_supervisor
    from flexbot_msgs.srv import RunIteration, SetTrajectory
    out = tmp_path / 'stack.mcap'
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id())
    published = collections.defaultdict(list)
    nodes, sup = stack.build_stack(context=ctx, with_recorder=False)
    for node in nodes + [sup]:
        for pub in list(node.publishers):
            original = pub.publish

            def counting(msg, _orig=original, _topic=pub.topic_name):
                published[_topic].append(msg)
                return _orig(msg)
            pub.publish = counting
        # the per-sample topics go out as bytes through their SamplePublishers (not
        # Publisher.publish): count them with a tap, the API the recorder's taps use too
        for sp in getattr(node, 'sample_publishers', ()):
            sp.add_tap(published[sp.topic_name].append)
    rec = Recorder(context=ctx, parameter_overrides=[
        Parameter('output', value=str(out)), Parameter('discovery_period', value=0.05),
        Parameter('exclude', value=['^/rosout$', '^/parameter_events$'])])
    if how == 'taps':
        stack.tap_per_sample_topics(rec, nodes[:2])
    sup_exec, _ = spin_supervisor(sup, context=ctx)
    executor = EventsExecutor(context=ctx)
    for node in nodes + [rec]:
        executor.add_node(node)
    client = Node('bagtest_stack_client', context=ctx)
    cexec = SingleThreadedExecutor(context=ctx)
    cexec.add_node(client)
    cthread = threading.Thread(target=cexec.spin, daemon=True)
    cthread.start()

    def call(srv, name, req, timeout=60.0):
        cli = client.create_client(srv, name)
        end = time.monotonic() + 20
        while not cli.service_is_ready():
            executor.spin_once(timeout_sec=0.01)
            assert time.monotonic() < end, f'{name} not available'
        fut = cli.call_async(req)
        end = time.monotonic() + timeout
        while not fut.done():
            executor.spin_once(timeout_sec=0.01)
            assert time.monotonic() < end, f'no response from {name}'
        return fut.result()
    try:
        end = time.monotonic() + 20
        while not all(t in rec.topic_counts() for t in SAMPLE_TOPICS):
            executor.spin_once(timeout_sec=0.01)
            assert time.monotonic() < end, f'recorder topics: {rec.topic_counts()}'
        res = call(SetTrajectory, '/flexbot/servo/set_trajectory',
                   SetTrajectory.Request(task='step:joint_2'))
        assert res.success, res.message
        res = call(RunIteration, '/flexbot/servo/run_iteration', RunIteration.Request())
        assert res.success, res.message
        # let the result arrive: the recorder shares the executor with the loop, whose slices
        # queue a few hundred sample messages ahead of it
        end = time.monotonic() + 20
        while rec.topic_counts().get('/flexbot/servo/iteration', 0) < 1:
            executor.spin_once(timeout_sec=0.01)
            assert time.monotonic() < end, f'result not recorded: {rec.topic_counts()}'
        # stop the sim stepping (its wall-clock timer runs the samples), then let the recorder
        # take everything still queued: nothing published may be missing from the file
        for timer in list(nodes[0].timers):
            timer.cancel()
        last = None
        while True:
            for _ in range(200):
                executor.spin_once(timeout_sec=0.001)
            counts = {t: n for t, n in rec.topic_counts().items() if t in SAMPLE_TOPICS}
            if counts == last:
                break
            last = counts
            assert time.monotonic() < end + 20, f'the recorder does not settle: {counts}'
        rec.stop_recording()
    finally:
        cexec.shutdown()
        sup_exec.shutdown()
        executor.shutdown()
        for node in nodes + [rec, sup, client]:
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001
                pass
        ctx.try_shutdown()

    # the flexbot_msgs types must come from the file: hide the installed definitions
    monkeypatch.setenv('AMENT_PREFIX_PATH', '/nonexistent')
    schema.clear_cache()
    recorded = collections.defaultdict(list)
    with AnyReader([Path(out)]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types['/flexbot/servo/iteration'] == 'flexbot_msgs/msg/IterationResult'
        assert types['/flexbot/motor/command'] == 'flexbot_msgs/msg/MotorCommand'
        for conn, _, raw in reader.messages():
            recorded[conn.topic].append((bytes(raw), reader.deserialize(raw, conn.msgtype)))
    schema.clear_cache()
    for topic in SAMPLE_TOPICS:
        pub = [bytes(m) for m in published[topic]]
        rec_bytes = [r for r, _ in recorded[topic]]
        assert len(rec_bytes) > 1000, topic
        start = pub.index(rec_bytes[0])
        # a contiguous run of what was published from the recorder's first message to the
        # last one published: nothing skipped, nothing missing at the end
        assert rec_bytes == pub[start:start + len(rec_bytes)], topic
        assert len(pub) - start == len(rec_bytes), topic
    # the channels carry what rosbag2 writes: the publishers' QoS and type hash
    from mcap.reader import make_reader
    with open(out, 'rb') as f:
        channels = {c.topic: c for c in make_reader(f).get_summary().channels.values()}
    for topic in SAMPLE_TOPICS:
        meta = channels[topic].metadata
        assert meta['topic_type_hash'].startswith('RIHS01_'), (topic, meta)
        assert 'reliability: reliable' in meta['offered_qos_profiles'], (topic, meta)
    results = recorded['/flexbot/servo/iteration']
    assert len(results) == len(published['/flexbot/servo/iteration']) == 1
    same_values(published['/flexbot/servo/iteration'][0], results[0][1])
    assert results[0][1].status == 'ok' and results[0][1].cost > 0
    assert len(recorded['/robot_description']) == 1
    assert '<robot' in recorded['/robot_description'][0][1].data
