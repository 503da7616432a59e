"""flexbot_runtime.codecs against rclpy's own (de)serialisation, by decoded value.

DESIGN.md sec 6: rclpy's serialize_message may append stray bytes and leaves alignment padding
unzeroed, so bytes are never compared; both directions are checked instead:
our encode -> rclpy deserialize_message, and rclpy serialize_message -> our decode (on the
fixed-layout fast path when the bytes have the template's layout, through rclpy otherwise).
"""
import numpy as np
import pytest

pytest.importorskip('rclpy')
pytest.importorskip('flexbot_msgs.msg')

from flexbot_msgs.msg import MotorCommand  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402

from flexbot_runtime import codecs  # noqa: E402
from flexbot_runtime.codecs import (ClockCodec, CodecError, ImuCodec,  # noqa: E402
                                    JointStateCodec, MotorCommandCodec, PoseStampedCodec)

NAMES = [f'joint_{i}' for i in range(1, 7)]


@pytest.fixture
def rng():
    return np.random.default_rng(7)


@pytest.fixture
def no_rclpy_decode(monkeypatch):
    """Make the general path fail: a decode that succeeds took the fixed-layout fast path."""
    def refuse(*_):
        raise AssertionError('took the rclpy deserialisation path')
    monkeypatch.setattr(codecs, 'deserialize_message', refuse)


def stamp_of(rng):
    return int(rng.integers(0, 2**31 - 1)), int(rng.integers(0, 10**9))


def trimmed(msg, size):
    """rclpy's bytes of msg cut to the wire size (its stray trailing bytes dropped): the
    fixed layout with rclpy's own (unzeroed) padding."""
    data = serialize_message(msg)
    assert len(data) >= size
    return data[:size]


# ---------------------------------------------------------------------------- JointState
def test_joint_state_encode_is_what_rclpy_decodes(rng):
    c = JointStateCodec(NAMES)
    sec, nsec = stamp_of(rng)
    p, v, e = rng.normal(size=(3, 6))
    msg = deserialize_message(bytes(c.encode(sec, nsec, p, v, e)), JointState)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (sec, nsec)
    assert msg.header.frame_id == ''
    assert list(msg.name) == NAMES
    np.testing.assert_array_equal(msg.position, p)
    np.testing.assert_array_equal(msg.velocity, v)
    np.testing.assert_array_equal(msg.effort, e)


def test_joint_state_encode_in_place(rng):
    c = JointStateCodec(NAMES, frame_id='base_link')
    buf = c.encode(1, 2, np.zeros(6), np.zeros(6), np.zeros(6))
    assert buf is c.buf                          # the preallocated buffer, no new object
    np.multiply(np.arange(6.0), 2.0, out=c.effort)  # computed straight into the message
    c.encode(3, 4, np.ones(6), np.full(6, 2.0))     # effort None: left as computed
    msg = deserialize_message(bytes(buf), JointState)
    assert msg.header.frame_id == 'base_link'
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (3, 4)
    np.testing.assert_array_equal(msg.position, np.ones(6))
    np.testing.assert_array_equal(msg.velocity, np.full(6, 2.0))
    np.testing.assert_array_equal(msg.effort, np.arange(6.0) * 2.0)


def test_joint_state_rclpy_bytes_decode_on_the_fast_path(rng, no_rclpy_decode):
    c = JointStateCodec(NAMES)
    sec, nsec = stamp_of(rng)
    p, v, e = rng.normal(size=(3, 6))
    msg = JointState(name=NAMES, position=list(p), velocity=list(v), effort=list(e))
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
    data = trimmed(msg, c.size)
    s = c.decode(data)
    assert (s.sec, s.nanosec) == (sec, nsec)
    np.testing.assert_array_equal(s.position, p)
    np.testing.assert_array_equal(s.velocity, v)
    np.testing.assert_array_equal(s.effort, e)
    pos, vel, eff = np.zeros(6), np.zeros(6), np.zeros(6)
    assert c.decoder(pos, vel, eff)(data) == (sec, nsec)
    np.testing.assert_array_equal(pos, p)
    np.testing.assert_array_equal(vel, v)
    np.testing.assert_array_equal(eff, e)


def test_joint_state_other_order_and_stray_bytes_take_the_general_path(rng):
    c = JointStateCodec(NAMES)
    p, v, e = rng.normal(size=(3, 6))
    order = [3, 0, 5, 1, 4, 2]
    msg = JointState(name=[NAMES[i] for i in order], position=list(p[order]),
                     velocity=list(v[order]), effort=list(e[order]))
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 345
    for data in (serialize_message(msg), serialize_message(msg) + b'\x00' * 8):
        s = c.decode(data)
        assert (s.sec, s.nanosec) == (12, 345)
        np.testing.assert_array_equal(s.position, p)        # back in joint_1..6 order
        np.testing.assert_array_equal(s.velocity, v)
        np.testing.assert_array_equal(s.effort, e)
        pos, vel = np.zeros(6), np.zeros(6)
        assert c.decoder(position=pos, velocity=vel)(data) == (12, 345)
        np.testing.assert_array_equal(pos, p)
        np.testing.assert_array_equal(vel, v)


def test_joint_state_same_size_other_lengths_are_not_misread():
    """Sequences of other lengths with the same total size must not pass the layout check."""
    c = JointStateCodec(NAMES)
    msg = JointState(name=NAMES, position=[1.0] * 6, velocity=[2.0] * 7, effort=[3.0] * 5)
    with pytest.raises(CodecError, match='velocity'):
        c.decoder(np.zeros(6), np.zeros(6))(serialize_message(msg))


def test_joint_state_missing_fields():
    c = JointStateCodec(NAMES)
    msg = JointState(name=NAMES, position=[1.0] * 6)         # velocity, effort empty: legal
    s = c.decode(serialize_message(msg))
    np.testing.assert_array_equal(s.position, np.ones(6))
    assert np.isnan(s.velocity).all() and np.isnan(s.effort).all()
    with pytest.raises(CodecError, match='0 velocity values'):
        c.decoder(np.zeros(6), np.zeros(6))(serialize_message(msg))


def test_joint_state_bad_input():
    c = JointStateCodec(NAMES)
    other = JointState(name=NAMES[:5] + ['joint_9'], position=[0.0] * 6)
    with pytest.raises(CodecError, match=r"unknown: \['joint_9'\]"):
        c.decode(serialize_message(other))
    for junk in (b'', b'\x00\x01\x00\x00', bytes(range(200))):
        with pytest.raises(CodecError, match='no JointState'):
            c.decode(junk)
    with pytest.raises(CodecError, match='position needs 6 values, got 5'):
        c.encode(0, 0, np.zeros(5))
    with pytest.raises(TypeError, match='float64'):
        c.decoder(position=np.zeros(6, dtype=np.float32))
    with pytest.raises(TypeError, match=r'shape \(6,\)'):
        c.decoder(position=np.zeros(7))
    with pytest.raises(ValueError, match='duplicate'):
        JointStateCodec(['a', 'a'])
    with pytest.raises(ValueError, match='non-empty'):
        JointStateCodec([])


# ---------------------------------------------------------------------------- MotorCommand
def test_motor_command_both_directions(rng, no_rclpy_decode):
    c = MotorCommandCodec(NAMES)
    sec, nsec = stamp_of(rng)
    u = rng.normal(size=6)
    msg = deserialize_message(bytes(c.encode(sec, nsec, u)), MotorCommand)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (sec, nsec)
    assert list(msg.name) == NAMES
    np.testing.assert_array_equal(msg.torque, u)
    theirs = MotorCommand(name=NAMES, torque=list(u * 2))
    theirs.header.stamp.sec, theirs.header.stamp.nanosec = sec, nsec
    data = trimmed(theirs, c.size)
    out = np.zeros(6)
    assert c.decoder(out)(data) == (sec, nsec)
    np.testing.assert_array_equal(out, u * 2)
    s = c.decode(data)
    assert (s.sec, s.nanosec) == (sec, nsec)
    np.testing.assert_array_equal(s.torque, u * 2)


def test_motor_command_general_path(rng):
    c = MotorCommandCodec(NAMES)
    u = rng.normal(size=6)
    order = [5, 4, 3, 2, 1, 0]
    msg = MotorCommand(name=[NAMES[i] for i in order], torque=list(u[order]))
    msg.header.stamp.sec = 9
    out = np.zeros(6)
    dec = c.decoder(out)
    assert dec(serialize_message(msg)) == (9, 0)
    np.testing.assert_array_equal(out, u)
    unnamed = MotorCommand(torque=list(u))                 # no names: the codec's order
    assert dec(serialize_message(unnamed)) == (0, 0)
    np.testing.assert_array_equal(out, u)
    with pytest.raises(CodecError, match='has 5 torque values, needs 6'):
        dec(serialize_message(MotorCommand(torque=[0.0] * 5)))
    with pytest.raises(CodecError, match='unknown'):
        dec(serialize_message(MotorCommand(name=NAMES[:5] + ['x'], torque=[0.0] * 6)))
    with pytest.raises(CodecError, match='no MotorCommand'):
        dec(b'\x00\x01\x00\x00junk')
    with pytest.raises(CodecError, match='torque needs 6'):
        c.encode(0, 0, [1.0])


# ---------------------------------------------------------------------------- Imu
def imu_codec(rng):
    return ImuCodec('tool0', angular_velocity_covariance=np.diag(rng.random(3)).ravel(),
                    linear_acceleration_covariance=np.diag(rng.random(3)).ravel())


def test_imu_both_directions(rng, no_rclpy_decode):
    c = imu_codec(rng)
    sec, nsec = stamp_of(rng)
    w, a = rng.normal(size=(2, 3))
    msg = deserialize_message(bytes(c.encode(sec, nsec, w, a)), Imu)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (
        sec, nsec, 'tool0')
    np.testing.assert_array_equal([msg.angular_velocity.x, msg.angular_velocity.y,
                                   msg.angular_velocity.z], w)
    np.testing.assert_array_equal([msg.linear_acceleration.x, msg.linear_acceleration.y,
                                   msg.linear_acceleration.z], a)
    np.testing.assert_array_equal(msg.orientation_covariance, [-1.0] + [0.0] * 8)
    np.testing.assert_array_equal(msg.angular_velocity_covariance,
                                  c.angular_velocity_covariance)
    np.testing.assert_array_equal(msg.linear_acceleration_covariance,
                                  c.linear_acceleration_covariance)
    # rclpy's bytes back (same frame id: the fast path)
    msg.orientation.x, msg.orientation.w = 0.6, 0.8
    s = c.decode(trimmed(msg, c.size))
    assert (s.sec, s.nanosec, s.frame_id) == (sec, nsec, 'tool0')
    np.testing.assert_array_equal(s.angular_velocity, w)
    np.testing.assert_array_equal(s.linear_acceleration, a)
    np.testing.assert_array_equal(s.orientation, [0.6, 0.0, 0.0, 0.8])
    np.testing.assert_array_equal(s.orientation_covariance, msg.orientation_covariance)
    np.testing.assert_array_equal(s.angular_velocity_covariance,
                                  msg.angular_velocity_covariance)
    np.testing.assert_array_equal(s.linear_acceleration_covariance,
                                  msg.linear_acceleration_covariance)


def test_imu_other_frame_general_path(rng):
    c = imu_codec(rng)
    msg = Imu()
    msg.header.frame_id = 'imu_link'                       # other frame: other layout
    msg.angular_velocity.y = 1.5
    msg.linear_acceleration.z = 9.81
    msg.orientation_covariance[4] = 0.25
    s = c.decode(serialize_message(msg))
    assert s.frame_id == 'imu_link'
    np.testing.assert_array_equal(s.angular_velocity, [0.0, 1.5, 0.0])
    np.testing.assert_array_equal(s.linear_acceleration, [0.0, 0.0, 9.81])
    np.testing.assert_array_equal(s.orientation, [0.0, 0.0, 0.0, 1.0])
    assert s.orientation_covariance[4] == 0.25
    with pytest.raises(CodecError, match='angular_velocity needs 3'):
        c.encode(0, 0, np.zeros(4))
    with pytest.raises(ValueError, match='9'):
        ImuCodec('tool0', angular_velocity_covariance=[0.0] * 3)


# ---------------------------------------------------------------------------- PoseStamped
def test_pose_both_directions(rng, no_rclpy_decode):
    c = PoseStampedCodec('base_link')
    sec, nsec = stamp_of(rng)
    p = rng.normal(size=3)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    msg = deserialize_message(bytes(c.encode(sec, nsec, p, q)), PoseStamped)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (
        sec, nsec, 'base_link')
    pp, qq = msg.pose.position, msg.pose.orientation
    np.testing.assert_array_equal([pp.x, pp.y, pp.z], p)
    np.testing.assert_array_equal([qq.x, qq.y, qq.z, qq.w], q)
    s = c.decode(trimmed(msg, c.size))
    assert (s.sec, s.nanosec, s.frame_id) == (sec, nsec, 'base_link')
    np.testing.assert_array_equal(s.position, p)
    np.testing.assert_array_equal(s.orientation, q)


def test_pose_general_path_and_bad_input():
    c = PoseStampedCodec('base_link')
    msg = PoseStamped()
    msg.header.frame_id = 'world'
    msg.pose.position.z = 1.25
    s = c.decode(serialize_message(msg))
    assert s.frame_id == 'world'
    np.testing.assert_array_equal(s.position, [0.0, 0.0, 1.25])
    np.testing.assert_array_equal(s.orientation, [0.0, 0.0, 0.0, 1.0])
    with pytest.raises(CodecError, match='orientation needs 4'):
        c.encode(0, 0, None, [0.0, 0.0, 1.0])
    with pytest.raises(CodecError, match='no PoseStamped'):
        c.decode(b'\x00\x01\x00\x00\x01')


# ---------------------------------------------------------------------------- Clock
def test_clock_both_directions(rng, no_rclpy_decode):
    c = ClockCodec()
    sec, nsec = stamp_of(rng)
    msg = deserialize_message(bytes(c.encode(sec, nsec)), Clock)
    assert (msg.clock.sec, msg.clock.nanosec) == (sec, nsec)
    assert tuple(c.decode(trimmed(msg, c.size))) == (sec, nsec)


def test_clock_general_path():
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = 5, 6
    data = serialize_message(msg) + b'\x00' * 4            # stray trailing bytes
    assert tuple(ClockCodec().decode(data)) == (5, 6)
