"""Input shaping of ch. 5 as one procedure, without ROS: ILC -> step identification ->
trajectory modification (or a ZV/ZVD baseline) -> evaluation on the load side.

The servo is reached only through a :class:`ServoPort` (the shaper node implements it with the
servo's services; tests with anything that runs iterations).  Steps of :func:`shape`:

1. the unshaped task is loaded and run once: its load reference is the DESIRED trajectory
   q_d (what the user wants, the reference every load-side error here is measured against) and
   its load error the "before";
2. joints without k_j, d_j: a fast motor-side step of that joint from the task's start posture
   (``identification_step``: 0.2 rad in 0.135 s, just inside J1's velocity limit, so the
   ~14 Hz mode rings: the task's own 0.3 s step leaves almost nothing to fit) made exact by ILC
   on an added feedforward torque (:class:`~flexbot_tuning.ilc.ILC` with the model-inverse
   operator :class:`~flexbot_tuning.ilc.InverseLearning` on the nominal closed loop, Q 20 Hz),
   then eqs 5.1-5.6 on the load response after the move (:func:`~flexbot_tuning.step_id.
   identify_from_step`, damped-sinusoid fit) with the nominal J_l of that posture;
3. the shaped input per joint: ``modification`` (eqs 5.7-5.10) or ``direct`` give a motor
   reference theta*_d,m for the servo (its feedforward follows from theta*/N in the servo);
   ``zv`` / ``zvd`` convolve the joint's load reference with the shaper (longer by its length);
   the single-mass model uses the nominal J_l at the task's start posture with the given or
   identified k_j, d_j; with ``Goal.deflection`` (default) the modification/direct reference
   also carries N tau_ext / (d_j s + k_j), tau_ext the nominal rigid-body load torque of the
   desired motion beyond J_l q'' (gravity, coupling): on the square the load-side error is
   mostly the gravity sag of J3, tau_g / k_3 ~ 3.4e-3 rad, which eqs 5.7-5.10 (DC gain 1/N)
   cannot touch;
4. optionally ILC on the shaped task (``learn_feedforward``), then the shaped run: the "after".

Errors are load-side 2-norms over every sample (numpy.linalg.norm of q_d - q_l, the ground truth),
the shorter run padded with its last sample so a shaper's added delay counts.  Windows: each move
of a shaped joint and the rest after it up to the next move (:func:`task_windows`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flexbot_tuning.ilc import ILC, InverseLearning, QFilter, nominal_plant
from flexbot_tuning.shapers import apply_shaper, zv, zvd
from flexbot_tuning.step_id import identify_from_step
from flexbot_tuning.trajectory_modification import (SingleMass, check_reference_limits,
                                                    direct_reference, modify_reference)

JOINT_NAMES = tuple(f'joint_{i}' for i in range(1, 7))
METHODS = ('modification', 'direct', 'zv', 'zvd')
# where the identification step's load side comes from (Procedure.identify): 'imu' the tool
# IMU's acceleration along joint j's direction (what sec 5.4 measured on the robot, Figs
# 5.13-5.15; the default), 'load_position' the load-side joint position of the runs (a real
# robot's load-side encoder; in the simulator /flexbot/load/joint_states is its ground truth,
# so only a sim study that says so may pick it: DESIGN.md sec 7)
LOAD_SOURCES = ('imu', 'load_position')
ID_STEP = {'amplitude': 0.2, 'rise_time': 0.16, 'hold': 1.0, 'settle': 0.5}
ID_REST = 0.1          # s at rest before the identification step (see Procedure.identify)
LEAD_IN = 0.1          # s at rest before the desired motion of a shaped run (Procedure.shape)
CONVERGED = 0.01       # ILC stops when 4 more iterations improve the best error by less
START_TAPER = 40       # samples over which a learned torque fades in from 0
_TAPER = 0.5 - 0.5 * np.cos(np.pi * np.arange(START_TAPER) / START_TAPER)


def identification_step(j, q0, dt, amplitude=ID_STEP['amplitude'], rise=ID_STEP['rise_time'],
                        hold=ID_STEP['hold'], settle=ID_STEP['settle'], rest=0.1):
    """The motor-side step of the identification (sec 5.4): joint j moves ``amplitude`` [rad]
    with a constant-acceleration-then-deceleration profile in ``rise`` s (the acceleration jumps,
    like a step, excite the mode far more than a minimum-jerk move of the same length, for a
    lower peak torque: 4 instead of 5.77 amplitude / rise^2), after ``rest`` s at rest; holds
    ``hold`` s, moves back the same way, rests ``settle`` s.  Returns (q, dq, ddq) (T, 6)."""
    n = int(round((rest + 2 * rise + hold + settle) / dt)) + 1
    t = np.arange(n) * dt
    q = np.tile(np.asarray(q0, float), (n, 1))
    dq = np.zeros((n, 6))
    ddq = np.zeros((n, 6))
    a = 4.0 * amplitude / rise ** 2
    for t0, sgn in ((rest, 1.0), (rest + rise + hold, -1.0)):
        tau = np.clip(t - t0, 0.0, rise)
        h = rise / 2
        first = np.minimum(tau, h)
        second = np.clip(tau - h, 0.0, h)
        q[:, j] += sgn * (0.5 * a * first ** 2 + a * h * second - 0.5 * a * second ** 2)
        dq[:, j] += sgn * (a * first - a * second) * ((t - t0 > 0) & (t - t0 < rise))
        ddq[:, j] += sgn * a * np.where((t - t0 >= 0) & (t - t0 < h), 1.0,
                                        np.where((t - t0 >= h) & (t - t0 < rise), -1.0, 0.0))
    return q, dq, ddq


class ShapingError(ValueError):
    """A goal refused or a procedure stopped: the message says why; the servo keeps (or got
    back) its original task."""


@dataclass
class Run:
    """One finished iteration as the port hands it over: arrays (T, 6) at ``dt``."""
    status: str
    message: str
    dt: float
    motor_ref: np.ndarray
    motor: np.ndarray
    load_ref: np.ndarray
    load: np.ndarray
    feedforward: np.ndarray | None = None
    imu: np.ndarray | None = None      # (T, 3) tool0 specific force [m/s^2] (NaN: no sample)
    imu_pre: np.ndarray | None = None  # (P, 3) the same at rest just before the start

    @property
    def time(self):
        return np.arange(len(self.load)) * self.dt


@dataclass
class Load:
    """What the port loads: a built-in task by name, or a dense load trajectory q (T, 6) with
    dq, ddq from ``start``; optional motor reference {joint index: (theta, dtheta, ddtheta)} and
    added feedforward {joint index: tau (T,)}."""
    task: str = ''
    q: np.ndarray | None = None
    dq: np.ndarray | None = None
    ddq: np.ndarray | None = None
    motor_reference: dict = field(default_factory=dict)
    feedforward: dict = field(default_factory=dict)
    label: str = ''


class ServoPort:
    """The servo as the procedure sees it (override all four).  ``record_imu``: set by the
    procedure around its evaluation runs; a port that can read the tool IMU then fills
    :attr:`Run.imu` (others leave it None: the IMU errors are NaN)."""

    dt = 5e-4
    record_imu = False

    def load(self, what: Load) -> int:
        """Load a task (ShapingError with the servo's reason when refused); returns samples."""
        raise NotImplementedError

    def run(self) -> Run:
        raise NotImplementedError

    def gains(self) -> dict:
        """{'kp', 'kv', 'ki'}: arrays (6,) the servo runs."""
        raise NotImplementedError


@dataclass
class Goal:
    joints: list
    task: str = ''
    q: np.ndarray | None = None          # explicit desired trajectory (T, 6), with dq, ddq
    dq: np.ndarray | None = None
    ddq: np.ndarray | None = None
    start_positions: np.ndarray | None = None
    k_j: list = field(default_factory=list)
    d_j: list = field(default_factory=list)
    ilc_iterations: int = 20
    method: str = 'modification'
    learn_feedforward: bool = False
    apply: bool = False
    deflection: bool = True              # modification/direct: + N tau_ext / (d_j s + k_j)
    load_source: str = 'imu'             # the identification step's load side (LOAD_SOURCES)


@dataclass
class Feedback:
    phase: str
    iteration: int
    motor_error_norm: float
    load_error_norm: float
    message: str


@dataclass
class Identified:
    joint: str
    kj: float
    dj: float
    Jl: float
    f_d: float
    zeta: float
    ilc_norms: list
    runs: tuple           # (first run, last run) of the identification step
    step: object          # the StepIdResult k_j, d_j came from (of ``source``)
    source: str = 'imu'   # LOAD_SOURCES: where ``step``'s load side came from
    step_imu: object = None        # eqs 5.1-5.6 on the IMU (None: no IMU, or it failed)
    step_position: object = None   # on the load position (sim: ground truth, to judge by)
    imu_error: str = ''            # why step_imu is None
    imu_signal: np.ndarray | None = None   # the projected IMU acceleration (T,) [m/s^2]
    # eqs 5.1-5.6 as printed (motor held, D_l not taken off) per source, to compare
    single_mass: dict = field(default_factory=dict)


@dataclass
class Outcome:
    joints: list
    method: str
    kj: list
    dj: list
    Jl: list
    load_error_before: np.ndarray
    load_error_after: np.ndarray
    reduction: np.ndarray
    overall_reduction: float
    windows: list                # [(t0, t1, before, after, change %)]
    worst_window: tuple          # (t0, t1, change %) of the window with the largest before
    added_delay: float
    identified: list
    before: Run
    after: Run
    desired: np.ndarray          # q_d (T, 6)
    shaped_reference: dict       # joint index -> motor reference / N or shaped load reference
    corrections: dict            # joint index -> delta theta_d,l of eq 5.9 (modification)
    predicted: dict              # joint index -> theta_l,est of eq 5.8 for the unshaped input
    ilc_norms: list
    load_error_after_own: np.ndarray | None = None   # vs the shaped run's own load reference
    notes: list = field(default_factory=list)
    transient: tuple = (float('nan'), float('nan'))   # 2-norms without each window's settled error
    message: str = ''
    stops: list = field(default_factory=list)    # [(t0, t1, before, after, change %)] at rest
    imu_error_before: np.ndarray | None = None   # per joint [rad], the IMU's view (imu_load_error)
    imu_error_after: np.ndarray | None = None


class Cancelled(Exception):
    pass


def _pad(a, n):
    a = np.asarray(a, float)
    if len(a) >= n:
        return a[:n]
    return np.concatenate([a, np.repeat(a[-1:], n - len(a), axis=0)])


def load_errors(q_desired, run: Run, n=None):
    """(T, 6) q_d - q_l over n samples (both padded with their last sample)."""
    n = max(len(q_desired), len(run.load)) if n is None else n
    return _pad(q_desired, n) - _pad(run.load, n)


IMU_F_CUT = 0.5        # Hz: below it the IMU's double integral is not trusted (bias, tilt)


def above_cut(x, dt, f_cut=IMU_F_CUT):
    """x (T, m) above ``f_cut`` with :func:`imu_load_error`'s zero-phase weight
    1 / (1 + (omega_c / omega)^4), padded at rest with its first and last samples (2 / f_cut s
    each side: a periodic transform would wrap the start's transient into the end): the part
    of a load error the IMU's estimate is to be judged against."""
    x = np.asarray(x, float)
    if x.ndim != 2 or len(x) < 1 or not np.all(np.isfinite(x)):
        raise ValueError(f'x must be finite (T, m), got shape {x.shape}')
    if not (math.isfinite(dt) and dt > 0 and math.isfinite(f_cut) and f_cut > 0):
        raise ValueError(f'dt and f_cut must be finite and > 0, got {dt}, {f_cut}')
    n, pad = len(x), int(round(2.0 / (f_cut * dt)))
    xp = np.concatenate([np.repeat(x[:1], pad, axis=0), x, np.repeat(x[-1:], pad, axis=0)])
    w = 2 * np.pi * np.fft.rfftfreq(len(xp), dt)
    with np.errstate(divide='ignore'):
        weight = np.where(w > 0, 1.0 / (1.0 + (2 * np.pi * f_cut / w) ** 4), 0.0)
    return np.fft.irfft(np.fft.rfft(xp - x[:1], axis=0) * weight[:, None], n=len(xp),
                        axis=0)[pad:pad + n]


def imu_load_error(model, q, dq, ddq, imu, joints, dt, f_cut=IMU_F_CUT, frame='tool0',
                   q_tilt=None, passes=3, rest=200, q_motor=None):
    """The load-side error as the tool IMU shows it: (T, len(joints)) [rad], the error of the
    shaped joints above ``f_cut``.

    The IMU reads the specific force f = R^T (a - g) of ``frame`` in its own coordinates
    (ADIS16400 on tool0, sec 2.4).  The load is taken as q_l = q_s - e with q_s = ``q_tilt``
    (default q: the desired posture; give it with the static sag, q + tau_g / k_j's estimate, as
    a sagging arm tilts the IMU by its sag, g x 3.4e-3 rad = 0.03 m/s^2 for J3 on the square,
    turning with the arm) and e the error of the shaped joints (the others on their reference).
    Each pass predicts the tool's acceleration a_p = J(q_l) qdd_d + dJ(q_l, dq_l) dq_l from the
    nominal kinematics with the current estimate of e (none in the first: the desired motion),
    solves J(q_l)[:, joints] e'' = a_p - (R(q_l) f + g) by least squares on the linear rows, and
    integrates twice in the frequency domain with the zero-phase weight
    1 / (1 + (omega_c / omega)^4).  The later passes put the velocity terms of the error
    (centripetal 2 r qd_1 e'_1 of a ringing base, read as a radial J2/J3 error otherwise) into
    the prediction.  A constant accelerometer bias and the static sag itself are not in the
    result (the IMU cannot see a constant offset); the ringing and transient deflection
    (~ 1-15 Hz here) are.  The record must start at rest: the mean of f - R^T (a_p - g) over
    its first ``rest`` samples is taken as the accelerometer's bias (in its own frame, so it
    does not turn into a false error when the tool turns).  Missing samples (NaN rows) are
    interpolated.

    ``q_motor`` (T, 6): the motor side theta_m / N as the encoders measured it (None: every
    joint taken on its reference).  The joints not shaped then move as it does in the
    prediction (their velocity and acceleration its central differences), not as their
    reference: on the square a wrist that lags its reference (J5 at Table 3.1's initial gains,
    its motor error above the cut-off 5x J3's) moves the tool about axes parallel to J2's
    and J3's, and its acceleration was read as their error (J2 / J3 +71 / +39 % on the
    noise-free specific force of a simulated square).  The shaped joints' motor error above
    the cut-off, which both ``q_tilt`` and the estimate e contain, is counted once in the
    posture: q_l = q_s - (e - m), m = (q - q_motor) above f_cut."""
    import pinocchio as pin
    q, dq, ddq = (np.asarray(a, float) for a in (q, dq, ddq))
    qt = q if q_tilt is None else np.asarray(q_tilt, float)
    if qt.shape != q.shape:
        raise ValueError(f'q_tilt must have the shape of q {q.shape}, got {qt.shape}')
    f = np.array(imu, dtype=float)
    if f.ndim != 2 or f.shape[1] != 3 or len(f) != len(q):
        raise ValueError(f'imu must be (T, 3) with T = {len(q)} samples, got {f.shape}')
    ok = np.all(np.isfinite(f), axis=1)
    if ok.sum() < 0.9 * len(f):
        raise ValueError(f'only {int(ok.sum())} of {len(f)} IMU samples')
    if not ok.all():
        k = np.arange(len(f))
        for c in range(3):
            f[:, c] = np.interp(k, k[ok], f[ok, c])
    data = model.createData()
    fid = model.getFrameId(frame)
    g = np.array(model.gravity.linear, float)
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    n, m = len(q), len(joints)
    pad = int(round(2.0 / (f_cut * dt)))
    w = 2 * np.pi * np.fft.rfftfreq(n + 2 * pad, dt)
    wc = 2 * np.pi * f_cut
    with np.errstate(divide='ignore', invalid='ignore'):
        weight = np.where(w > 0, 1.0 / (1.0 + (wc / w) ** 4), 0.0)
        integ = [np.where(w > 0, weight / (1j * w), 0.0), np.where(w > 0, -weight / w ** 2, 0.0)]

    def integrate(acc):
        """(e', e) from e'' (T, m): above f_cut, padded at rest on both ends (with the means
        of the first and last ``rest`` samples: one sample carries the sensor's noise)."""
        acc = acc - acc[:rest].mean(axis=0)
        x = np.concatenate([np.zeros((pad, m)), acc,
                            np.repeat(acc[-rest:].mean(axis=0)[None], pad, axis=0)])
        X = np.fft.rfft(x, axis=0)
        return [np.fft.irfft(X * h[:, None], n=len(x), axis=0)[pad:pad + n] for h in integ]

    rest = int(min(max(1, rest), n))
    dq, ddq = dq.copy(), ddq.copy()       # the reference, with the others' measured motion
    motor_error = np.zeros((n, m))        # the shaped joints' motor error above f_cut
    if q_motor is not None:
        qm = np.asarray(q_motor, float)
        if qm.shape != q.shape or not np.all(np.isfinite(qm)):
            raise ValueError(f'q_motor must be finite with the shape of q {q.shape}, got '
                             f'{qm.shape}')
        others = [j for j in range(q.shape[1]) if j not in list(joints)]
        dqm = np.gradient(qm, dt, axis=0, edge_order=2)
        ddqm = np.gradient(dqm, dt, axis=0, edge_order=2)
        dq[:, others], ddq[:, others] = dqm[:, others], ddqm[:, others]
        em = q[:, joints] - qm[:, joints]
        motor_error = integrate(np.gradient(np.gradient(em, dt, axis=0, edge_order=2), dt,
                                            axis=0, edge_order=2))[1]
    bias = np.zeros(3)
    for k in range(rest):
        pin.forwardKinematics(model, data, qt[k], dq[k], ddq[k])
        pin.updateFramePlacement(model, data, fid)
        a_p = pin.getFrameClassicalAcceleration(model, data, fid, lwa).linear
        bias += f[k] - data.oMf[fid].rotation.T @ (a_p - g)
    f -= bias / rest
    e = np.zeros((n, m))
    de = np.zeros((n, m))
    ql, dql = qt.copy(), dq.copy()
    for _ in range(max(1, int(passes))):
        ql[:, joints] = qt[:, joints] - (e - motor_error)
        dql[:, joints] = dq[:, joints] - de
        ee = np.empty((n, m))
        for k in range(n):
            pin.forwardKinematics(model, data, ql[k], dql[k], ddq[k])
            pin.updateFramePlacement(model, data, fid)
            a_p = pin.getFrameClassicalAcceleration(model, data, fid, lwa).linear
            da = a_p - (data.oMf[fid].rotation @ f[k] + g)
            J = pin.computeFrameJacobian(model, data, ql[k], fid, lwa)[:3, joints]
            ee[k] = np.linalg.lstsq(J, da, rcond=None)[0]
        de, e = integrate(ee)
    return e


def imu_solved_joints(joints):
    """The joints :func:`imu_load_error` solves for when ``joints`` are shaped: those plus the
    arm joints J1-J3 not among them, when that makes at most 3 (the accelerometer's three
    axes); otherwise ``joints`` alone.  The shaped joints come first.  A J2 step rings J3's
    load (a coupled mode, more than J2's own: 0.135 against 0.055 rad above 0.5 Hz in the sim
    at the square's start), which the encoders cannot see; solved for J2 alone the IMU read it
    as J2 (0.120 rad), solved with J1 and J3 0.055."""
    joints = [int(j) for j in joints]
    solved = joints + [j for j in (0, 1, 2) if j not in joints]
    return solved if len(solved) <= 3 else joints


def task_windows(dq, joints, dt, threshold=1e-3):
    """Windows [(i0, i1)] of samples: from each start of a move of any of ``joints`` (|dq| over
    ``threshold`` rad/s after rest) to the next start (the last to the end)."""
    moving = np.any(np.abs(np.asarray(dq)[:, joints]) > threshold, axis=1)
    starts = np.flatnonzero(moving & ~np.r_[False, moving[:-1]])
    if starts.size == 0:
        return [(0, len(dq))]
    starts[0] = 0
    ends = np.r_[starts[1:], len(dq)]
    return list(zip(starts.tolist(), ends.tolist()))


def stop_windows(dq, joints, dt, threshold=1e-3, min_length=0.1):
    """Windows [(i0, i1)] of samples where none of ``joints`` moves (|dq| <= ``threshold``
    rad/s) for at least ``min_length`` s: the stops of a task (the square's corners), where
    sec 5.4 judges the residual vibration."""
    rest = ~np.any(np.abs(np.asarray(dq)[:, joints]) > threshold, axis=1)
    edges = np.flatnonzero(np.diff(np.r_[0, rest.astype(np.int8), 0]))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])
            if (b - a) * dt >= min_length]


def _check_goal(goal: Goal, ilc_needed):
    if not goal.joints:
        raise ShapingError('no joints to shape')
    idx = []
    for jn in goal.joints:
        if jn not in JOINT_NAMES:
            raise ShapingError(f'unknown joint {jn!r}; valid: {list(JOINT_NAMES)}')
        if JOINT_NAMES.index(jn) in idx:
            raise ShapingError(f'joint {jn} named twice')
        idx.append(JOINT_NAMES.index(jn))
    if goal.method not in METHODS:
        raise ShapingError(f'unknown method {goal.method!r}; valid: {list(METHODS)}')
    if goal.load_source not in LOAD_SOURCES:
        raise ShapingError(f'unknown load_source {goal.load_source!r}; valid: '
                           f'{list(LOAD_SOURCES)}')
    n = len(goal.joints)
    k = list(goal.k_j) or [0.0] * n
    d = list(goal.d_j) or [0.0] * n
    if len(k) != n or len(d) != n:
        raise ShapingError(f'k_j and d_j need one value per joint ({n}) or none, got {len(k)} '
                           f'and {len(d)}')
    for jn, kk, dd in zip(goal.joints, k, d):
        for name, v in (('k_j', kk), ('d_j', dd)):
            if not math.isfinite(v) or v < 0:
                raise ShapingError(f'{name} of {jn} must be finite and > 0 (or 0 to identify it), '
                                   f'got {v}')
        if (kk == 0) != (dd == 0):
            raise ShapingError(f'{jn}: give both k_j and d_j, or neither (0 = identify), got '
                               f'k_j={kk}, d_j={dd}')
    if any(kk == 0 for kk in k) and ilc_needed and goal.ilc_iterations < 1:
        raise ShapingError('identification needs ilc_iterations >= 1')
    if goal.learn_feedforward and goal.method in ('zv', 'zvd'):
        raise ShapingError('learn_feedforward goes with modification or direct (a ZV/ZVD '
                           'baseline is the shaper alone)')
    if goal.start_positions is not None and len(goal.start_positions):
        s = np.asarray(goal.start_positions, float)
        if s.shape != (6,) or not np.all(np.isfinite(s)):
            raise ShapingError(f'start_positions must be 6 finite angles [rad], got '
                               f'{list(goal.start_positions)}')
    return idx, k, d


class Procedure:
    """:func:`shape` with its collaborators: ``port`` (:class:`ServoPort`), ``model`` and
    ``params`` (the NOMINAL description: J_l of each posture, gear ratios, limits, the nominal
    closed loop of the ILC), ``feedback`` (callable(Feedback)), ``cancelled`` (callable() ->
    bool, polled between iterations)."""

    def __init__(self, port: ServoPort, params, model, feedback=None, cancelled=None,
                 ilc_q_hz=20.0, ilc_regularization=1e-3):
        self.port, self.params, self.model = port, params, model
        self.feedback = feedback or (lambda fb: None)
        self.cancelled = cancelled or (lambda: False)
        self.ilc_q_hz = float(ilc_q_hz)
        self.ilc_regularization = float(ilc_regularization)
        self.N = np.asarray(params.gear_ratio, float)
        self.original = None          # the Load to restore
        self.stop_when_converged = True
        self.imu_phases = ('evaluate',)   # phases whose runs the port records the IMU of
        self.notes = []

    # ------------------------------------------------------------------ helpers
    def _check_cancel(self):
        if self.cancelled():
            raise Cancelled()

    def _run(self, what: Load, phase, it, joints, q_desired=None):
        self._check_cancel()
        self.port.load(what)
        self.port.record_imu = phase in self.imu_phases
        try:
            r = self.port.run()
        finally:
            self.port.record_imu = False
        if r.status != 'ok':
            raise ShapingError(f'{what.label or what.task or "trajectory"}: iteration '
                               f'{r.status}: {r.message}')
        qd = r.load_ref if q_desired is None else q_desired
        el = load_errors(qd, r)[:, joints]
        em = (r.motor_ref - r.motor)[:, joints]
        fb = Feedback(phase, it, float(np.linalg.norm(em / self.N[joints])),
                      float(np.linalg.norm(el)), f'{phase} {it}: {r.message}')
        self.feedback(fb)
        return r, fb

    def jl(self, j, q):
        import pinocchio as pin
        return float(pin.crba(self.model, self.model.createData(), np.asarray(q, float))[j, j])

    def _ilc(self, j, gains, n, u0=None):
        from flexbot_description.linearize import two_mass_parameters
        tm = two_mass_parameters(self.params, j, self._start_q)
        tm = type(tm)(tm.Jm, self.jl(j, self._start_q), tm.N, tm.kj, tm.dj, tm.dm)
        plant = nominal_plant(tm, gains['kp'][j], gains['kv'][j], gains['ki'][j], self.port.dt)
        learn = InverseLearning(plant, self.port.dt, 1.0, self.ilc_regularization)
        return ILC(QFilter(self.ilc_q_hz, self.port.dt, 2), learn, n=n, u0=u0)

    def _learn(self, base: Load, joints, iterations, phase, q_desired=None):
        """ILC of an added feedforward on ``joints`` for the loaded ``base``: returns (first run,
        best run, {j: u}, norms). Divergence -> ShapingError (the caller restores)."""
        gains = self.port.gains()
        n = None
        ilcs = {}
        first = best = None
        best_norm = math.inf
        norms = []
        for it in range(1, iterations + 1):
            ff = dict(base.feedforward)
            for j, c in ilcs.items():
                ff[j] = c.u
            what = Load(base.task, base.q, base.dq, base.ddq, base.motor_reference, ff,
                        base.label)
            try:
                r, fb = self._run(what, phase, it, joints, q_desired)
            except ShapingError as exc:
                if best is None or it <= 3:
                    raise
                # a learned torque that destabilises the loop (seen once at iteration 19 of J1
                # after 14 converged ones, cost creeping up 1 %): stop, keep the best tested
                self.notes.append(f'ILC stopped at iteration {it} ({exc}); the best tested '
                                  f'feedforward (error 2-norm {best_norm:.4g} rad) is used')
                break
            if norms and fb.motor_error_norm > 2.0 * norms[0]:
                # one iteration far off the others (seen on a machine loaded enough for the
                # lockstep sim's timeout): run the same feedforward again before the ILC judges
                r2, fb2 = self._run(what, phase, it, joints, q_desired)
                self.notes.append(f'ILC iteration {it} repeated (error 2-norm '
                                  f'{fb.motor_error_norm:.4g} rad, then {fb2.motor_error_norm:.4g})')
                r, fb = r2, fb2
            if n is None:
                n = len(r.motor)
                ilcs = {j: self._ilc(j, gains, n) for j in joints}
                first = r
            norms.append(fb.motor_error_norm)
            if fb.motor_error_norm < best_norm:
                best, best_norm = (r, {j: c.u.copy() for j, c in ilcs.items()}), fb.motor_error_norm
            if (self.stop_when_converged and len(norms) >= 6
                    and min(norms[-4:]) > (1.0 - CONVERGED) * min(norms[:-4])):
                self.notes.append(f'ILC converged after {len(norms) - 4} iterations (no '
                                  f'{100 * CONVERGED:g} % gain in 4 more): stopped at {it}')
                break
            for j, c in ilcs.items():
                step = c.update(r.motor_ref[:, j] - r.motor[:, j])
                # the servo holds the robot under the first sample's feedforward between the
                # sim's reset and the start (ServoCore.arm): a learned torque there would push
                # it off the start, so the added torque fades in over the first samples
                c.u[:START_TAPER] *= _TAPER
                if step.status == 'diverged':
                    raise ShapingError(f'ILC on {JOINT_NAMES[j]} {step.message}; the servo keeps '
                                       'its original feedforward')
                if np.max(np.abs(c.u)) > 0.9 * self.params.torque_limit[j]:
                    raise ShapingError(f'ILC on {JOINT_NAMES[j]} stopped at iteration {it}: the '
                                       f'learned torque would reach {np.max(np.abs(c.u)):.3g} N m '
                                       f'(limit {self.params.torque_limit[j]:.3g}); the servo '
                                       'keeps its original feedforward')
        return first, best[0], best[1], norms

    # ------------------------------------------------------------------ steps
    def identify(self, j, iterations, amplitude=ID_STEP['amplitude'], method='fit',
                 load_source='imu'):
        """ILC on a fast step of joint j from the start posture, then eqs 5.1-5.6
        (step_id.identify_from_step with ``method``) on the load side of the best run, taken
        from ``load_source`` (LOAD_SOURCES): the tool IMU by default (recorded during the ILC
        runs; a port that cannot read it makes this fail, saying so), or the load position.
        Both are analysed when there; k_j, d_j come from ``load_source`` only."""
        if load_source not in LOAD_SOURCES:
            raise ShapingError(f'unknown load_source {load_source!r}; valid: '
                               f'{list(LOAD_SOURCES)}')
        q, dq, ddq = identification_step(j, self._start_q, self.port.dt, amplitude=amplitude,
                                         rest=ID_REST)
        p = self.params
        if np.any(q[:, j] > p.position_upper[j]):
            q, dq, ddq = identification_step(j, self._start_q, self.port.dt,
                                             amplitude=-amplitude, rest=ID_REST)
        # a rest first (ID_REST): the feedforward of the first sample, held while the servo
        # waits for the start (ServoCore.arm), is then the holding torque
        base = Load(q=q, dq=dq, ddq=ddq, label=f'identification step:{JOINT_NAMES[j]}')
        phases = self.imu_phases
        if load_source == 'imu':
            self.imu_phases = tuple(phases) + ('ilc',)
        try:
            first, last, _, norms = self._learn(base, [j], iterations, 'ilc')
        finally:
            self.imu_phases = phases
        Jl = self.jl(j, self._start_q)
        t0 = ID_REST + ID_STEP['rise_time'] + 0.01
        window = (t0, t0 + ID_STEP['hold'] - 0.02)
        name = JOINT_NAMES[j]
        # the load's response to the motor's measured motion in the fit, and the nominal
        # load-side viscous friction D_l taken off eq 5.6's damping (step_id module docstring:
        # the decay's damping is d_j + D_l plus what the motor's residual motion adds)
        drive = self._drive(j, last, method)
        pos = pos_err = None
        single = {}
        if np.all(np.isfinite(last.load[:, j])):
            try:
                pos = identify_from_step(last.time, last.load[:, j], Jl, source='position',
                                         method=method, t_start=window[0], t_end=window[1],
                                         **drive)
                single['load_position'] = identify_from_step(
                    last.time, last.load[:, j], Jl, source='position',
                    method=_single_mass_method(method), t_start=window[0], t_end=window[1])
            except ValueError as exc:
                pos_err = str(exc)
        else:
            pos_err = 'no load-side position in the runs'
        imu, imu_err, imu_sig = self._identify_imu(j, last, Jl, window, method, drive)
        if imu is not None:
            single['imu'] = self._identify_imu(j, last, Jl, window, _single_mass_method(method),
                                               {})[0]
        res, err = (imu, imu_err) if load_source == 'imu' else (pos, pos_err)
        if res is None:
            where = ('the tool IMU' if load_source == 'imu' else 'the load-side position')
            raise ShapingError(f'{name}: no damped oscillation to identify from {where} after '
                               f'{iterations} ILC iterations ({err})')
        if not (res.zeta < 0.9 and np.isfinite(res.kj) and res.kj > 0 and res.dj > 0):
            raise ShapingError(f'{name}: the step response after ILC shows no usable '
                               f'oscillation (zeta {res.zeta:.3g}, f_d {res.f_d:.3g} Hz)')
        self.feedback(Feedback('identify', 1, norms[-1], float('nan'),
                               f'{name}: f_d {res.f_d:.3f} Hz, zeta {res.zeta:.4f}, '
                               f'k_j {res.kj:.4g} N m/rad, d_j {res.dj:.4g} N m s/rad '
                               f'(from the {"IMU" if load_source == "imu" else "load position"})'))
        return Identified(name, res.kj, res.dj, Jl, res.f_d, res.zeta, norms, (first, last),
                          res, source=load_source, step_imu=imu, step_position=pos,
                          imu_error=imu_err, imu_signal=imu_sig, single_mass=single)

    def _drive(self, j, run, method):
        """identify_from_step's motor / load_damping / coulomb_velocity for joint j's run:
        theta_m / N from the motor encoder, the nominal D_l and v_s (the fit methods only; {}
        for 'peaks' or a run without a finite motor record: eqs 5.1-5.6 as printed)."""
        m = np.asarray(run.motor, float)[:, j] / self.N[j]
        if method == 'peaks' or not np.all(np.isfinite(m)):
            return {}
        return {'motor': m, 'load_damping': float(self.params.load_damping[j]),
                'coulomb_velocity': float(self.params.coulomb_velocity[j])}

    def _identify_imu(self, j, run, Jl, window, method, drive=None):
        """Eqs 5.1-5.6 on the IMU of ``run`` (sec 5.4, Figs 5.13-5.15): the tool's specific
        force projected on joint j's direction at the posture held after the move (nominal
        kinematics, identification.imu_direction), the damped frequency looked for within an
        octave of the nominal antiresonance (the IMU also sees the wrist's modes and noise).
        ``drive`` (:meth:`_drive`): the motor's motion in the fit, its response scaled by the
        lever arm (the IMU's tangential acceleration per rad/s^2; the tilt under gravity that
        the projection also holds for J2/J3 is left out of that response).
        Returns (StepIdResult or None, why not, projected signal or None)."""
        if run.imu is None:
            return None, 'no IMU sample captured (the port records none)', None
        from flexbot_description.linearize import two_mass_parameters
        from flexbot_tuning.identification import imu_direction, imu_step
        n = len(run.load_ref)
        q_hold = np.asarray(self._start_q, float).copy()
        k = int(round(window[0] / run.dt))
        q_hold[j] = float(run.load_ref[min(k, n - 1), j])
        try:
            direction, lever = imu_direction(self.model, q_hold, j)
            tm = two_mass_parameters(self.params, j, self._start_q, model=self.model)
            f_a = math.sqrt(tm.kj / Jl) / (2 * math.pi)
            res, sig = imu_step(run.time, run.imu, direction, Jl, window,
                                f_range=(0.5 * f_a, 2.0 * f_a), method=method,
                                lever_arm=lever, **(drive or {}))
        except ValueError as exc:
            return None, str(exc), None
        return res, '', sig

    def external_torques(self, joints, models, q, dq, ddq):
        """{j: tau_ext} [N m]: the nominal rigid-body load torque of the desired motion (eq 2.9,
        ``flexbot_control.feedforward.load_torques``: gravity, Coriolis, the other joints'
        accelerations, the posture's change of M_jj) minus the single-mass model's own J_l q''
        (trajectory_modification's module docstring)."""
        from flexbot_control.feedforward import load_torques
        tau = load_torques(self.model, q, dq, ddq)
        return {j: tau[:, j] - models[j].Jl * ddq[:, j] for j in joints}

    def shaped_load(self, method, joints, models, q, dq, ddq, deflection=False):
        """The shaped input: (Load, {j: reference / N}, {j: delta theta_dl}, {j: theta_l,est},
        added delay [s]).  ``deflection`` (modification, direct): the reference also carries
        N tau_ext / (d_j s + k_j) (:meth:`external_torques`).  Limits checked (ShapingError
        says by how much)."""
        dt = self.port.dt
        p = self.params
        corr, pred, shown = {}, {}, {}
        if method in ('modification', 'direct'):
            mref = {}
            text = self.external_torques(joints, models, q, dq, ddq) if deflection else {}
            for j in joints:
                m = models[j]
                if method == 'modification':
                    mod = modify_reference(m, q[:, j], dt, dq[:, j], ddq[:, j],
                                           load_torque=text.get(j))
                    th, dth, ddth = mod.theta_dm_star, mod.dtheta_dm_star, mod.ddtheta_dm_star
                    corr[j], pred[j] = mod.delta_theta_dl, mod.theta_l_est
                else:
                    th = direct_reference(m, q[:, j], dt, dq[:, j], ddq[:, j],
                                          load_torque=text.get(j))
                    dth = np.gradient(th, dt, edge_order=2)
                    ddth = np.gradient(dth, dt, edge_order=2)
                rep = check_reference_limits(th, dth, m.N, p.position_lower[j],
                                             p.position_upper[j], p.velocity_limit[j], dt)
                if not rep.ok:
                    raise ShapingError(f'{method} of {JOINT_NAMES[j]} refused: {rep.message}')
                mref[j] = (th, dth, ddth)
                shown[j] = th / m.N
            return Load(q=q, dq=dq, ddq=ddq, motor_reference=mref, label=method), shown, corr, \
                pred, 0.0
        shapers = {j: (zv if method == 'zv' else zvd)(models[j].omega_n, models[j].zeta)
                   for j in joints}
        delay = max(s.duration for s in shapers.values())
        n = len(q) + int(math.ceil(delay / dt)) + 1
        qs, dqs, ddqs = _pad(q, n).copy(), _pad(dq, n).copy(), _pad(ddq, n).copy()
        dqs[len(q):] = 0.0
        ddqs[len(q):] = 0.0
        for j, s in shapers.items():
            for src, dst in ((q, qs), (dq, dqs), (ddq, ddqs)):
                y = apply_shaper(s, src[:, j], dt)
                dst[:, j] = _pad(y, n)
            shown[j] = qs[:, j]
        lo, hi, vl = p.position_lower, p.position_upper, p.velocity_limit
        for j in joints:
            rep = check_reference_limits(qs[:, j], dqs[:, j], 1.0, lo[j], hi[j], vl[j], dt)
            if not rep.ok:
                raise ShapingError(f'{method} of {JOINT_NAMES[j]} refused: {rep.message}')
        return Load(q=qs, dq=dqs, ddq=ddqs, label=method), shown, corr, pred, delay

    # ------------------------------------------------------------------ the procedure
    def shape(self, goal: Goal) -> Outcome:
        joints, k, d = _check_goal(goal, True)
        start = (np.asarray(goal.start_positions, float) if goal.start_positions is not None
                 and len(goal.start_positions) else None)
        if goal.task:
            if start is not None:
                from flexbot_control.tasks import make_task
                p = self.params
                try:
                    tr = make_task(goal.task, model=self.model, start_q=start, dt=self.port.dt,
                                   position_lower=p.position_lower,
                                   position_upper=p.position_upper,
                                   velocity_limit=p.velocity_limit)
                except ValueError as exc:
                    raise ShapingError(f'task refused: {exc}') from exc
                original = Load(q=tr.q, dq=tr.dq, ddq=tr.ddq, label=goal.task)
            else:
                original = Load(task=goal.task, label=goal.task)
        elif goal.q is not None:
            original = Load(q=goal.q, dq=goal.dq, ddq=goal.ddq, label='trajectory')
        else:
            raise ShapingError('give a task or a trajectory')
        self.original = original
        before, fb = self._run(original, 'evaluate', 1, joints)
        dt = self.port.dt
        qd = before.load_ref.copy()
        dqd = original.dq if original.dq is not None else np.gradient(qd, dt, axis=0,
                                                                        edge_order=2)
        ddqd = original.ddq if original.ddq is not None else np.gradient(dqd, dt, axis=0,
                                                                          edge_order=2)
        self._start_q = qd[0].copy()
        # a lead-in at rest before the desired motion: the shaped motor reference starts moving
        # before the load must (eq 5.10's correction anticipates), and the servo holds the robot
        # under the first sample's feedforward until the start (ServoCore.arm), which must be
        # the holding torque.  The unshaped run is taken as resting there (it starts at rest).
        k0 = int(round(LEAD_IN / dt))
        qd, dqd, ddqd = (np.vstack([np.repeat(a[:1], k0, axis=0) * w, a])
                         for a, w in ((qd, 1.0), (dqd, 0.0), (ddqd, 0.0)))
        before = Run(before.status, before.message, dt,
                     *(np.vstack([np.repeat(a[:1], k0, axis=0), a]) for a in (
                         before.motor_ref, before.motor, before.load_ref, before.load)),
                     imu=None if before.imu is None else np.vstack([
                         before.imu_pre[-k0:] if before.imu_pre is not None and
                         len(before.imu_pre) >= k0 else np.full((k0, 3), np.nan), before.imu]))
        identified, ilc_norms = [], []
        for i, j in enumerate(joints):
            if k[i] == 0:
                ident = self.identify(j, goal.ilc_iterations, load_source=goal.load_source)
                identified.append(ident)
                ilc_norms += ident.ilc_norms
                k[i], d[i] = ident.kj, ident.dj
        models = {}
        Jl = []
        for i, j in enumerate(joints):
            jl = self.jl(j, self._start_q)
            Jl.append(jl)
            models[j] = SingleMass(jl, k[i], d[i], self.N[j])
        shaped, shown, corr, pred, delay = self.shaped_load(goal.method, joints, models, qd,
                                                            dqd, ddqd, goal.deflection)
        if goal.learn_feedforward:
            _, after, u, norms = self._learn(shaped, joints, goal.ilc_iterations, 'ilc', qd)
            shaped.feedforward = u
            ilc_norms += norms
        after, _ = self._run(shaped, 'evaluate', 2, joints, qd)
        n = max(len(before.load), len(after.load))
        e0 = load_errors(qd, before, n)[:, joints]
        e1 = load_errors(qd, after, n)[:, joints]
        b, a = np.linalg.norm(e0, axis=0), np.linalg.norm(e1, axis=0)
        red = 100.0 * (b - a) / b
        overall = 100.0 * (np.linalg.norm(e0) - np.linalg.norm(e1)) / np.linalg.norm(e0)
        wins = []
        for i0, i1 in task_windows(_pad(dqd, n), joints, dt):
            wb, wa = np.linalg.norm(e0[i0:i1]), np.linalg.norm(e1[i0:i1])
            wins.append(((i0 - k0) * dt, (i1 - k0) * dt, wb, wa,
                         100.0 * (wa - wb) / wb if wb > 0 else 0.0))
        stops = []
        for i0, i1 in stop_windows(_pad(dqd, n), joints, dt):
            wb, wa = np.linalg.norm(e0[i0:i1]), np.linalg.norm(e1[i0:i1])
            stops.append(((i0 - k0) * dt, (i1 - k0) * dt, wb, wa,
                          100.0 * (wa - wb) / wb if wb > 0 else 0.0))
        # the transient part: each window's error minus its settled value (the mean over the
        # last tenth of the window, e.g. the gravity sag tau_g / k_j at a stop, which no
        # shaping of the motion changes)
        t0n = t1n = 0.0
        for i0, i1 in task_windows(_pad(dqd, n), joints, dt):
            m = max(1, (i1 - i0) // 10)
            t0n += np.sum((e0[i0:i1] - e0[i1 - m:i1].mean(axis=0)) ** 2)
            t1n += np.sum((e1[i0:i1] - e1[i1 - m:i1].mean(axis=0)) ** 2)
        transient = (float(np.sqrt(t0n)), float(np.sqrt(t1n)))
        worst = max(wins, key=lambda w: w[2])
        out = Outcome(list(goal.joints), goal.method, k, d, Jl, b, a, red, overall, wins,
                      (worst[0], worst[1], worst[4]), delay, identified, before, after, qd,
                      shown, corr, pred, ilc_norms)
        out.load_error_after_own = np.linalg.norm(load_errors(after.load_ref, after)[:, joints],
                                                  axis=0)
        out.stops = stops
        out.imu_error_before, out.imu_error_after = self.imu_errors(
            joints, models, qd, dqd, ddqd, (before, after), n)
        out.notes = list(self.notes)
        out.transient = transient
        grew = [w for w in wins if w[4] > 0]
        sg = [w for w in stops if w[4] > 0]
        out.message = (f'{goal.method} on {", ".join(goal.joints)}: load-side error 2-norm '
                       f'{np.linalg.norm(e0):.4g} -> {np.linalg.norm(e1):.4g} rad '
                       f'({-overall:+.1f} %); {len(wins)} windows, '
                       + (f'{len(grew)} grew (worst {max(w[4] for w in grew):+.1f} %)' if grew
                          else 'none grew')
                       + (f'; {len(stops)} stops, '
                          + (f'{len(sg)} grew (worst {max(w[4] for w in sg):+.1f} %)' if sg
                             else 'none grew') if stops else '')
                       + (f'; IMU (above {IMU_F_CUT:g} Hz) {np.linalg.norm(out.imu_error_before):.4g}'
                          f' -> {np.linalg.norm(out.imu_error_after):.4g} rad'
                          if np.all(np.isfinite(out.imu_error_before)) else '')
                       + ''.join(f'; {x}' for x in self.notes))
        return out

    def imu_errors(self, joints, models, qd, dqd, ddqd, runs, n):
        """Per run, the load error 2-norm per shaped joint as the tool IMU shows it
        (:func:`imu_load_error`, above IMU_F_CUT) against the desired qd (padded to n samples at
        rest); the posture for its kinematics is the motor's theta_m / N minus the nominal
        deflection tau_l / k_j (k_j of the shaping for the shaped joints, nominal for the
        others), and the joints not shaped move as their motors do (``q_motor``); the error is
        solved for :func:`imu_solved_joints` (the arm joints beside the shaped ones).  NaN (and
        a note) for a run without IMU samples."""
        from flexbot_control.feedforward import load_torques
        nan = np.full(len(joints), np.nan)
        if any(r.imu is None for r in runs):
            self.notes.append('no IMU samples from the servo port: IMU errors NaN')
            return nan, nan.copy()
        q, dq, ddq = _pad(qd, n), _pad(dqd, n), _pad(ddqd, n)
        dq[len(qd):] = 0.0
        ddq[len(qd):] = 0.0
        k = np.array(self.params.joint_stiffness, float)
        for j in joints:
            k[j] = models[j].kj
        tau = load_torques(self.model, q, dq, ddq)
        out = []
        for r in runs:
            try:
                q_m = _pad(r.motor, n) / self.N
                e = imu_load_error(self.model, q, dq, ddq, _pad(r.imu, n),
                                   imu_solved_joints(joints), self.port.dt,
                                   q_tilt=q_m - tau / k, q_motor=q_m)[:, :len(joints)]
                out.append(np.linalg.norm(e, axis=0))
            except ValueError as exc:
                self.notes.append(f'IMU error not estimated: {exc}')
                out.append(nan.copy())
        return out[0], out[1]

    def restore(self):
        """Load the original (unshaped) task again."""
        if self.original is not None:
            self.port.load(self.original)


def _single_mass_method(method):
    """The method of the "as printed" estimate beside the motor-driven one (Identified.
    single_mass): 'ode' -> its start, the Coulomb envelope."""
    return 'fit_coulomb' if method == 'ode' else method


def identify_step(port, params, model, j, q0, iterations, amplitude=ID_STEP['amplitude'],
                  feedback=None, cancelled=None, method='fit', load_source='imu'):
    """Sec 5.4's identification on its own (the identifier's ``step`` method calls it; the
    shaper's :meth:`Procedure.shape` runs the same :meth:`Procedure.identify`): ILC on a fast
    motor-side step of joint ``j`` from the posture ``q0`` (``iterations`` at most, stopped
    when converged), then eqs 5.1-5.6 on the load side of the best run from ``load_source``
    (the tool IMU by default; LOAD_SOURCES), with the nominal J_l of ``q0``
    (step_id.identify_from_step's ``method``); the other source is analysed beside it when
    there (Identified.step_imu, step_position).  Returns (Identified, notes);
    ShapingError / Cancelled as :func:`shape`.  Leaves the last step loaded in the servo."""
    proc = Procedure(port, params, model, feedback, cancelled)
    proc._start_q = np.asarray(q0, dtype=float).copy()
    return proc.identify(int(j), int(iterations), amplitude=float(amplitude),
                         method=method, load_source=load_source), proc.notes


def shape(port, params, model, goal, feedback=None, cancelled=None, restore=True):
    """Run the procedure; unless ``goal.apply`` (or on failure/cancel) the original task is
    loaded again at the end.  Returns the :class:`Outcome`; raises ShapingError / Cancelled."""
    proc = Procedure(port, params, model, feedback, cancelled)
    ok = False
    try:
        out = proc.shape(goal)
        ok = True
        return out
    finally:
        if restore and not (ok and goal.apply):
            try:
                proc.restore()
            except Exception:  # noqa: BLE001 - the original error matters more
                pass
