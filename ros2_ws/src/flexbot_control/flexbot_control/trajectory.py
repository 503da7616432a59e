"""Load-side joint trajectories at the servo rate (the theta_l,ref of Fig 2.6), validated.

A trajectory comes either as sparse points, like trajectory_msgs/JointTrajectory (times from
start, positions, optionally velocities and accelerations) that are interpolated and resampled at
the servo rate, or dense (already at the servo rate).

Interpolants (scipy), chosen by what the points carry:
- positions only: one quintic B-spline through all points
  (``scipy.interpolate.make_interp_spline``, k=5) with zero velocity and zero acceleration at both
  ends, so the robot starts and stops at rest; it is C4, so dq and ddq are smooth;
- positions and velocities: piecewise cubic Hermite (``scipy.interpolate.BPoly.from_derivatives``);
- positions, velocities and accelerations: piecewise quintic Hermite (``BPoly.from_derivatives``).
dq and ddq are the interpolant's exact derivatives (spline derivatives), not finite differences.
Dense samples without derivatives are differentiated the same way, through a quintic interpolating
spline (not-a-knot ends).

Validation raises ValueError with a message: non-empty, finite, strictly increasing times, 6 joints
with known names (reordered by name into joint_1..joint_6), within the position limits and the
velocity limits (arrays, when given).
"""

from __future__ import annotations

import array
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import BPoly, make_interp_spline

JOINT_NAMES = ('joint_1', 'joint_2', 'joint_3', 'joint_4', 'joint_5', 'joint_6')
_LIMIT_TOL = 1e-9


@dataclass
class Trajectory:
    """A load-side reference at the servo rate: t (T,), q, dq, ddq (T, 6), columns joint_names."""
    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    joint_names: tuple = JOINT_NAMES
    name: str = ''
    meta: dict = field(default_factory=dict)

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else float('nan')

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def __len__(self) -> int:
        return len(self.t)


# ---- validation helpers -------------------------------------------------------------------------
def _finite_2d(name, a, n_rows=None, n_cols=None) -> np.ndarray:
    try:
        arr = np.array(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be numeric') from exc
    if arr.ndim != 2:
        raise ValueError(f'{name} must be a 2-D array (points x joints), got shape {arr.shape}')
    if n_rows is not None and arr.shape[0] != n_rows:
        raise ValueError(f'{name} has {arr.shape[0]} points, expected {n_rows}')
    if n_cols is not None and arr.shape[1] != n_cols:
        raise ValueError(f'{name} has {arr.shape[1]} joints per point, expected {n_cols}')
    if not np.all(np.isfinite(arr)):
        i, j = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f'{name} has a non-finite value at point {i}, joint column {j}')
    return arr


def joint_order(joint_names, expected=JOINT_NAMES) -> np.ndarray:
    """Column permutation that reorders ``joint_names`` into ``expected`` (ValueError if none)."""
    names = [str(n) for n in joint_names]
    unknown = [n for n in names if n not in expected]
    if unknown:
        raise ValueError(f'unknown joint names {unknown}; valid names are {list(expected)}')
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise ValueError(f'duplicate joint names {dup}')
    missing = [n for n in expected if n not in names]
    if missing:
        raise ValueError(f'missing joints {missing}: a trajectory must give all of '
                         f'{list(expected)}')
    return np.array([names.index(n) for n in expected])


def _limits(name, v, n):
    if v is None:
        return None
    arr = np.array(v, dtype=float)
    if arr.shape != (n,) or np.any(np.isnan(arr)):
        raise ValueError(f'{name} must be {n} numbers, got {v!r}')
    return arr


def check_limits(q, dq, position_lower=None, position_upper=None, velocity_limit=None,
                 t=None, joint_names=JOINT_NAMES, what: str = 'trajectory') -> None:
    """Raise ValueError naming joint, time and value if q or dq leave the limits (tol. 1e-9)."""
    n = q.shape[1]
    lo = _limits('position_lower', position_lower, n)
    hi = _limits('position_upper', position_upper, n)
    vl = _limits('velocity_limit', velocity_limit, n)
    tt = np.arange(len(q)) if t is None else t
    unit = 's' if t is not None else '(sample)'
    if lo is not None and hi is not None and np.any(lo > hi):
        raise ValueError(f'position_lower must not exceed position_upper, got {lo} / {hi}')
    for arr, lim, kind, cmp in ((q, lo, 'below the lower position limit', np.less),
                                (q, hi, 'above the upper position limit', np.greater)):
        if lim is None:
            continue
        bad = cmp(arr, lim + (-_LIMIT_TOL if cmp is np.less else _LIMIT_TOL))
        if np.any(bad):
            i, j = np.argwhere(bad)[0]
            raise ValueError(f'{what}: {joint_names[j]} is {kind} at t={tt[i]:.4f} {unit}: '
                             f'{arr[i, j]:.6f} rad vs limit {lim[j]:.6f} rad')
    if vl is not None and dq is not None:
        if np.any(vl <= 0):
            raise ValueError(f'velocity_limit must be > 0 per joint, got {vl}')
        bad = np.abs(dq) > vl + _LIMIT_TOL
        if np.any(bad):
            i, j = np.argwhere(bad)[0]
            raise ValueError(f'{what}: {joint_names[j]} exceeds its velocity limit '
                             f'at t={tt[i]:.4f} '
                             f'{unit}: |{dq[i, j]:.6f}| rad/s > {vl[j]:.6f} rad/s')


def _check_dt(dt) -> float:
    try:
        dt = float(dt)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'dt must be a positive number of seconds, got {dt!r}') from exc
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f'dt must be a positive finite number of seconds, got {dt!r}')
    return dt


def servo_grid(t_end: float, dt: float) -> np.ndarray:
    """Sample times 0, dt, ..., covering [0, t_end] (the last sample is at or just after t_end)."""
    n = int(np.ceil(t_end / dt - 1e-9)) + 1
    return np.arange(n) * dt


# ---- constructors -------------------------------------------------------------------------------
def from_points(time_from_start, positions, dt, velocities=None, accelerations=None,
                joint_names=JOINT_NAMES, start_q=None, position_lower=None, position_upper=None,
                velocity_limit=None, name: str = '') -> Trajectory:
    """Interpolate sparse points (like a JointTrajectory) and resample at the servo period ``dt``.

    time_from_start (K,) strictly increasing, >= 0; positions (K, 6) [rad] (columns in the order of
    ``joint_names``, reordered into joint_1..joint_6); optional velocities/accelerations (K, 6).
    If the first point is later than t = 0, ``start_q`` (the posture at t = 0, at rest) is
    prepended; without it that is an error.  Samples after the last point (when it is not on the
    grid) hold it.
    """
    dt = _check_dt(dt)
    try:
        t = np.array(time_from_start, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError('time_from_start must be numeric') from exc
    if t.size == 0:
        raise ValueError('trajectory is empty: no points')
    if not np.all(np.isfinite(t)):
        raise ValueError('time_from_start has a non-finite value')
    if t[0] < 0:
        raise ValueError(f'time_from_start must be >= 0, got {t[0]}')
    if t.size > 1 and np.any(np.diff(t) <= 0):
        i = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise ValueError('time_from_start must be strictly increasing: '
                         f'point {i + 1} at {t[i + 1]} s '
                         f'is not after point {i} at {t[i]} s')
    names = tuple(joint_names)
    perm = joint_order(names)
    q = _finite_2d('positions', positions, t.size, len(names))[:, perm]
    v = None if velocities is None or len(velocities) == 0 else \
        _finite_2d('velocities', velocities, t.size, len(names))[:, perm]
    a = None if accelerations is None or len(accelerations) == 0 else \
        _finite_2d('accelerations', accelerations, t.size, len(names))[:, perm]
    if a is not None and v is None:
        raise ValueError('accelerations given without velocities')
    if t[0] > 0:
        if start_q is None:
            raise ValueError(f'the first point is at t={t[0]} s > 0: give start_q '
                             '(the posture at t=0)')
        q0 = _finite_2d('start_q', np.reshape(start_q, (1, -1)), 1, 6)
        t = np.concatenate([[0.0], t])
        q = np.vstack([q0, q])
        if v is not None:
            v = np.vstack([np.zeros((1, 6)), v])
        if a is not None:
            a = np.vstack([np.zeros((1, 6)), a])
    check_limits(q, v, position_lower, position_upper, velocity_limit, t=t,
                 what='trajectory points')
    tg = servo_grid(t[-1], dt)
    te = np.minimum(tg, t[-1])
    if t.size == 1:
        qg = np.repeat(q, tg.size, axis=0)
        dqg = np.zeros_like(qg)
        ddqg = np.zeros_like(qg)
        kind = 'constant'
    elif v is None:
        k = 5
        bc = ([(1, np.zeros(6)), (2, np.zeros(6))], [(1, np.zeros(6)), (2, np.zeros(6))])
        spl = make_interp_spline(t, q, k=k, bc_type=bc)
        qg, dqg, ddqg = spl(te), spl(te, 1), spl(te, 2)
        kind = 'quintic B-spline, zero end velocity and acceleration'
    else:
        derivs = [q, v] if a is None else [q, v, a]
        y = np.stack(derivs, axis=1)            # (K, order, 6)
        bp = BPoly.from_derivatives(t, y)
        qg, dqg, ddqg = bp(te), bp(te, 1), bp(te, 2)
        kind = 'cubic Hermite' if a is None else 'quintic Hermite'
    hold = tg > t[-1]
    dqg[hold] = 0.0
    ddqg[hold] = 0.0
    check_limits(qg, dqg, position_lower, position_upper, velocity_limit, t=tg,
                 what='interpolated trajectory')
    return Trajectory(tg, qg, dqg, ddqg, JOINT_NAMES, name, {'interpolant': kind, 'dt': dt})


def from_dense(q, dt, dq=None, ddq=None, joint_names=JOINT_NAMES, position_lower=None,
               position_upper=None, velocity_limit=None, name: str = '') -> Trajectory:
    """A trajectory already at the servo rate: q (T, 6) sampled every ``dt`` from t = 0.

    Missing dq/ddq are the exact derivatives of a quintic interpolating spline through the samples.
    """
    dt = _check_dt(dt)
    names = tuple(joint_names)
    perm = joint_order(names)
    q = _finite_2d('positions', q, None, len(names))
    if q.shape[0] == 0:
        raise ValueError('trajectory is empty: no samples')
    q = q[:, perm]
    t = np.arange(q.shape[0]) * dt
    if dq is not None:
        dq = _finite_2d('velocities', dq, q.shape[0], len(names))[:, perm]
    if ddq is not None:
        ddq = _finite_2d('accelerations', ddq, q.shape[0], len(names))[:, perm]
    if dq is None or ddq is None:
        if q.shape[0] >= 6:
            spl = make_interp_spline(t, q, k=5)
            dq = spl(t, 1) if dq is None else dq
            ddq = spl(t, 2) if ddq is None else ddq
        elif q.shape[0] == 1:
            dq = np.zeros_like(q) if dq is None else dq
            ddq = np.zeros_like(q) if ddq is None else ddq
        else:
            raise ValueError('a dense trajectory without velocities needs at least 6 samples '
                             f'(got {q.shape[0]}) to be differentiated')
    check_limits(q, dq, position_lower, position_upper, velocity_limit, t=t,
                 what='dense trajectory')
    return Trajectory(t, q, dq, ddq, JOINT_NAMES, name, {'interpolant': 'dense', 'dt': dt})


def _point_rows(points, attr):
    """(rows, lengths) of the attribute ``attr`` of every point: rows a (K, m) float array
    when every point holds its m values in an array('d') (rclpy's messages: one copy of the
    buffers, no Python float per value; a dense square is 24,201 points x 18 values), else a
    list of lists; lengths the set of the points' value counts."""
    vals = [getattr(p, attr) for p in points]
    lengths = {len(v) for v in vals}
    if len(lengths) == 1 and all(isinstance(v, array.array) and v.typecode == 'd'
                                 for v in vals):
        m = next(iter(lengths))
        return np.frombuffer(b''.join(vals), dtype=float).reshape(len(vals), m), lengths
    return [list(v) for v in vals], lengths


def from_joint_trajectory_msg(msg, dt, **kwargs) -> Trajectory:
    """Duck-typed trajectory_msgs/JointTrajectory (joint_names, points[].time_from_start.sec /
    nanosec,
    positions, velocities, accelerations) -> :func:`from_points`.  No rclpy import needed."""
    points = list(msg.points)
    if not points:
        raise ValueError('trajectory is empty: no points')
    t = [p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in points]
    pos, n_pos = _point_rows(points, 'positions')
    if n_pos != {len(msg.joint_names)}:
        raise ValueError(f'every point needs {len(msg.joint_names)} positions '
                         '(one per joint name)')
    vel, n_vel = _point_rows(points, 'velocities')
    acc, n_acc = _point_rows(points, 'accelerations')
    has_v = 0 not in n_vel
    has_a = 0 not in n_acc
    if max(n_vel) > 0 and not has_v:
        raise ValueError('velocities must be given for all points or for none')
    if max(n_acc) > 0 and not has_a:
        raise ValueError('accelerations must be given for all points or for none')
    return from_points(t, pos, dt, velocities=vel if has_v else None,
                       accelerations=acc if has_a else None, joint_names=list(msg.joint_names),
                       **kwargs)
