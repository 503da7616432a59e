"""Fixed-layout CDR templates for the per-sample topics (no rclpy import).

Why by hand: the per-sample loop publishes five messages and reads one every 0.5 ms. Building
ROS message objects and letting rclpy convert and serialize them costs tens of microseconds
each; the messages of this loop have a fixed shape (six joint names, fixed frame ids), so their
serialized bytes differ from sample to sample only in numbers at fixed offsets. A template
serializes a message once (XCDR1 little endian, the encoding rmw_fastrtps puts on the wire and
rosbag2 stores) and records the byte offset of every numeric field; per sample only those bytes
are rewritten (`pack_*`) and the bytes handed to a publisher (rclpy publishes `bytes` as a
serialized message). Incoming messages of the same layout are read at the same offsets
(`matches` says whether a buffer has the template's layout; otherwise decode it generically).
The per-sample messages have named codecs on top of these templates (flexbot_runtime.codecs);
publishing through the rcl handle lives in flexbot_runtime.rclpy_private.

The encoder walks the rosidl type description of the message class (SLOT_TYPES), so it covers
any message made of basic types, strings, nested messages, arrays and sequences.
"""
import struct

import numpy as np

from rosidl_parser.definition import (AbstractNestedType, AbstractSequence, AbstractString,
                                      AbstractWString, Array, BasicType, NamespacedType)

# CDR encapsulation header: representation id CDR_LE (0x0001), options 0.
ENCAPSULATION = b'\x00\x01\x00\x00'
_HDR = len(ENCAPSULATION)

_BASIC = {
    'boolean': ('?', 1), 'octet': ('B', 1), 'char': ('B', 1), 'uint8': ('B', 1),
    'int8': ('b', 1), 'int16': ('h', 2), 'uint16': ('H', 2), 'int32': ('i', 4),
    'uint32': ('I', 4), 'int64': ('q', 8), 'uint64': ('Q', 8), 'float': ('f', 4),
    'double': ('d', 8), 'float32': ('f', 4), 'float64': ('d', 8), 'long double': ('d', 8),
}


class _Writer:
    def __init__(self):
        self.buf = bytearray(ENCAPSULATION)
        self.offsets = {}

    def align(self, n):
        pad = (-(len(self.buf) - _HDR)) % n
        self.buf.extend(b'\x00' * pad)

    def basic(self, typename, value, path):
        fmt, size = _BASIC[typename]
        self.align(size)
        self.offsets[path] = len(self.buf)
        if fmt == 'B' and isinstance(value, (bytes, str)):
            value = ord(value) if isinstance(value, str) else value[0]
        self.buf.extend(struct.pack('<' + fmt, value))

    def string(self, value, path):
        data = value.encode('utf-8') + b'\x00'
        self.align(4)
        self.offsets[path] = len(self.buf)
        self.buf.extend(struct.pack('<I', len(data)))
        self.buf.extend(data)

    def sequence_header(self, count, path):
        self.align(4)
        self.offsets[path + '#count'] = len(self.buf)
        self.buf.extend(struct.pack('<I', count))


def _write_value(w, slot_type, value, path):
    if isinstance(slot_type, BasicType):
        w.basic(slot_type.typename, value, path)
    elif isinstance(slot_type, AbstractWString):
        raise TypeError(f'{path}: wstring is not supported by the CDR templates')
    elif isinstance(slot_type, AbstractString):
        w.string(value, path)
    elif isinstance(slot_type, NamespacedType):
        _write_message(w, value, path)
    elif isinstance(slot_type, AbstractNestedType):
        items = list(value)
        if isinstance(slot_type, AbstractSequence):
            w.sequence_header(len(items), path)
        elif isinstance(slot_type, Array) and len(items) != slot_type.size:
            raise ValueError(f'{path}: array needs {slot_type.size} elements')
        vt = slot_type.value_type
        if isinstance(vt, BasicType):
            fmt, size = _BASIC[vt.typename]
            w.align(size)
            w.offsets[path] = len(w.buf)          # start of the element data
        for i, item in enumerate(items):
            _write_value(w, vt, item, f'{path}[{i}]')
    else:  # pragma: no cover - rosidl has no other kinds
        raise TypeError(f'{path}: unsupported type {slot_type!r}')


def _write_message(w, msg, prefix):
    fields = list(msg.get_fields_and_field_types())
    for name, slot_type in zip(fields, type(msg).SLOT_TYPES):
        _write_value(w, slot_type, getattr(msg, name), f'{prefix}.{name}' if prefix else name)


def serialize(msg) -> bytes:
    """CDR bytes of a ROS message instance (exactly what a raw subscription receives)."""
    w = _Writer()
    _write_message(w, msg, '')
    return bytes(w.buf)


class CdrTemplate:
    """The serialized bytes of one message shape, with offsets of its numeric fields.

    ``t = CdrTemplate(JointState(name=[...], position=[0.0]*6, ...))``; then per sample
    ``t.pack_stamp('header.stamp', sec, nanosec)``, ``t.pack_doubles('position', array)``
    and ``publisher.publish(t.tobytes())``. Offsets of sequences point at their first element.
    """

    def __init__(self, msg):
        w = _Writer()
        _write_message(w, msg, '')
        self.buf = w.buf
        self.offsets = w.offsets
        self.size = len(w.buf)
        self.msg_type = type(msg)
        self._d = struct.Struct('<d')
        self._stamp = struct.Struct('<iI')
        self._doubles = {}

    def offset(self, path):
        try:
            return self.offsets[path]
        except KeyError:
            raise KeyError(f'{self.msg_type.__name__} has no field {path!r} in this template') from None

    def pack_stamp(self, path, sec, nanosec):
        self._stamp.pack_into(self.buf, self.offsets[path + '.sec'], sec, nanosec)

    def stamp_packer(self, path='header.stamp'):
        """``pack(sec, nanosec)`` writing the stamp at path (offset resolved once: the
        per-sample fast path of :meth:`pack_stamp`)."""
        import functools
        return functools.partial(self._stamp.pack_into, self.buf, self.offset(path + '.sec'))

    def pack_double(self, path, value):
        self._d.pack_into(self.buf, self.offsets[path], value)

    def pack_doubles(self, path, values):
        """Write consecutive float64 values (a numpy float64 array or a sequence) at path."""
        off = self.offsets[path]
        data = values.tobytes() if hasattr(values, 'tobytes') else struct.pack(
            f'<{len(values)}d', *values)
        self.buf[off:off + len(data)] = data

    def doubles_view(self, path, count):
        """A float64 numpy view of ``count`` values at path in the template's buffer: writing
        into it (np.copyto, out=) fills the message in place (the per-sample fast path: one
        ufunc-level copy instead of tobytes + a slice assignment). The view stays valid as long
        as the template; the buffer is never resized."""
        return np.frombuffer(self.buf, dtype='<f8', count=count, offset=self.offset(path))

    def tobytes(self) -> bytes:
        return bytes(self.buf)

    def matches(self, data, fixed_until=None) -> bool:
        """True if `data` has this template's size and identical bytes in [start, fixed_until)
        (e.g. the names), i.e. its numbers sit at this template's offsets."""
        if len(data) != self.size:
            return False
        if fixed_until is None:
            return True
        start = fixed_until[0]
        end = fixed_until[1]
        return data[start:end] == self.buf[start:end]

    def read_stamp(self, data, path='header.stamp'):
        return self._stamp.unpack_from(data, self.offsets[path + '.sec'])

    def read_doubles(self, data, path, count):
        off = self.offsets[path]
        return struct.unpack_from(f'<{count}d', data, off)

