"""A publisher of the per-sample topics: serialized bytes on the fast path, explicit taps.

``SamplePublisher(node, msg_type, topic, qos)`` creates the node's rclpy publisher and
publishes CDR bytes (a codec's buffer, :mod:`flexbot_runtime.codecs`) through the rcl handle
(:func:`flexbot_runtime.rclpy_private.raw_publish_function`): ``sp.publish(data)``.

In-process taps: ``sp.add_tap(fn)`` makes every later ``publish(data)`` also call ``fn(b)``
with the message's bytes ``b`` (an immutable copy, made once per message and shared by the
taps; ``data`` itself is a codec's buffer that the next sample overwrites), right after the
middleware took it, in the publishing thread. The composed stack's recorder records the
per-sample topics this way (:meth:`flexbot_control.bag.recorder_node.Recorder.record_in_process`),
tests count what was sent. Without taps ``publish`` *is* the rcl handle's publish: no Python
frame of ours per message.

``topic_name`` is the resolved name (after ``--ros-args -r`` remapping and the namespace), the
name observers and the recorder see; the nodes keep their SamplePublishers as attributes and in
``node.sample_publishers``, so no fast path looks a publisher up by its literal topic string.
"""
from .rclpy_private import raw_publish_function


class SamplePublisher:
    """See the module docstring. ``publisher``: the rclpy Publisher (its ``msg_type``,
    ``qos_profile``, matching counts); ``publish(data)``: send bytes or a bytearray."""

    __slots__ = ('publisher', 'topic_name', 'msg_type', 'publish', '_raw', '_taps')

    def __init__(self, node, msg_type, topic, qos, **kwargs):
        self.publisher = node.create_publisher(msg_type, topic, qos, **kwargs)
        self.msg_type = msg_type
        self.topic_name = self.publisher.topic_name           # resolved: remapping applies
        self._raw = raw_publish_function(self.publisher)
        self._taps = ()
        self.publish = self._raw

    @property
    def taps(self):
        """The taps in the order they are called."""
        return self._taps

    def add_tap(self, tap):
        """Call ``tap(data: bytes)`` with every message published from now on (after the
        middleware took it). Returns ``tap`` (for :meth:`remove_tap`)."""
        if not callable(tap):
            raise TypeError(f'a tap of {self.topic_name} must be callable, not {tap!r}')
        self._taps = self._taps + (tap,)
        self._rebind()
        return tap

    def remove_tap(self, tap):
        """Stop calling ``tap``; ValueError if it is not a tap of this publisher."""
        if tap not in self._taps:
            raise ValueError(f'{tap!r} is not a tap of {self.topic_name}')
        taps = list(self._taps)
        taps.remove(tap)
        self._taps = tuple(taps)
        self._rebind()

    def _rebind(self):
        raw, taps = self._raw, self._taps
        if not taps:
            publish = raw
        elif len(taps) == 1:
            tap = taps[0]

            def publish(data):
                data = bytes(data)
                raw(data)
                tap(data)
        else:
            def publish(data):
                data = bytes(data)
                raw(data)
                for tap in taps:
                    tap(data)
        self.publish = publish        # one attribute store: atomic for a publishing thread

    def __repr__(self):
        return (f'SamplePublisher({self.msg_type.__name__}, {self.topic_name!r}, '
                f'{len(self._taps)} taps)')
