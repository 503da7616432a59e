"""``flexbot_control recorder``: every topic of the graph into one MCAP file (thin ROS shell).

Discovery: every ``discovery_period`` seconds the node lists the graph's topics
(``get_topic_names_and_types``) and subscribes to each new one that has a publisher, matches
``include`` (any of the regexes, ``re.search``; empty = all) and no ``exclude`` regex, is not
hidden (unless ``include_hidden``) and is not published only by this node.

Subscriptions are ``raw=True``: the callback receives the serialized CDR as it arrived and
hands it to :class:`~.writer.BagWriter` without a deserialise/serialise round trip. The QoS
requested is matched to the publishers' offers (as rosbag2's ``adapt_request_to_offers``):
reliable when every publisher is reliable, best effort otherwise; transient local when every
publisher is (latched topics such as /robot_description), volatile otherwise. History is
KEEP_LAST with a deep queue (``history_depth``, default 100000; memory is used only while it
holds a backlog), not KEEP_ALL: measured here with Fast DDS (rmw_fastrtps, Jazzy), in-process,
a 20,000-message burst from a reliable KEEP_LAST 100 publisher reached a KEEP_ALL reader only
~5,750 times, a KEEP_LAST 100000 reader 20,000 times.

Fast DDS also caps every reader at 5000 unread samples (its default ResourceLimitsQos), whatever
the ROS depth: a reader that falls behind by more than that loses messages in-process (measured:
11,916 of 20,000 with a 100 us callback). :func:`configure_fastdds_reader_limits` raises the cap
through a Fast DDS default XML profile (``FASTRTPS_DEFAULT_PROFILES_FILE``, read when the first
participant of the process is created); ``main`` calls it before ``rclpy.init`` (measured: then
all 20,000 arrived). A process that composes the recorder (``flexbot_control stack``) should call
it before its own ``rclpy.init``. Across processes, a reliable publisher resends what the reader
could not take, but only while the sample is still in the publisher's own history (its depth).
Channel metadata: ``offered_qos_profiles`` (the publishers' offers, rosbag2's YAML) and
``topic_type_hash`` (``TopicEndpointInfo.topic_type_hash``). Log time = the middleware's receive
timestamp, publish time = the source timestamp (both from the message info).

Message info needs a two-argument callback, which rclpy's EventsExecutor (Jazzy, rclpy 7.1)
cannot call ("SystemError: null argument to internal routine", checked here). With
``message_info`` = ``auto`` (default) the recorder uses it only when the node sits in one of
rclpy's Python executors (SingleThreaded/MultiThreaded) and otherwise takes the data alone, with
log time = publish time = the callback's wall time; ``on``/``off`` force either way.
Subscriptions are therefore created from the discovery timer (once the node has its executor).
On a Python executor a callback also takes whatever else is queued on its subscription
(``drain``, up to 1000): one executor wake-up then records a batch (measured in-process,
SingleThreadedExecutor: 6,000 msg/s one per wake-up, 35,000-56,000 msg/s with the drain).

In-process taps (:meth:`Recorder.record_in_process`): a publisher of the recorder's own process
(the composed stack's per-sample topics) can hand each serialised message to the file in the
call that publishes it; discovery then leaves that topic alone. Measured in the stack (direct
coupling, every topic recorded): 3.1-3.2x real time with taps, 1.8-2.7x with subscriptions.

Services: ``recorder/start`` (flexbot_msgs/srv/StartRecording, ``path``) and ``recorder/stop``
(flexbot_msgs/srv/StopRecording). The file is finished on stop, on node destruction, on context
shutdown, on Ctrl-C (SIGINT) and on SIGTERM. Per-topic counts are logged on stop.
"""
import datetime
import importlib
import os
import re
import threading
import time

import rclpy
import rclpy.executors
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden

from flexbot_runtime.fastdds import install_default_profile
from flexbot_runtime.rclpy_private import take_queued
from flexbot_runtime.spinning import sigint_without_keyboard_interrupt

from .schema import SchemaError
from .writer import DEFAULT_CHUNK_SIZE, BagWriter, qos_profiles_yaml

try:  # the lead's interface package; absent until the workspace is built
    from flexbot_msgs.srv import StartRecording, StopRecording
except ImportError:  # pragma: no cover - depends on the build
    StartRecording = StopRecording = None


_FASTDDS_READER_PROFILE = """<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <data_reader profile_name="flexbot_deep_reader" is_default_profile="true">
      <topic>
        <resourceLimitsQos>
          <max_samples>{n}</max_samples>
          <max_instances>1</max_instances>
          <max_samples_per_instance>{n}</max_samples_per_instance>
          <allocated_samples>100</allocated_samples>
        </resourceLimitsQos>
      </topic>
    </data_reader>
  </profiles>
</dds>
"""


def configure_fastdds_reader_limits(max_samples=200000):
    """Let Fast DDS readers of this process queue ``max_samples`` unread samples (default 5000).

    Call before the process's first ``rclpy.init``. Does nothing (returns None) when another
    RMW is selected or ``FASTRTPS_DEFAULT_PROFILES_FILE`` is already set; else writes a default
    data-reader XML profile to a temporary file, points the variable at it and returns its path.
    Only the resource limits are set; the ROS QoS of each entity still applies on top.
    """
    rmw = os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    if not rmw.startswith('rmw_fastrtps') or os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE'):
        return None
    max_samples = int(max_samples)
    if max_samples <= 0:
        raise ValueError(f'max_samples must be positive, got {max_samples}')
    return install_default_profile(_FASTDDS_READER_PROFILE.format(n=max_samples))


def import_message_class(type_name):
    """``pkg/msg/Type`` -> the Python message class (raises ValueError if unavailable)."""
    parts = type_name.split('/')
    if len(parts) != 3 or not all(parts):
        raise ValueError(f'malformed type name {type_name!r}')
    pkg, ns, name = parts
    try:
        return getattr(importlib.import_module(f'{pkg}.{ns}'), name)
    except (ImportError, AttributeError) as err:
        raise ValueError(f'message type {type_name} is not importable here: {err}') from None


def default_output(directory='bags'):
    """``<directory>/flexbot_<YYYYmmdd_HHMMSS>.mcap``, made unique with a suffix if needed."""
    stamp = datetime.datetime.now().strftime('%Y%m%d_%H%M%S')
    base = os.path.join(directory, f'flexbot_{stamp}')
    path, n = base + '.mcap', 1
    while os.path.exists(path):
        path, n = f'{base}_{n}.mcap', n + 1
    return path


def resolve_output(path):
    """A file path for ``path``: ``.mcap`` name as is; a directory (or '') -> timestamped file."""
    if not path:
        return default_output()
    if path.endswith('.mcap') and not os.path.isdir(path):
        return path
    return default_output(path)


def subscription_qos(offers, history_depth):
    """The QoS to request for a topic given its publishers' offered QoSProfiles."""
    reliable = bool(offers) and all(
        o.reliability == ReliabilityPolicy.RELIABLE for o in offers)
    transient = bool(offers) and all(
        o.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=history_depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)


class Recorder(Node):
    """Records every topic of the graph (see the module docstring). Node name 'recorder'."""

    def __init__(self, node_name='recorder', **kwargs):
        super().__init__(node_name, **kwargs)
        d = ParameterDescriptor
        self.declare_parameter('output', '', d(
            description='Output .mcap file, or a directory for a timestamped file '
                        '(default: ./bags/flexbot_<date>_<time>.mcap)'))
        self.declare_parameter('include', Parameter.Type.STRING_ARRAY, d(
            description='Regexes (re.search) of topics to record; empty: every topic'))
        self.declare_parameter('exclude', Parameter.Type.STRING_ARRAY, d(
            description='Regexes (re.search) of topics not to record'))
        self.declare_parameter('include_hidden', False, d(
            description='Also record hidden topics (a name token starting with _)'))
        self.declare_parameter('chunk_size', DEFAULT_CHUNK_SIZE, d(
            description='MCAP chunk size [bytes]; bounds what a killed recorder loses'))
        self.declare_parameter('compression', 'zstd', d(
            description='Chunk compression: zstd, lz4 or none'))
        self.declare_parameter('autostart', True, d(
            description='Start recording to output at start-up (else wait for recorder/start)'))
        self.declare_parameter('discovery_period', 0.5, d(
            description='Period of the search for new topics [s]'))
        self.declare_parameter('history_depth', 100000, d(
            description='KEEP_LAST depth of the subscriptions (the backlog they can hold)'))
        self.declare_parameter('message_info', 'auto', d(
            description='Take receive/source timestamps from the message info: auto (when on '
                        'a Python executor; the EventsExecutor cannot), on or off'))
        self.declare_parameter('drain', 1000, d(
            description='Messages a callback may take from its queue at once (Python '
                        'executors; 0: one per callback)'))
        self.declare_parameter('flush_period', 0.0, d(
            description='Finish the open chunk every this many seconds (0: only when full; '
                        'range 0 .. 86400)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=86400.0,
                                                     step=0.0)]))

        self._include = [self._regex(p, 'include') for p in self._string_list('include')]
        self._exclude = [self._regex(p, 'exclude') for p in self._string_list('exclude')]
        self._include_hidden = bool(self.get_parameter('include_hidden').value)
        self._chunk_size = int(self.get_parameter('chunk_size').value)
        self._compression = str(self.get_parameter('compression').value)
        self._history_depth = int(self.get_parameter('history_depth').value)
        period = float(self.get_parameter('discovery_period').value)
        flush_period = float(self.get_parameter('flush_period').value)
        if self._chunk_size <= 0:
            raise ValueError(f'chunk_size must be positive, got {self._chunk_size}')
        if self._compression not in ('zstd', 'lz4', 'none'):
            raise ValueError(f"compression must be zstd, lz4 or none, got {self._compression!r}")
        if not period > 0:
            raise ValueError(f'discovery_period must be positive, got {period}')
        self._drain = int(self.get_parameter('drain').value)
        if self._drain < 0:
            raise ValueError(f'drain must be >= 0, got {self._drain}')
        self._message_info = str(self.get_parameter('message_info').value)
        if self._message_info not in ('auto', 'on', 'off'):
            raise ValueError(f"message_info must be auto, on or off, got {self._message_info!r}")
        if self._history_depth <= 0:
            raise ValueError(f'history_depth must be positive, got {self._history_depth}')

        self._lock = threading.Lock()
        self._local = {}       # topic -> (type name, qos yaml, type hash) of in-process taps
        self._local_cid = {}   # topic -> channel id in the current file
        self._writer = None
        self._generation = 0
        self._subs = {}        # topic -> Subscription
        self._skipped = {}     # topic -> reason (logged once)
        self._last_path = ''
        self._last_counts = {}
        self._discovery_timer = self.create_timer(period, self._discover)
        self._flush_timer = (self.create_timer(flush_period, self._flush)
                             if flush_period > 0 else None)
        if StartRecording is not None:
            self._start_srv = self.create_service(StartRecording, 'recorder/start',
                                                  self._on_start)
            self._stop_srv = self.create_service(StopRecording, 'recorder/stop', self._on_stop)
        else:
            self.get_logger().warning(
                'flexbot_msgs is not importable: recorder/start and recorder/stop are '
                'not offered (build the workspace)')
        self.context.on_shutdown(self._on_context_shutdown)
        if self.get_parameter('autostart').value:
            self.start_recording(str(self.get_parameter('output').value))

    # -- parameters ---------------------------------------------------------------------
    def _string_list(self, name):
        try:
            value = self.get_parameter(name).value
        except ParameterUninitializedException:
            return []
        return [v for v in (value or []) if v]

    @staticmethod
    def _regex(pattern, what):
        try:
            return re.compile(pattern)
        except re.error as err:
            raise ValueError(f'{what} pattern {pattern!r} is not a valid regex: {err}') from None

    # -- public API ---------------------------------------------------------------------
    @property
    def recording(self):
        return self._writer is not None

    @property
    def path(self):
        """The file being written, or the last one written."""
        return self._writer.path if self._writer is not None else self._last_path

    def topic_counts(self):
        """``{topic: messages written}`` of the current (or last) file."""
        with self._lock:
            if self._writer is not None:
                return self._writer.topic_counts()
            return dict(self._last_counts)

    def start_recording(self, path=''):
        """Open a new file (see :func:`resolve_output`) and subscribe; returns its path.

        Raises ValueError when already recording or when the file cannot be created.
        """
        if self._writer is not None:
            raise ValueError(f'already recording to {self._writer.path}')
        path = resolve_output(path or str(self.get_parameter('output').value))
        writer = BagWriter(path, chunk_size=self._chunk_size, compression=self._compression)
        with self._lock:
            self._writer = writer
            self._generation += 1
            self._skipped.clear()
            self._local_cid = {t: writer.add_topic(t, *meta) for t, meta in self._local.items()}
        self.get_logger().info(f'recording to {path}')
        if self.executor is not None:
            self._discover()  # else the discovery timer subscribes once the node spins
        return path

    def record_in_process(self, publisher):
        """A tap for a publisher of this process (the composed stack's per-sample topics):
        returns ``write(data: bytes)``, to be called with each serialised message the publisher
        sends. The message goes straight into the open file (log time = publish time = the
        call's wall time), without a subscription, a middleware delivery and an executor
        callback per message; discovery leaves the topic to the tap. Call before the node
        spins; the channel's QoS and type hash are the publisher's. None when the recorder's
        include/exclude leave the topic out."""
        topic = publisher.topic_name
        if not self._wanted(topic):
            return None
        cls = publisher.msg_type
        type_name = f'{cls.__module__.split(".")[0]}/msg/{cls.__name__}'
        type_hash = ''
        for info in self.get_publishers_info_by_topic(topic):
            if str(info.topic_type_hash).startswith('RIHS01_'):
                type_hash = str(info.topic_type_hash)
                break
        meta = (type_name, qos_profiles_yaml([publisher.qos_profile]), type_hash)
        lock, now = self._lock, time.time_ns
        with lock:
            self._local[topic] = meta
            if self._writer is not None:
                self._local_cid[topic] = self._writer.add_topic(topic, *meta)

        def write(data):
            with lock:
                writer = self._writer
                if writer is not None:
                    t = now()
                    writer.write(self._local_cid[topic], data, t, t)
        return write

    def stop_recording(self):
        """Finish the file; returns ``(path, {topic: count})`` or None if not recording."""
        for sub in list(self._subs.values()):
            try:
                self.destroy_subscription(sub)
            except Exception:  # the context may be gone already
                pass
        self._subs.clear()
        return self._close_writer()

    def _close_writer(self):
        with self._lock:
            writer, self._writer = self._writer, None
            if writer is None:
                return None
            counts = writer.close()
            self._last_path, self._last_counts = writer.path, counts
        total = sum(counts.values())
        lines = [f'  {t}: {n}' for t, n in sorted(counts.items())]
        self._log_info(f'finished {writer.path}: {total} messages on {len(counts)} topics'
                       + ('\n' + '\n'.join(lines) if lines else ''))
        return writer.path, counts

    def _log_info(self, text):
        try:
            self.get_logger().info(text)
        except Exception:  # logging may be finalised at shutdown
            print(text, flush=True)

    # -- discovery ----------------------------------------------------------------------
    def _wanted(self, topic):
        if not self._include_hidden and topic_or_service_is_hidden(topic):
            return False
        if self._include and not any(r.search(topic) for r in self._include):
            return False
        return not any(r.search(topic) for r in self._exclude)

    def _skip(self, topic, reason):
        if self._skipped.get(topic) != reason:
            self._skipped[topic] = reason
            self.get_logger().warning(f'not recording {topic}: {reason}')

    def _uses_message_info(self):
        if self._message_info != 'auto':
            return self._message_info == 'on'
        return isinstance(self.executor, rclpy.executors.Executor)

    def _discover(self):
        if self._writer is None:
            return
        if self._message_info == 'auto' and self.executor is None:
            return  # the callback style depends on the executor (see the module docstring)
        me = (self.get_name(), self.get_namespace())
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs or topic in self._local or not self._wanted(topic):
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue  # no publisher yet: its QoS is unknown; try again later
            if all((i.node_name, i.node_namespace) == me for i in infos):
                continue  # only this node publishes it (its own /rosout, /parameter_events)
            type_name = infos[0].topic_type
            if len(types) > 1:
                self._skip(topic, f'several types {types}; recording {type_name} only')
            try:
                self._subscribe(topic, type_name, infos)
            except (ValueError, SchemaError) as err:
                self._skip(topic, str(err))

    def _subscribe(self, topic, type_name, infos):
        msg_class = import_message_class(type_name)
        offers = [i.qos_profile for i in infos]
        type_hash = str(infos[0].topic_type_hash)
        if not type_hash.startswith('RIHS01_'):
            type_hash = ''
        with self._lock:
            if self._writer is None:
                return
            cid = self._writer.add_topic(topic, type_name, qos_profiles_yaml(offers), type_hash)
            cell = []  # the subscription, for the callback's drain (set once it exists)
            callback = self._make_callback(cid, self._generation, self._uses_message_info(),
                                           cell)
        qos = subscription_qos(offers, self._history_depth)
        sub = self.create_subscription(msg_class, topic, callback, qos, raw=True)
        cell.append(sub)
        self._subs[topic] = sub
        self.get_logger().info(
            f'recording {topic} [{type_name}] {qos.reliability.name.lower()}, '
            f'{qos.durability.name.lower()}')

    def _make_callback(self, cid, generation, with_info, cell=()):
        lock = self._lock
        now = time.time_ns
        drain = self._drain

        def on_message_info(data, info):
            # Hot path: one lock, one write. Times from the middleware's message info.
            recv = info['received_timestamp'] or now()
            src = info['source_timestamp'] or recv
            with lock:
                writer = self._writer
                if writer is None or self._generation != generation:
                    return
                writer.write(cid, data, recv, src)
                if drain and cell:
                    # Take what else is queued on this subscription now, rather than one
                    # message per executor wake-up: rclpy's Python executors spend ~100 us per
                    # wake, a take costs a few. Later wake-ups then find nothing and skip.
                    try:            # rclpy's private surface: flexbot_runtime only
                        for data, info in take_queued(cell[0], drain):
                            recv = info['received_timestamp'] or now()
                            writer.write(cid, data, recv, info['source_timestamp'] or recv)
                    except Exception:  # destroyed meanwhile (stop): nothing more to take
                        pass

        def on_message(data):
            recv = now()
            with lock:
                writer = self._writer
                if writer is not None and self._generation == generation:
                    writer.write(cid, data, recv, recv)
        return on_message_info if with_info else on_message

    def _flush(self):
        with self._lock:
            if self._writer is not None:
                self._writer.flush()

    # -- services -----------------------------------------------------------------------
    def _on_start(self, request, response):
        try:
            response.path = self.start_recording(request.path)
            response.success = True
            response.message = f'recording to {response.path}'
        except (ValueError, OSError) as err:
            response.success = False
            response.message = str(err)
            response.path = self.path if self.recording else ''
        return response

    def _on_stop(self, request, response):
        result = self.stop_recording()
        if result is None:
            response.success = False
            response.message = 'not recording'
            response.path = self._last_path
            response.messages = 0
        else:
            path, counts = result
            response.success = True
            response.path = path
            response.messages = sum(counts.values())
            response.message = (f'finished {path}: {response.messages} messages on '
                                f'{len(counts)} topics')
        return response

    # -- shutdown -----------------------------------------------------------------------
    def _on_context_shutdown(self):
        # Called by Context.shutdown(): finish the file (subscriptions go with the context).
        self._close_writer()

    def destroy_node(self):
        self.stop_recording()
        return super().destroy_node()


def main(args=None):
    """Entry point of ``ros2 run flexbot_control recorder``."""
    from rclpy.executors import ExternalShutdownException
    configure_fastdds_reader_limits()
    # Ctrl-C shuts down without a KeyboardInterrupt inside a write (it could lose a chunk)
    sigint_without_keyboard_interrupt()
    rclpy.init(args=args)  # installs the SIGINT and SIGTERM handlers (rclpy.signals)
    node = None
    try:
        node = Recorder()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as err:
        print(f'recorder: error: {err}', flush=True)
        return 1
    finally:
        if node is not None:
            node.stop_recording()  # the file is finished on every way out
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    import sys
    sys.exit(main())
