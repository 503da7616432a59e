"""Wire codecs of the per-sample messages, by named type.

One codec per message type of the per-sample loop: :class:`JointStateCodec` (the encoders and
the ground truth), :class:`ImuCodec`, :class:`PoseStampedCodec`, :class:`ClockCodec` and
:class:`MotorCommandCodec`. Each is built on a fixed-layout CDR template
(:class:`flexbot_runtime.cdr.CdrTemplate`: the bytes rmw_fastrtps puts on the wire, XCDR1
little endian) and has

* numpy views of its numeric fields into the template's buffer (``codec.position``, ...):
  a caller may compute straight into them (``np.multiply(a, b, out=codec.effort)``);
* ``encode(sec, nanosec, <fields>)``: writes the stamp and the given arrays into that buffer
  in place (no allocation) and returns the buffer, a ``bytearray`` that the next encode
  overwrites: hand it to a publisher at once (:class:`flexbot_runtime.sample_publisher.
  SamplePublisher` takes it as it is), ``bytes(...)`` to keep it; ``pack_stamp(sec,
  nanosec)`` writes the stamp alone (the fields already written into the views), after which
  ``codec.buf`` is the message;
* ``decode(data)``: the message's values as a named tuple of new arrays (fields in the codec's
  joint order); ``decoder(...)`` (JointState, MotorCommand): the per-sample form, a function
  ``decode(data) -> (sec, nanosec)`` that writes into arrays given once.

Decoding reads the numbers at the template's offsets when ``data`` has the template's layout
(same size, CDR little endian, the same frame id, names and sequence lengths); anything else
(another joint order, other names or frame id, rclpy's own ``serialize_message`` output with its
stray trailing bytes) is deserialised by rclpy and reordered by joint name. A buffer that is no
message of the type, or names other joints, raises :class:`CodecError` (a ValueError) saying why.
"""
import struct
import sys
from collections import namedtuple

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState

from .cdr import CdrTemplate

__all__ = ['CodecError', 'JointStateCodec', 'ImuCodec', 'PoseStampedCodec', 'ClockCodec',
           'MotorCommandCodec', 'JointStateSample', 'ImuSample', 'PoseSample', 'ClockSample',
           'MotorCommandSample']

_CDR_LE = b'\x00\x01'                # encapsulation: representation CDR_LE (options follow)
_NATIVE_LE = sys.byteorder == 'little'
_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')


class CodecError(ValueError):
    """Bytes that are not a message of the codec's type and shape (the message says why)."""


JointStateSample = namedtuple('JointStateSample', 'sec nanosec position velocity effort')
ImuSample = namedtuple('ImuSample', 'sec nanosec frame_id orientation orientation_covariance '
                       'angular_velocity angular_velocity_covariance linear_acceleration '
                       'linear_acceleration_covariance')
PoseSample = namedtuple('PoseSample', 'sec nanosec frame_id position orientation')
ClockSample = namedtuple('ClockSample', 'sec nanosec')
MotorCommandSample = namedtuple('MotorCommandSample', 'sec nanosec torque')


def _check_names(names, what):
    names = tuple(names)
    if not names or not all(isinstance(n, str) and n for n in names):
        raise ValueError(f'{what} needs a non-empty list of joint names, got {list(names)!r}')
    if len(set(names)) != len(names):
        raise ValueError(f'{what}: duplicate joint names in {list(names)!r}')
    return names


def _check_out(arr, n, what):
    """A float64, C-contiguous, writeable array of n values (an output of a decoder)."""
    if arr is None:
        return None
    if not (isinstance(arr, np.ndarray) and arr.dtype == np.float64 and arr.shape == (n,)
            and arr.flags.c_contiguous and arr.flags.writeable):
        raise TypeError(f'{what} must be a writeable, contiguous float64 numpy array of shape '
                        f'({n},), got {getattr(arr, "dtype", type(arr).__name__)} '
                        f'{getattr(arr, "shape", "")}')
    return arr


def _byte_sink(arr):
    """Writing `bytes` of the wire's little-endian doubles into arr: a memoryview of its bytes
    (one memcpy per field) on a little-endian machine; else a converting setter."""
    if arr is None:
        return None
    if _NATIVE_LE:
        return memoryview(arr).cast('B')
    return None


class _Codec:
    """A template, its stamp writer and the checks that a buffer has the template's layout."""

    msg_type = None
    stamp_path = 'header.stamp'

    def __init__(self, msg):
        self.template = t = CdrTemplate(msg)
        self.buf = t.buf
        self.size = t.size
        self._stamp_off = t.offset(self.stamp_path + '.sec')
        self._pack_stamp = t.stamp_packer(self.stamp_path)
        # the stamp alone into the buffer: the per-sample form where the fields were computed
        # into the views (then hand ``codec.buf`` to the publisher)
        self.pack_stamp = self._pack_stamp
        self._spans = ()                  # (offset, bytes) that must equal the template's

    def _fixed_span(self, start, end):
        return start, bytes(self.buf[start:end])

    def _string_span(self, path):
        off = self.template.offset(path)
        n = _U32.unpack_from(self.buf, off)[0]
        return self._fixed_span(off, off + 4 + n)

    def matches(self, data):
        """True when `data` has this codec's layout (its numbers sit at the template's
        offsets); not the per-sample test (the decoders inline it)."""
        if len(data) != self.size or not data.startswith(_CDR_LE):
            return False
        return all(data.startswith(b, off) for off, b in self._spans)

    def _doubles(self, data, path, count):
        return np.frombuffer(data, dtype='<f8', count=count,
                             offset=self.template.offset(path)).astype(np.float64)

    def deserialize(self, data):
        """rclpy's deserialisation of `data` into a message (the general path)."""
        try:
            return deserialize_message(bytes(data), self.msg_type)
        except Exception as exc:  # noqa: BLE001 - rclpy raises several kinds on bad bytes
            raise CodecError(f'bytes of {len(data)} B are no {self.msg_type.__name__} '
                             f'({exc})') from None

    def _stamp_of(self, data):
        return _STAMP.unpack_from(data, self._stamp_off)

    @staticmethod
    def _put(view, values, what, n):
        if len(values) != n:
            raise CodecError(f'{what} needs {n} values, got {len(values)}')
        np.copyto(view, values)


class _NamedCodec(_Codec):
    """A message of per-joint sequences (JointState, MotorCommand): reordering by name."""

    def _order(self, names, what):
        names = list(names)
        if sorted(names) != sorted(self.names):
            unknown = sorted(set(names) - set(self.names))
            raise CodecError(f'{what} names {names} are not {list(self.names)}'
                             + (f' (unknown: {unknown})' if unknown else ''))
        return [names.index(n) for n in self.names]

    @staticmethod
    def _field(msg, field, order, n, what, required=True):
        values = np.asarray(getattr(msg, field), dtype=np.float64)
        if values.size == 0 and not required:
            return np.full(n, np.nan)
        if values.shape != (n,):
            raise CodecError(f'{what} has {values.size} {field} values, needs {n}')
        return values if order is None else values[order]


class JointStateCodec(_NamedCodec):
    """sensor_msgs/JointState of fixed joint names: position, velocity, effort per joint."""

    msg_type = JointState

    def __init__(self, names, frame_id=''):
        self.names = names = _check_names(names, 'JointStateCodec')
        self.n = n = len(names)
        msg = JointState(name=list(names), position=[0.0] * n, velocity=[0.0] * n,
                         effort=[0.0] * n)
        msg.header.frame_id = frame_id
        super().__init__(msg)
        t = self.template
        self.frame_id = frame_id
        self.position = t.doubles_view('position', n)
        self.velocity = t.doubles_view('velocity', n)
        self.effort = t.doubles_view('effort', n)
        self._offsets = (t.offset('position'), t.offset('velocity'), t.offset('effort'))
        count = _U32.pack(n)
        self._spans = (
            self._string_span('header.frame_id'),
            # the names and the position count, up to the padding before the doubles
            self._fixed_span(t.offset('name#count'), t.offset('position#count') + 4),
            (t.offset('velocity#count'), count),
            (t.offset('effort#count'), count))

    def encode(self, sec, nanosec, position=None, velocity=None, effort=None):
        """Stamp and the given fields (n values each; None leaves the field as it is, e.g.
        computed into ``codec.effort``) into the buffer; returns the buffer."""
        self._pack_stamp(sec, nanosec)
        n = self.n
        if position is not None:
            if len(position) != n:
                raise CodecError(f'JointState position needs {n} values, got {len(position)}')
            self.position[:] = position
        if velocity is not None:
            if len(velocity) != n:
                raise CodecError(f'JointState velocity needs {n} values, got {len(velocity)}')
            self.velocity[:] = velocity
        if effort is not None:
            if len(effort) != n:
                raise CodecError(f'JointState effort needs {n} values, got {len(effort)}')
            self.effort[:] = effort
        return self.buf

    def decode(self, data):
        """JointStateSample with new arrays in the codec's joint order; a field the message
        leaves empty (JointState allows it) is NaN."""
        n = self.n
        if self.matches(data):
            sec, nsec = self._stamp_of(data)
            return JointStateSample(sec, nsec, self._doubles(data, 'position', n),
                                    self._doubles(data, 'velocity', n),
                                    self._doubles(data, 'effort', n))
        msg = self.deserialize(data)
        order = self._order(msg.name, 'JointState')
        return JointStateSample(msg.header.stamp.sec, msg.header.stamp.nanosec,
                                self._field(msg, 'position', order, n, 'JointState'),
                                self._field(msg, 'velocity', order, n, 'JointState', False),
                                self._field(msg, 'effort', order, n, 'JointState', False))

    def decoder(self, position=None, velocity=None, effort=None):
        """``decode(data) -> (sec, nanosec)`` writing the message's position, velocity and
        effort (those given: float64 arrays of n values, kept by the decoder) in the codec's
        joint order; CodecError when data is no JointState of these joints or lacks a field
        asked for. The per-sample path: a layout check and one memcpy per field."""
        n = self.n
        outs = tuple(_check_out(a, n, f'JointStateCodec.decoder {w}') for a, w in
                     zip((position, velocity, effort), ('position', 'velocity', 'effort')))
        sinks = tuple(_byte_sink(a) for a in outs)
        if not _NATIVE_LE:                      # pragma: no cover - little-endian machines
            return self._generic_decoder(outs)
        size, nb = self.size, 8 * n
        (fo, fb), (no, nbl), (vo, vb), (eo, eb) = self._spans
        po, vpo, epo = self._offsets
        mp, mv, me = sinks
        stamp, so = _STAMP.unpack_from, self._stamp_off
        fallback = self._fallback_into

        def decode(data):
            if (len(data) == size and data.startswith(_CDR_LE) and data.startswith(nbl, no)
                    and data.startswith(fb, fo) and data.startswith(vb, vo)
                    and data.startswith(eb, eo)):
                if mp is not None:
                    mp[:] = data[po:po + nb]
                if mv is not None:
                    mv[:] = data[vpo:vpo + nb]
                if me is not None:
                    me[:] = data[epo:epo + nb]
                return stamp(data, so)
            return fallback(data, outs)
        return decode

    def _generic_decoder(self, outs):  # pragma: no cover - big-endian machines
        def decode(data):
            return self._fallback_into(data, outs, fast=True)
        return decode

    def _fallback_into(self, data, outs, fast=False):
        n = self.n
        if fast and self.matches(data):
            for arr, path in zip(outs, ('position', 'velocity', 'effort')):
                if arr is not None:
                    arr[:] = self._doubles(data, path, n)
            return self._stamp_of(data)
        msg = self.deserialize(data)
        order = self._order(msg.name, 'JointState')
        for arr, field in zip(outs, ('position', 'velocity', 'effort')):
            if arr is not None:
                arr[:] = self._field(msg, field, order, n, 'JointState')
        return msg.header.stamp.sec, msg.header.stamp.nanosec


class MotorCommandCodec(_NamedCodec):
    """flexbot_msgs/MotorCommand of fixed joint names: the motor torque per joint. A decoded
    command may leave its names empty: then its torques are in the codec's order."""

    def __init__(self, names, frame_id=''):
        from flexbot_msgs.msg import MotorCommand
        self.msg_type = MotorCommand
        self.names = names = _check_names(names, 'MotorCommandCodec')
        self.n = n = len(names)
        msg = MotorCommand(name=list(names), torque=[0.0] * n)
        msg.header.frame_id = frame_id
        super().__init__(msg)
        t = self.template
        self.frame_id = frame_id
        self.torque = t.doubles_view('torque', n)
        self._torque_off = t.offset('torque')
        self._spans = (self._string_span('header.frame_id'),
                       self._fixed_span(t.offset('name#count'), t.offset('torque#count') + 4))

    def encode(self, sec, nanosec, torque=None):
        """Stamp and torque (n values; None: as it is in ``codec.torque``); returns the
        buffer."""
        self._pack_stamp(sec, nanosec)
        if torque is not None:
            if len(torque) != self.n:
                raise CodecError(f'MotorCommand torque needs {self.n} values, got '
                                 f'{len(torque)}')
            self.torque[:] = torque
        return self.buf

    def decode(self, data):
        """MotorCommandSample with a new torque array in the codec's joint order."""
        torque = np.empty(self.n)
        sec, nsec = self._fallback_into(data, torque, fast=True)
        return MotorCommandSample(sec, nsec, torque)

    def decoder(self, torque):
        """``decode(data) -> (sec, nanosec)`` writing the torques (codec's joint order) into
        `torque` (a float64 array of n values, kept); CodecError with the reason otherwise."""
        n = self.n
        out = _check_out(torque, n, 'MotorCommandCodec.decoder torque')
        sink = _byte_sink(out)
        fallback = self._fallback_into
        if sink is None:                        # pragma: no cover - big-endian machines
            return lambda data: fallback(data, out, fast=True)
        size, nb, to = self.size, 8 * n, self._torque_off
        (fo, fb), (no, nbl) = self._spans
        stamp, so = _STAMP.unpack_from, self._stamp_off

        def decode(data):
            if (len(data) == size and data.startswith(_CDR_LE) and data.startswith(nbl, no)
                    and data.startswith(fb, fo)):
                sink[:] = data[to:to + nb]
                return stamp(data, so)
            return fallback(data, out)
        return decode

    def _fallback_into(self, data, out, fast=False):
        n = self.n
        if fast and self.matches(data):
            out[:] = self._doubles(data, 'torque', n)
            return self._stamp_of(data)
        msg = self.deserialize(data)
        order = self._order(msg.name, 'MotorCommand') if len(msg.name) else None
        out[:] = self._field(msg, 'torque', order, n, 'MotorCommand')
        return msg.header.stamp.sec, msg.header.stamp.nanosec


_NO_ORIENTATION = (-1.0,) + (0.0,) * 8      # sensor_msgs/Imu: orientation not estimated


class ImuCodec(_Codec):
    """sensor_msgs/Imu with a fixed frame id. The covariances are set at construction (or
    through the views) and rarely change; per sample: angular velocity, linear acceleration
    (and an orientation, when the sensor estimates one)."""

    msg_type = Imu

    def __init__(self, frame_id, angular_velocity_covariance=(0.0,) * 9,
                 linear_acceleration_covariance=(0.0,) * 9,
                 orientation_covariance=_NO_ORIENTATION):
        msg = Imu()
        msg.header.frame_id = frame_id
        try:
            msg.orientation_covariance = [float(x) for x in orientation_covariance]
            msg.angular_velocity_covariance = [float(x) for x in angular_velocity_covariance]
            msg.linear_acceleration_covariance = [float(x)
                                                  for x in linear_acceleration_covariance]
        except (AssertionError, TypeError, ValueError) as exc:
            raise ValueError(f'ImuCodec: a covariance needs 9 finite numbers ({exc})') from None
        super().__init__(msg)
        t = self.template
        self.frame_id = frame_id
        self.orientation = t.doubles_view('orientation.x', 4)
        self.orientation_covariance = t.doubles_view('orientation_covariance', 9)
        self.angular_velocity = t.doubles_view('angular_velocity.x', 3)
        self.angular_velocity_covariance = t.doubles_view('angular_velocity_covariance', 9)
        self.linear_acceleration = t.doubles_view('linear_acceleration.x', 3)
        self.linear_acceleration_covariance = t.doubles_view('linear_acceleration_covariance', 9)
        self._spans = (self._string_span('header.frame_id'),)

    def encode(self, sec, nanosec, angular_velocity=None, linear_acceleration=None,
               orientation=None):
        """Stamp, angular velocity (3) [rad/s], linear acceleration (3) [m/s^2] and
        orientation (x, y, z, w) into the buffer (None: as it is); returns the buffer."""
        self._pack_stamp(sec, nanosec)
        if angular_velocity is not None:
            if len(angular_velocity) != 3:
                raise CodecError(f'Imu angular_velocity needs 3 values, got '
                                 f'{len(angular_velocity)}')
            self.angular_velocity[:] = angular_velocity
        if linear_acceleration is not None:
            if len(linear_acceleration) != 3:
                raise CodecError(f'Imu linear_acceleration needs 3 values, got '
                                 f'{len(linear_acceleration)}')
            self.linear_acceleration[:] = linear_acceleration
        if orientation is not None:
            if len(orientation) != 4:
                raise CodecError(f'Imu orientation needs 4 values (x, y, z, w), got '
                                 f'{len(orientation)}')
            self.orientation[:] = orientation
        return self.buf

    def decode(self, data):
        """ImuSample (new arrays)."""
        if self.matches(data):
            sec, nsec = self._stamp_of(data)
            d = self._doubles
            return ImuSample(sec, nsec, self.frame_id, d(data, 'orientation.x', 4),
                             d(data, 'orientation_covariance', 9),
                             d(data, 'angular_velocity.x', 3),
                             d(data, 'angular_velocity_covariance', 9),
                             d(data, 'linear_acceleration.x', 3),
                             d(data, 'linear_acceleration_covariance', 9))
        m = self.deserialize(data)

        def vec(v, *names):
            return np.array([getattr(v, k) for k in names], dtype=np.float64)
        return ImuSample(m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id,
                         vec(m.orientation, 'x', 'y', 'z', 'w'),
                         np.array(m.orientation_covariance, dtype=np.float64),
                         vec(m.angular_velocity, 'x', 'y', 'z'),
                         np.array(m.angular_velocity_covariance, dtype=np.float64),
                         vec(m.linear_acceleration, 'x', 'y', 'z'),
                         np.array(m.linear_acceleration_covariance, dtype=np.float64))


class PoseStampedCodec(_Codec):
    """geometry_msgs/PoseStamped with a fixed frame id: position and orientation quaternion
    (x, y, z, w)."""

    msg_type = PoseStamped

    def __init__(self, frame_id):
        msg = PoseStamped()
        msg.header.frame_id = frame_id
        super().__init__(msg)
        t = self.template
        self.frame_id = frame_id
        self.position = t.doubles_view('pose.position.x', 3)
        self.orientation = t.doubles_view('pose.orientation.x', 4)
        # position and orientation are adjacent doubles on the wire: x y z qx qy qz qw in one
        # view (e.g. pinocchio.SE3ToXYZQUAT's output, one copy per sample)
        if t.offset('pose.orientation.x') != t.offset('pose.position.x') + 24:
            raise RuntimeError('PoseStamped layout: orientation does not follow position')
        self.pose = t.doubles_view('pose.position.x', 7)
        self._spans = (self._string_span('header.frame_id'),)

    def encode(self, sec, nanosec, position=None, orientation=None):
        """Stamp, position (3) [m] and orientation (x, y, z, w) into the buffer (None: as it
        is); returns the buffer."""
        self._pack_stamp(sec, nanosec)
        if position is not None:
            if len(position) != 3:
                raise CodecError(f'PoseStamped position needs 3 values, got {len(position)}')
            self.position[:] = position
        if orientation is not None:
            if len(orientation) != 4:
                raise CodecError(f'PoseStamped orientation needs 4 values (x, y, z, w), got '
                                 f'{len(orientation)}')
            self.orientation[:] = orientation
        return self.buf

    def decode(self, data):
        """PoseSample (new arrays)."""
        if self.matches(data):
            sec, nsec = self._stamp_of(data)
            return PoseSample(sec, nsec, self.frame_id, self._doubles(data, 'pose.position.x', 3),
                              self._doubles(data, 'pose.orientation.x', 4))
        m = self.deserialize(data)
        p, q = m.pose.position, m.pose.orientation
        return PoseSample(m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id,
                          np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w]))


class ClockCodec(_Codec):
    """rosgraph_msgs/Clock: the sim time of a sample."""

    msg_type = Clock
    stamp_path = 'clock'

    def __init__(self):
        super().__init__(Clock())

    def encode(self, sec, nanosec):
        """The clock's stamp into the buffer; returns the buffer."""
        self._pack_stamp(sec, nanosec)
        return self.buf

    def decode(self, data):
        """ClockSample."""
        if self.matches(data):
            return ClockSample(*self._stamp_of(data))
        m = self.deserialize(data)
        return ClockSample(m.clock.sec, m.clock.nanosec)
