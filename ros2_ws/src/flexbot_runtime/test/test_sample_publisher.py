"""flexbot_runtime.rclpy_private (the version-checked private surface) and SamplePublisher
(fast-path publishing with explicit in-process taps) in a real rclpy graph."""
import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.experimental import EventsExecutor  # noqa: E402
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy  # noqa: E402
from rclpy.publisher import Publisher  # noqa: E402
from rclpy.subscription import Subscription  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from flexbot_runtime import rclpy_private  # noqa: E402
from flexbot_runtime.codecs import JointStateCodec  # noqa: E402
from flexbot_runtime.qos import STREAM_QOS  # noqa: E402
from flexbot_runtime.sample_publisher import SamplePublisher  # noqa: E402
from harness import allocate_domain_id, wait_for  # tests/harness.py (pytest.ini pythonpath)

NAMES = [f'joint_{i}' for i in range(1, 7)]


@pytest.fixture
def ctx(monkeypatch):
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=allocate_domain_id())
    executor = EventsExecutor(context=context)
    stop = threading.Event()

    def spin():
        while not stop.is_set() and context.ok():
            executor.spin_once(timeout_sec=0.02)
    thread = threading.Thread(target=spin, daemon=True)
    context.executor = executor
    thread.start()
    yield context
    stop.set()
    thread.join(5)
    executor.shutdown()
    context.try_shutdown()


def node_in(ctx, name, **kwargs):
    node = rclpy.create_node(name, context=ctx, **kwargs)
    ctx.executor.add_node(node)
    return node


def receiver(ctx, topic):
    got = []
    node = node_in(ctx, 'receiver')
    node.create_subscription(JointState, topic, got.append, STREAM_QOS, raw=True)
    return node, got


# ---------------------------------------------------------------------------- rclpy_private
def test_the_installed_rclpy_is_the_one_checked_for():
    # the project pins rclpy 7.x (Jazzy wheels): the fast path must be in use here
    assert rclpy_private.rclpy_version().startswith('7.')
    assert rclpy_private.FALLBACK_REASON is None
    assert rclpy_private.AVAILABLE


def test_check_refuses_other_versions_and_missing_attributes():
    assert rclpy_private.check('7.1.5', Publisher, Subscription, _rclpy) is None
    assert 'not the 7.x' in rclpy_private.check('8.0.0', Publisher, Subscription, _rclpy)
    assert 'unknown version' in rclpy_private.check(None, Publisher, Subscription, _rclpy)

    class NoHandle:
        pass

    class Impl:
        class Publisher:
            pass                       # no publish_raw

        Subscription = _rclpy.Subscription
    why = rclpy_private.check('7.1.5', NoHandle, Subscription, Impl)
    assert 'NoHandle.handle' in why and '_rclpy.Publisher.publish_raw' in why
    assert 'take_message' not in why


def test_fast_path_publishes_bytes_and_bytearrays(ctx):
    node = node_in(ctx, 'pub')
    pub = node.create_publisher(JointState, '/fast', STREAM_QOS)
    publish = rclpy_private.raw_publish_function(pub)
    assert publish == pub.handle.publish_raw       # the handle's own, no Python frame
    _, got = receiver(ctx, '/fast')
    wait_for(lambda: pub.get_subscription_count() > 0, 10, 'match')
    c = JointStateCodec(NAMES)
    publish(c.encode(1, 0, np.ones(6), np.zeros(6), np.zeros(6)))            # bytearray
    publish(bytes(c.encode(2, 0, np.full(6, 2.0), np.zeros(6), np.zeros(6))))
    wait_for(lambda: len(got) == 2, 10, 'both messages')
    assert [c.decode(d).sec for d in got] == [1, 2]
    np.testing.assert_array_equal(c.decode(got[1]).position, np.full(6, 2.0))


def test_fallback_to_the_public_publish_warns_once(ctx, monkeypatch):
    warnings = []
    monkeypatch.setattr(rclpy_private, 'AVAILABLE', False)
    monkeypatch.setattr(rclpy_private, 'FALLBACK_REASON', 'rclpy 99.0 is not 7.x')
    monkeypatch.setattr(rclpy_private, '_warned', False)
    monkeypatch.setattr(rclpy_private, '_log_warning', warnings.append)
    node = node_in(ctx, 'pub')
    pub = node.create_publisher(JointState, '/slow', STREAM_QOS)
    publish = rclpy_private.raw_publish_function(pub)
    rclpy_private.raw_publish_function(pub)
    assert len(warnings) == 1 and 'rclpy 99.0' in warnings[0]
    assert publish != pub.handle.publish_raw
    _, got = receiver(ctx, '/slow')
    wait_for(lambda: pub.get_subscription_count() > 0, 10, 'match')
    c = JointStateCodec(NAMES)
    publish(c.encode(7, 8, np.arange(6.0), np.zeros(6), np.zeros(6)))      # a bytearray too
    wait_for(lambda: len(got) == 1, 10, 'the message')
    s = c.decode(got[0])
    assert (s.sec, s.nanosec) == (7, 8)
    np.testing.assert_array_equal(s.position, np.arange(6.0))
    assert list(rclpy_private.take_queued(object(), 10)) == []   # nothing private touched


def test_take_queued_drains_a_raw_subscription(ctx):
    node = rclpy.create_node('drain', context=ctx)     # not spun: messages stay queued
    sub = node.create_subscription(JointState, '/q', lambda _: None, STREAM_QOS, raw=True)
    pub = node_in(ctx, 'pub').create_publisher(JointState, '/q', STREAM_QOS)
    wait_for(lambda: pub.get_subscription_count() > 0, 10, 'match')
    c = JointStateCodec(NAMES)
    for k in range(5):
        pub.publish(bytes(c.encode(k, 0)))
    taken = []
    end = time.monotonic() + 10
    while len(taken) < 5 and time.monotonic() < end:
        taken += [c.decode(data).sec for data, _info in rclpy_private.take_queued(sub, 3)]
        time.sleep(0.01)
    assert taken == [0, 1, 2, 3, 4]
    assert list(rclpy_private.take_queued(sub, 3)) == []
    node.destroy_node()


# ---------------------------------------------------------------------------- SamplePublisher
def test_taps_see_every_message_as_bytes(ctx):
    node = node_in(ctx, 'pub')
    sp = SamplePublisher(node, JointState, '/flexbot/motor/encoders', STREAM_QOS)
    # no taps: publish is the rcl handle's own (rclpy_private), no Python frame in between
    assert sp.publish == rclpy_private.raw_publish_function(sp.publisher)
    _, got = receiver(ctx, '/flexbot/motor/encoders')
    wait_for(lambda: sp.publisher.get_subscription_count() > 0, 10, 'match')
    c = JointStateCodec(NAMES)
    first, second = [], []
    sp.add_tap(first.append)
    sp.publish(c.encode(1, 0, np.ones(6)))
    sp.add_tap(second.append)
    assert sp.taps == (first.append, second.append)
    sp.publish(c.encode(2, 0, np.full(6, 2.0)))
    sp.remove_tap(first.append)
    sp.publish(c.encode(3, 0, np.full(6, 3.0)))
    sp.remove_tap(second.append)
    assert sp.publish == rclpy_private.raw_publish_function(sp.publisher)
    sp.publish(c.encode(4, 0))
    # the taps got immutable copies (the codec's buffer was rewritten since), in order
    assert all(type(d) is bytes for d in first + second)
    assert [c.decode(d).sec for d in first] == [1, 2]
    assert [c.decode(d).sec for d in second] == [2, 3]
    assert second[0] == first[1]                 # one copy per message, shared
    np.testing.assert_array_equal(c.decode(first[0]).position, np.ones(6))
    wait_for(lambda: len(got) == 4, 10, 'every message on the topic')
    assert [c.decode(d).sec for d in got] == [1, 2, 3, 4]


def test_tap_errors():
    class FakeNode:
        def create_publisher(self, msg_type, topic, qos):
            class P:
                topic_name = topic

                def publish(self, data):
                    pass

                @property
                def handle(self):
                    class H:
                        def publish_raw(self, data):
                            pass
                    return H()
            return P()
    sp = SamplePublisher(FakeNode(), JointState, '/t', 10)
    with pytest.raises(TypeError, match='callable'):
        sp.add_tap('not a function')
    with pytest.raises(ValueError, match='not a tap of /t'):
        sp.remove_tap(print)


def test_topic_name_is_the_resolved_name(ctx):
    node = node_in(ctx, 'remapped', namespace='/ns', cli_args=[
        '--ros-args', '-r', '/flexbot/motor/encoders:=/x'])
    sp = SamplePublisher(node, JointState, '/flexbot/motor/encoders', STREAM_QOS)
    rel = SamplePublisher(node, JointState, 'relative', STREAM_QOS)
    assert sp.topic_name == '/x'
    assert rel.topic_name == '/ns/relative'
    _, got = receiver(ctx, '/x')
    wait_for(lambda: sp.publisher.get_subscription_count() > 0, 10, 'match on /x')
    sp.publish(JointStateCodec(NAMES).encode(5, 6))
    wait_for(lambda: len(got) == 1, 10, 'the message on /x')
