"""Load signals from a FlexBot bag into numpy arrays (no rclpy).

Messages are decoded with the definitions stored IN THE FILE: every schema of the bag is
registered in a fresh :mod:`rosbags` typestore (``get_types_from_msg`` for ``ros2msg``,
``get_types_from_idl`` for ``ros2idl``), so a bag recorded with custom flexbot_msgs types loads
on a machine without them. Reading uses the MCAP summary (chunk indexes), so asking for one
topic decompresses only the chunks that hold it.

Times: ``log_time`` is the recorder's receive time [ns]; ``t`` is the message's
``header.stamp`` [s] (sim time when the graph runs on /clock). Iteration windows
(:func:`load_iteration`) are selected on ``t``.
"""
import os

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_typestore, get_types_from_idl, get_types_from_msg

from .errors import BagError, check_mcap_file
from .schema import SEPARATOR

#: Topics of the contract (DESIGN.md section 3).
ENCODERS = '/flexbot/motor/encoders'
LOAD_JOINT_STATES = '/flexbot/load/joint_states'
MOTOR_COMMAND = '/flexbot/motor/command'
ITERATION = '/flexbot/servo/iteration'
SIGNALS_TYPE = 'flexbot_msgs/msg/IterationSignals'
RESULT_TYPE = 'flexbot_msgs/msg/IterationResult'


def _types_of_schema(encoding, name, text):
    if encoding == 'ros2msg':
        return get_types_from_msg(text, name)
    if encoding in ('ros2idl', 'omgidl'):
        types = {}
        sep = SEPARATOR + '\n'
        if text.startswith(f'{sep}IDL: '):
            for part in text.split(sep)[1:]:
                _, idl = part.split('\n', 1)
                types.update(get_types_from_idl(idl))
        else:
            types.update(get_types_from_idl(text))
        return types
    raise BagError(f'schema {name!r} has encoding {encoding!r}, which cannot be decoded')


class BagReader:
    """An open, finished MCAP bag with a typestore built from its own schemas.

    ``with BagReader(path) as bag: bag.topics; bag.messages(['/a'])``. Raises BagError for a
    missing, unfinished or non-MCAP file or an undecodable schema.
    """

    def __init__(self, path):
        self.path = os.fspath(path)
        check_mcap_file(self.path, require_footer=True)
        self._file = open(self.path, 'rb')
        try:
            self._reader = make_reader(self._file)
            summary = self._reader.get_summary()
            if summary is None:
                raise BagError(f'{self.path}: the MCAP file has no summary section')
            self.topics = {}
            self.channels = summary.channels
            types = {}
            for ch in summary.channels.values():
                sch = summary.schemas.get(ch.schema_id)
                if sch is None:
                    continue
                if ch.message_encoding != 'cdr':
                    continue
                self.topics[ch.topic] = sch.name
                try:
                    types.update(_types_of_schema(sch.encoding, sch.name,
                                                  sch.data.decode('utf-8')))
                except BagError:
                    raise
                except Exception as err:
                    raise BagError(f'{self.path}: schema of {sch.name} on {ch.topic} cannot be '
                                   f'parsed ({type(err).__name__}: {err})') from None
            self.typestore = get_typestore(Stores.EMPTY)
            self.typestore.register(types)
        except BagError:
            self._file.close()
            raise
        except (McapError, OSError, ValueError, KeyError, EOFError) as err:
            self._file.close()
            raise BagError(f'{self.path}: malformed MCAP file ({type(err).__name__}: {err})') \
                from None

    def messages(self, topics=None, start_ns=None, end_ns=None):
        """Yield ``(topic, log_time_ns, msg)`` in log-time order; ``end_ns`` exclusive."""
        if topics is not None:
            topics = list(topics)
            missing = [t for t in topics if t not in self.topics]
            if missing:
                raise BagError(f'{self.path}: no topic {", ".join(missing)} in the bag '
                               f'(topics: {", ".join(sorted(self.topics)) or "none"})')
        deser = self.typestore.deserialize_cdr
        try:
            for schema, channel, message in self._reader.iter_messages(
                    topics=topics, starting_at=start_ns, ending_before=end_ns,
                    log_time_order=True):
                if schema is None or channel.topic not in self.topics:
                    continue
                yield channel.topic, message.log_time, deser(message.data, schema.name)
        except BagError:
            raise
        except Exception as err:
            raise BagError(f'{self.path}: cannot decode messages ({type(err).__name__}: {err})') \
                from None

    def close(self):
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def load_topic(path, topic, start_ns=None, end_ns=None):
    """All messages of ``topic`` as a list of ``(log_time_ns, msg)`` (decoded dataclasses)."""
    with BagReader(path) as bag:
        return [(t, m) for _, t, m in bag.messages([topic], start_ns, end_ns)]


def stamp_seconds(stamp):
    """builtin_interfaces/Time -> float seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def _in_window(t, t_start, t_end):
    mask = np.ones(t.shape, dtype=bool)
    if t_start is not None:
        mask &= t >= t_start
    if t_end is not None:
        mask &= t <= t_end
    return mask


def _stack(rows, width):
    """Rows of possibly empty float arrays -> (N, width) array, NaN for an empty row."""
    out = np.full((len(rows), width), np.nan)
    for i, row in enumerate(rows):
        if len(row):
            if len(row) != width:
                raise BagError(f'array of length {len(row)} where {width} were expected')
            out[i] = row
    return out


def joint_states_to_arrays(messages):
    """``[(log_time_ns, JointState)]`` -> dict of numpy arrays (see :func:`load_joint_states`)."""
    names = None
    t = np.empty(len(messages))
    log_time = np.empty(len(messages), dtype=np.int64)
    pos, vel, eff = [], [], []
    for i, (lt, msg) in enumerate(messages):
        if names is None:
            names = list(msg.name)
        elif list(msg.name) != names:
            raise BagError(f'joint names change within the topic: {names} then {list(msg.name)}')
        t[i] = stamp_seconds(msg.header.stamp)
        log_time[i] = lt
        pos.append(msg.position)
        vel.append(msg.velocity)
        eff.append(msg.effort)
    names = names or []
    width = len(names)
    return {'t': t, 'log_time': log_time, 'name': names,
            'position': _stack(pos, width), 'velocity': _stack(vel, width),
            'effort': _stack(eff, width)}


def load_joint_states(path, topic, t_start=None, t_end=None):
    """sensor_msgs/JointState messages of ``topic`` as arrays.

    Returns ``{'t': (N,) header stamps [s], 'log_time': (N,) [ns], 'name': [J names],
    'position'|'velocity'|'effort': (N, J)}`` (NaN where a message left an array empty),
    restricted to ``t_start <= t <= t_end`` [s] when given.
    """
    data = joint_states_to_arrays(load_topic(path, topic))
    return _select(data, _in_window(data['t'], t_start, t_end))


def _select(data, mask):
    return {k: (v[mask] if isinstance(v, np.ndarray) else v) for k, v in data.items()}


def _fields(msg):
    return [f for f in getattr(msg, '__dataclass_fields__', {}) if not f.startswith('_')]


def messages_to_arrays(messages):
    """Generic message list -> arrays: header.stamp -> 't' [s], numeric scalars -> (N,),
    numeric arrays -> (N, width) (NaN-padded), string and string-list fields taken from the
    first message; nested messages other than Time/Header are skipped."""
    out = {'t': np.empty(len(messages)),
           'log_time': np.array([lt for lt, _ in messages], dtype=np.int64)}
    if not messages:
        return out
    first = messages[0][1]
    for name in _fields(first):
        value = getattr(first, name)
        if name == 'header' and hasattr(value, 'stamp'):
            out['t'] = np.array([stamp_seconds(m.header.stamp) for _, m in messages])
        elif hasattr(value, 'sec') and hasattr(value, 'nanosec'):
            out[name] = np.array([stamp_seconds(getattr(m, name)) for _, m in messages])
        elif isinstance(value, np.ndarray) and value.dtype.kind in 'biuf':
            rows = [np.asarray(getattr(m, name), dtype=float) for _, m in messages]
            width = max((len(r) for r in rows), default=0)
            arr = np.full((len(rows), width), np.nan)
            for i, r in enumerate(rows):
                arr[i, :len(r)] = r
            out[name] = arr
        elif isinstance(value, (bool, int, float, np.number)):
            out[name] = np.array([getattr(m, name) for _, m in messages])
        elif isinstance(value, str):
            out[name] = [getattr(m, name) for _, m in messages]
        elif isinstance(value, list) and all(isinstance(v, str) for v in value):
            out[name] = list(value)
    if 'header' not in _fields(first):
        out['t'] = out['log_time'] * 1e-9
    return out


def _pick_result(results, iteration):
    """Index in ``results`` of iteration ``iteration`` (its counter; None: the last one)."""
    if not results:
        raise BagError('the bag holds no iteration results')
    if iteration is None:
        return len(results) - 1
    if isinstance(iteration, bool) or not isinstance(iteration, (int, np.integer)):
        raise ValueError(f'iteration must be an integer, got {iteration!r}')
    if 'iteration' in _fields(results[0][1]):
        found = [i for i, (_, m) in enumerate(results) if m.iteration == iteration]
        if not found:
            have = [int(m.iteration) for _, m in results]
            raise BagError(f'no iteration {iteration} in the bag (iterations: {have})')
        return found[-1]
    if not 1 <= iteration <= len(results):  # no counter field: the n-th result (1-based)
        raise BagError(f'no iteration {iteration}: the bag holds {len(results)}')
    return iteration - 1


def _iteration_window(results, idx, stream):
    """Time window [s, stamp clock of ``stream``] of the iteration of ``results[idx]``.

    In order of preference: the result's ``start_time``..``end_time`` when set; else its
    ``samples`` x ``sample_time`` ending at the last ``stream`` sample received before the
    result; else the ``stream`` samples received between the previous result and this one.
    ``stream`` = ``(t [s], log_time [ns])`` arrays of a per-sample topic (or None); the two last
    ways work whatever clock the result's header is stamped with, since they go by receive time.
    """
    lt, msg = results[idx]
    fields = _fields(msg)
    if 'start_time' in fields and 'end_time' in fields:
        t0, t1 = stamp_seconds(msg.start_time), stamp_seconds(msg.end_time)
        if t1 > t0:
            return t0, t1
    if stream is None or not len(stream[0]):
        return None, None
    t, log_time = stream
    before = np.searchsorted(log_time, lt, side='right')  # samples received before the result
    if before == 0:
        return None, None
    t1 = float(t[before - 1])
    samples = int(getattr(msg, 'samples', 0) or 0)
    dt = float(getattr(msg, 'sample_time', 0.0) or 0.0)
    if samples > 0 and dt > 0:
        return t1 - (samples - 1) * dt - 0.5 * dt, t1 + 0.5 * dt
    first = 0 if idx == 0 else np.searchsorted(log_time, results[idx - 1][0], side='right')
    return float(t[min(first, before - 1)]), t1


def load_iteration(path, iteration=None, t_start=None, t_end=None, *,
                   encoders=ENCODERS, load=LOAD_JOINT_STATES, command=MOTOR_COMMAND,
                   results=ITERATION):
    """Servo signals of one iteration window as arrays.

    The window is ``[t_start, t_end]`` [s, header-stamp clock] when either is given; otherwise
    that of the iteration ``iteration`` (its ``iteration`` counter; default the last one) of
    the IterationResult topic ``results`` (see :func:`_iteration_window`: its
    ``start_time``..``end_time``, else its ``samples`` before the result was received). Without
    results and without a window, the whole bag.

    Returns ``{'window': (t0, t1), 'result': msg or None, 'encoders': ..., 'load': ...,
    'command': ..., 'signals': ...}``: ``encoders``/``load`` as :func:`load_joint_states`,
    ``command`` as :func:`messages_to_arrays` (``torque`` (N, J)), ``signals`` the
    flexbot_msgs/IterationSignals of that iteration if the bag has them (arrays reshaped to
    samples x joints, ``t`` on the stamp clock) -- each ``None`` when the topic is absent.
    """
    for name, value in (('t_start', t_start), ('t_end', t_end)):
        if value is not None and not np.isfinite(value):
            raise ValueError(f'{name} must be finite, got {value!r}')
    if t_start is not None and t_end is not None and t_end < t_start:
        raise ValueError(f't_end ({t_end}) is before t_start ({t_start})')
    with BagReader(path) as bag:
        by_window = t_start is not None or t_end is not None
        res, idx = [], None
        if not by_window:
            if results in bag.topics:
                res = [(lt, m) for _, lt, m in bag.messages([results])]
                idx = _pick_result(res, iteration)
            elif iteration is not None:
                raise BagError(f'{bag.path}: no {results} topic, so no iteration {iteration}; '
                               f'give t_start/t_end instead')
        wanted = [t for t in (encoders, load, command) if t in bag.topics]
        if not wanted:
            raise BagError(f'{bag.path}: none of {encoders}, {load}, {command} is in the bag')
        # an iteration's samples were logged after the previous result and before its own:
        # read only that log-time span (a 2 kHz bag of a long run holds millions of samples;
        # decoding them all for one iteration took minutes), with a second of margin
        lo = hi = None
        if idx is not None:
            lo = res[idx - 1][0] if idx > 0 else None
            hi = res[idx][0] + 1_000_000_000
        per_topic = {t: [] for t in wanted}
        for topic, lt, msg in bag.messages(wanted, start_ns=lo, end_ns=hi):
            per_topic[topic].append((lt, msg))
        arrays = {}
        for key, topic in (('encoders', encoders), ('load', load)):
            if topic in per_topic:
                arrays[key] = joint_states_to_arrays(per_topic[topic])
        if command in per_topic:
            arrays['command'] = messages_to_arrays(per_topic[command])
        result = None
        if idx is not None:
            result = res[idx][1]
            ref = next((arrays[k] for k in ('encoders', 'load', 'command') if k in arrays), None)
            t_start, t_end = _iteration_window(
                res, idx, (ref['t'], ref['log_time']) if ref is not None else None)
        out = {'window': (t_start, t_end), 'result': result}
        for key in ('encoders', 'load', 'command'):
            data = arrays.get(key)
            out[key] = None if data is None else _select(data, _in_window(data['t'], t_start,
                                                                          t_end))
        span = None
        if idx is not None:  # log-time span in which this iteration's signals may have come
            span = (res[idx - 1][0] if idx > 0 else None, res[idx][0],
                    res[idx + 1][0] if idx + 1 < len(res) else None)
        out['signals'] = _load_signals(bag, span, result)
    return out


def _load_signals(bag, span, result):
    """The IterationSignals message of the chosen iteration: one recorded nearer (in log time)
    to this iteration's result than to the previous or next result (None if there is none)."""
    topics = [t for t, typ in bag.topics.items() if typ == SIGNALS_TYPE]
    if not topics or span is None:
        return None
    before, at, after = span
    msgs = [(lt, m) for _, lt, m in bag.messages(topics, start_ns=before, end_ns=after)
            if (before is None or at - lt < lt - before)
            and (after is None or lt - at < after - lt)]
    if not msgs:
        return None
    lt, sig = min(msgs, key=lambda x: abs(x[0] - at))
    names = list(sig.joint_names)
    n_j = len(names)
    n_s = len(sig.time)
    out = {'name': names, 'time': np.asarray(sig.time, dtype=float)}
    t_off = stamp_seconds(result.start_time) if result is not None and \
        'start_time' in _fields(result) else 0.0
    out['t'] = out['time'] + t_off
    for field in _fields(sig):
        if field in ('joint_names', 'time'):
            continue
        arr = np.asarray(getattr(sig, field), dtype=float)
        if n_s and n_j and arr.size == n_s * n_j:
            out[field] = arr.reshape(n_s, n_j)
        elif n_s and arr.size % n_s == 0 and arr.size:
            out[field] = arr.reshape(n_s, arr.size // n_s)
        else:
            out[field] = arr
    return out
