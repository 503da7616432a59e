"""Identification records from an MCAP bag (offline identification, issue 11 item 3; no rclpy).

A recorded identification run holds, per servo iteration, its flexbot_msgs/IterationResult on
/flexbot/servo/iteration (task, status, start time, the gains that ran) and its
flexbot_msgs/IterationSignals on /flexbot/servo/iteration_signals (injected torque, encoders,
ground truth), plus /flexbot/imu per sample (the load side of the sweep / sine by sine and the
step's second source: identification never reads the ground truth for an estimate).  That is what a real robot's servo and recorder
write too; nothing here needs the node that ran the experiment.  Read with
flexbot_control.bag.load.BagReader (the file's own schemas).

Errors (ValueError with the file and the reason): not a finished MCAP, no identification
iteration (of the joint), an iteration whose signals are missing or incomplete, samples with a
gap, IMU samples missing inside a step's window.
"""
from __future__ import annotations

import numpy as np

from flexbot_control.bag.errors import BagError
from flexbot_control.bag.load import BagReader, stamp_seconds
from flexbot_tuning.identification import JOINT_NAMES, Record

__all__ = ['RESULTS', 'SIGNALS', 'IMU', 'load_records', 'signals_to_arrays', 'gains_to_arrays']

RESULTS = '/flexbot/servo/iteration'
SIGNALS = '/flexbot/servo/iteration_signals'
IMU = '/flexbot/imu'
SIGNAL_FIELDS = ('excitation', 'motor_position', 'motor_velocity', 'load_position',
                 'load_position_ref', 'torque')


def gains_to_arrays(gains_msgs):
    """JointGains[] (name, kp, kv, ki) -> {'kp', 'kv', 'ki'} arrays in joint_1..joint_6 order."""
    out = {k: np.full(6, np.nan) for k in ('kp', 'kv', 'ki')}
    for g in gains_msgs:
        if g.name in JOINT_NAMES:
            i = JOINT_NAMES.index(g.name)
            out['kp'][i], out['kv'][i], out['ki'][i] = g.kp, g.kv, g.ki
    return out


def signals_to_arrays(sig):
    """IterationSignals (rclpy or rosbags message) -> {'time': (n,), field: (n, 6)}."""
    t = np.asarray(sig.time, dtype=float)
    n = t.size
    nj = len(sig.joint_names) or 6
    out = {'time': t}
    for k in SIGNAL_FIELDS:
        a = np.asarray(getattr(sig, k), dtype=float)
        if a.size != n * nj:
            raise ValueError(f'signal {k} holds {a.size} values, not {n} samples x {nj} joints')
        out[k] = a.reshape(n, nj)
    return out


def _task_joint(task):
    """'identification:joint_1' -> 'joint_1' (None for other tasks)."""
    if task.startswith('identification:'):
        return task.split(':', 1)[1]
    return None


def load_records(path, joint=None, method=None, with_imu=None):
    """The identification iterations of ``joint`` in the bag at ``path`` as Records, in order.

    ``method``: 'sweep' / 'sine_by_sine' (iterations whose task is identification:<joint>) or
    'step' (the pid-mode iterations of a recorded step: task 'trajectory').  Every record gets
    the IMU over its window when the bag has it (``with_imu`` None; True: required, False:
    not read).  Default: identification iterations if there are any, else step.  Returns
    (records, joint, method)."""
    try:
        with BagReader(path) as bag:
            if RESULTS not in bag.topics:
                raise ValueError(f'{path}: no {RESULTS} topic: the bag holds no servo '
                                 'iteration')
            results = [(lt, m) for _, lt, m in bag.messages([RESULTS])]
            ident = [(lt, m) for lt, m in results if _task_joint(m.task)]
            if method in (None, 'sweep', 'sine_by_sine') and ident:
                picked = ident
                method = method or 'auto'
            elif method in (None, 'step'):
                picked = [(lt, m) for lt, m in results if m.mode == 'pid']
                method = 'step'
            else:
                picked = []
            if joint is not None and method != 'step':
                picked = [(lt, m) for lt, m in picked if _task_joint(m.task) == joint]
            if not picked:
                what = f' of {joint}' if joint else ''
                raise ValueError(f'{path}: no identification iteration{what} in the bag '
                                 f'({len(results)} iterations: '
                                 f'{sorted({m.task for _, m in results}) or "none"})')
            if method == 'auto':
                joints = {_task_joint(m.task) for _, m in picked}
                if len(joints) > 1:
                    raise ValueError(f'{path}: identification iterations of several joints '
                                     f'({sorted(joints)}): name the joint')
                joint = joints.pop()
            sig_msgs = ([(lt, m) for _, lt, m in bag.messages([SIGNALS])]
                        if SIGNALS in bag.topics else [])
            records = []
            for k, (lt, res) in enumerate(picked):
                # the servo publishes an iteration's signals right after its result
                nxt = next((lt2 for lt2, _ in results if lt2 > lt), None)
                cand = [m for lt2, m in sig_msgs
                        if lt2 >= lt and (nxt is None or lt2 < nxt) and
                        len(m.time) == res.samples]
                if not cand:
                    raise ValueError(f'{path}: iteration {res.iteration} ({res.task}, '
                                     f'{res.samples} samples) has no complete signals '
                                     f'message on {SIGNALS}: a gap in the record')
                arrays = signals_to_arrays(cand[0])
                rec = Record(res.task, res.status, float(res.sample_time),
                             gains_to_arrays(res.gains), arrays,
                             start_time=stamp_seconds(res.start_time),
                             meta={'iteration': int(res.iteration)})
                records.append(rec)
            want_imu = with_imu is None or with_imu
            if want_imu and IMU in bag.topics:
                _attach_imu(bag, records, path, required=bool(with_imu) or method == 'step')
            elif with_imu:
                raise ValueError(f'{path}: no {IMU} topic in the bag')
    except BagError as exc:
        raise ValueError(str(exc)) from None
    if method == 'step' and joint is None:
        # the joint that the step moved: the largest reference excursion
        s = records[-1].signals['load_position_ref']
        joint = JOINT_NAMES[int(np.argmax(np.ptp(s, axis=0)))]
    return records, joint, method


def _attach_imu(bag, records, path, required=True):
    """The IMU samples stamped inside each record's window (same stamps as the encoders), the
    topic read once.  A record missing samples: ValueError when ``required``, else it is left
    without IMU (the identification then has no load channel and says so)."""
    ts, acc = [], []
    for _, _, m in bag.messages([IMU]):
        ts.append(stamp_seconds(m.header.stamp))
        a = m.linear_acceleration
        acc.append((a.x, a.y, a.z))
    ts = np.asarray(ts, dtype=float)
    acc = np.asarray(acc, dtype=float).reshape(-1, 3)
    o = np.argsort(ts, kind='stable')
    ts, acc = ts[o], acc[o]
    for rec in records:
        n = rec.signals['time'].size
        t0 = rec.start_time
        t1 = t0 + (n - 1) * rec.dt
        lo = int(np.searchsorted(ts, t0 - 0.5 * rec.dt, side='left'))
        hi = int(np.searchsorted(ts, t1 + 0.5 * rec.dt, side='right'))
        if hi - lo < n:
            if required:
                raise ValueError(f'{path}: {n - (hi - lo)} of the {n} IMU samples of iteration '
                                 f'{rec.meta.get("iteration")} are missing: a gap in the record')
            continue
        rec.imu_t, rec.imu_acc = ts[lo:hi].copy(), acc[lo:hi].copy()
