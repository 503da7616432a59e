"""The servo's per-sample logic without ROS: hold, task iterations, modes, safety (no rclpy).

`ServoCore` owns the controller (the P-PI cascade of eq. 2.12, or the DOB framework controller
of eq. 4.3), the loaded task (load-side reference, F1 = N * q_ref, RNE feedforward computed once
for the whole trajectory) and the recording of one iteration. The ROS node feeds it one encoder
sample at a time through :meth:`ServoCore.update` and publishes the torque it returns.

States: ``idle`` (hold where the robot stands: the reference is the motor position measured when
holding began, the feedforward its gravity torque), ``armed`` (an iteration was requested; hold
until the robot stands at the task's start, e.g. after the simulator's reset), ``running``.
An iteration ends ``ok`` after its last sample, or early as ``unstable`` (load-side error beyond
``abort_error``, the torque saturated for ``abort_saturation_time``, or chatter: a sustained
oscillation of the feedback torque, :mod:`flexbot_control.chatter`), ``limit`` (a joint beyond
its position limit) or ``aborted`` (:meth:`abort`, e.g. on a timeout).

Feedforward and the zero-order hold: the torque answered for sample k is held over
[t_k, t_k+1] (lockstep simulation, like a drive's DAC).  Holding the feedforward evaluated at t_k
applies it half a sample late on average, a lag of dt/2 that open loop leaves a load-side error
of about dt/2 * dq (1e-4 rad on the joint-1 arc at 2 kHz).  The feedforward of sample k is
therefore the mean of the continuous feedforward over the hold interval, approximated by the
trapezoidal rule (u_ff(t_k) + u_ff(t_k+1)) / 2 (error O(dt^2 d2u/dt2)); with a rigid reducer the
feedforward alone then tracks within 1e-6 rad (see the tests).

Gains: :meth:`ServoCore.set_gains` refuses gains that would make a joint's two-mass model
unstable in the sampled loop (:func:`flexbot_control.stability.check_gains_stable`), unless
forced.

Supervision off the loop (as ros2_control prepares a controller before it activates it): every
change has a *prepare* step that does the work (the RNE feedforward of a whole trajectory, the
stability check of new gains, the discretised DOB realisation, an identification experiment)
without touching what the loop reads, and an *install* step that only checks the state and swaps
references: :meth:`prepare_trajectory` / :meth:`install_task`,
:meth:`prepare_gains` / :meth:`install_gains`, :meth:`prepare_mode` / :meth:`apply_mode`. The servo node
runs the prepare steps outside the loop's lock and holds it only for the install steps. The
prepare steps use their own pinocchio data, never the loop's.
"""
import math
from dataclasses import dataclass, field

import numpy as np

from flexbot_control.cascade import (TABLE_3_1_FINAL, TABLE_3_1_INITIAL, PPICascade,
                                     identification_gains, validate_gains)
from flexbot_control.chatter import LEVEL as CHATTER_LEVEL
from flexbot_control.chatter import ChatterDetector
from flexbot_control.cost import iteration_metrics
from flexbot_control.dob import DOBController
from flexbot_control.dob_check import check_dob_admissible, q_bandwidth_hz
from flexbot_control.excitation import sine_by_sine, sine_sweep
from flexbot_control.feedforward import (deflected_motor_reference, gravity_feedforward,
                                         load_torques, motor_reference, motor_torque_from_load)
from flexbot_control.stability import check_gains_stable
from flexbot_control.trajectory import Trajectory, from_dense

JOINT_NAMES = tuple(f'joint_{i}' for i in range(1, 7))
# a load within this of a position limit [rad] is on its stop (the limit check of an iteration;
# far below the encoders' resolution on the load side, far above the limits' rounding)
LIMIT_REACHED = 1e-9
_f1 = motor_reference      # F1; prepare_trajectory's argument of that name shadows it
_max = np.maximum.reduce          # the ufunc reduction itself, without np.max's wrappers

# Table 3.1 (sec 3.7) initial and final gains live in flexbot_control.cascade (re-exported here)
__all__ = ['AddedFeedforward', 'GAIN_PRESETS', 'JOINT_NAMES', 'LoadedTask', 'MotorReference',
           'ServoCore', 'TABLE_3_1_FINAL', 'TABLE_3_1_INITIAL']
GAIN_PRESETS = {'table_3_1_initial': TABLE_3_1_INITIAL, 'table_3_1_final': TABLE_3_1_FINAL}


@dataclass
class MotorReference:
    """A motor-side reference for some joints that replaces F1 = N theta_l,ref (e.g. the
    theta*_d,m of eq 5.10, sec 5.3). ``joints``: joint names or indices (k of them);
    ``position`` (T, k) [motor rad] per sample of the trajectory it goes with; ``velocity`` and
    ``acceleration`` (T, k) [motor rad/s, rad/s^2], None = second-order central differences
    (numpy.gradient) of the position. Validated by :meth:`ServoCore.prepare_trajectory`."""
    joints: tuple
    position: np.ndarray
    velocity: np.ndarray | None = None
    acceleration: np.ndarray | None = None


@dataclass
class AddedFeedforward:
    """A feedforward torque added per sample to the computed one of some joints (e.g. learned by
    ILC): ``joints`` (k names or indices), ``torque`` (T, k) [N m, motor side]."""
    joints: tuple
    torque: np.ndarray


@dataclass
class LoadedTask:
    """A task ready to run: reference, motor reference (F1) and feedforward at the servo rate.
    ``traj`` is always the DESIRED load-side trajectory (the reference of the load-side errors);
    with a :class:`MotorReference` theta_ref differs from N traj.q on its joints."""
    name: str
    traj: Trajectory
    theta_ref: np.ndarray          # (T, 6) motor rad
    dtheta_ref: np.ndarray         # (T, 6) motor rad/s
    u_ff: np.ndarray               # (T, 6) N m (feedforward + excitation)
    excitation: np.ndarray         # (T, 6) N m (the injected part alone)
    gains: dict | None = None      # gains forced for this task (identification, Table 2.1)
    meta: dict = field(default_factory=dict)
    # (6,) N m: the static torque holding the start (gravity at theta_ref[0] / N), commanded
    # while the iteration waits for its start; None = u_ff[0]
    u_hold: np.ndarray | None = None


class ServoCore:
    """See the module docstring. ``params``: flexbot_sim RobotParams (the controller's nominal
    model: gear ratios, motor inertia and damping, limits); ``model``: pinocchio model of the
    arm."""

    def __init__(self, params, model, dt, gains=TABLE_3_1_INITIAL, w1=1.0, w2=0.3,
                 abort_error=0.2, abort_saturation_time=0.25, start_tolerance=0.02,
                 deflection_compensation=False, chatter_level=CHATTER_LEVEL):
        self.params = params
        self.model = model
        self.data = model.createData()            # the loop's (hold feedforward)
        self._prep_data = model.createData()       # the prepare steps' (supervisor thread)
        self.dt = float(dt)
        self._dt_ns = int(round(self.dt * 1e9))
        self.N = np.asarray(params.gear_ratio, dtype=float)
        self.torque_limit = np.asarray(params.torque_limit, dtype=float)
        self.w1, self.w2 = float(w1), float(w2)
        self.abort_error = float(abort_error)
        self.abort_sat_samples = max(1, int(round(abort_saturation_time / self.dt)))
        # chatter (sec 3.7): sustained oscillation of the feedback torque u - u_ff (the loop's
        # own part: the feedforward and an identification excitation are left out), per
        # flexbot_control.chatter; level in units of the torque limit, 0 = not watched
        level = float(chatter_level)
        if not np.isfinite(level) or level < 0:
            raise ValueError(f'chatter_level must be finite and >= 0, got {chatter_level!r}')
        self._chatter = ChatterDetector(self.torque_limit, self.dt, level) if level else None
        self._fb = np.zeros(6)
        self.start_tolerance = float(start_tolerance)
        # F1 = N (q + tau_l / k_nominal) instead of N q for the tasks loaded from now on
        self.deflection_compensation = bool(deflection_compensation)
        kp, kv, ki = validate_gains(gains['kp'], gains['kv'], gains['ki'])
        self.cascade = PPICascade(kp, kv, ki, self.dt, self.torque_limit)
        self.controller = self.cascade
        self.mode = 'pid'
        self.dob_tuned = None
        self.dob_omega = 2 * np.pi * 20.0
        self.excitation_spec = None
        self.task = None
        self.state = 'idle'
        self.status = ''
        self.message = ''
        self.iterations = 0
        # hold
        self._hold_theta = None
        self._hold_ff = np.zeros(6)
        self._zero = np.zeros(6)
        self._u = np.zeros(6)
        self._e = np.zeros(6)
        self._sat_run = np.zeros(6, dtype=np.int64)
        self._sat = np.zeros(6, dtype=bool)
        self._sat_any = False          # a joint saturated in the last sample (run nonzero)
        self._lim = np.zeros(6, dtype=bool)
        self._invN = 1.0 / self.N
        lo = np.asarray(params.position_lower, dtype=float)
        hi = np.asarray(params.position_upper, dtype=float)
        self._q_mid, self._q_half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        self._qt = np.zeros(6)
        self.i = 0
        self.n_run = 0
        self.rec = None
        self._run_task = None          # the task of the armed/running/last iteration
        self._saved_gains = None

    # ------------------------------------------------------------------ configuration
    def gains(self):
        """Gains of the P-PI cascade (the C of the DOB mode) as a dict of arrays."""
        return {'kp': self.cascade.kp.copy(), 'kv': self.cascade.kv.copy(),
                'ki': self.cascade.ki.copy()}

    def stability_postures(self):
        """Postures at which :meth:`set_gains` checks the two-mass loops: five samples of the
        loaded task (start, quarters, end), else the posture held, else 'home'."""
        if self.task is not None:
            q = self.task.traj.q
            return q[np.unique(np.linspace(0, len(q) - 1, 5).round().astype(int))]
        if self._hold_theta is not None:
            return self._hold_theta / self.N
        return self.params.posture('home')

    def set_gains(self, kp, kv, ki, force=False):
        """Replace all gains (only between iterations). In DOB mode these are C_t (eq. 4.10).

        Validated (finite, >= 0, one per joint: ValueError, nothing changes).  In 'pid' and
        'identification' mode the gains must also keep every joint's two-mass model stable in
        the sampled loop at :meth:`stability_postures`
        (:func:`~flexbot_control.stability.check_gains_stable`, ZOH without extra delay as in
        lockstep, backward-difference encoder velocity); ``force=True`` skips that check.  In
        DOB mode C_t is refused (``force`` or not) when C_t^-1 is unstable or improper, when Q
        violates eq. 4.6 (:meth:`check_dob`) or the controller C_ue* of eq. 4.3 itself has
        unstable poles (the framework's point is that C_t need not stabilise the plant alone).
        :meth:`prepare_gains` then :meth:`install_gains`."""
        self.install_gains(self.prepare_gains(kp, kv, ki, force))

    def _check_gains_settable(self):
        if self.state == 'running':
            raise ValueError('an iteration is running: gains change only between iterations')
        if self.state == 'armed' and self._saved_gains is not None:
            raise ValueError(f'{self._run_task.name} is armed with its own (Table 2.1) gains: set '
                             'gains after it')

    def prepare_gains(self, kp, kv, ki, force=False):
        """The prepare step of :meth:`set_gains`: validation, the stability check (unless
        ``force``) or, in DOB mode, the discretised realisation of eq. 4.3 with the new C_t.
        Changes nothing; returns an opaque dict for :meth:`install_gains`."""
        self._check_gains_settable()
        kp, kv, ki = validate_gains(kp, kv, ki)
        gains = {'kp': kp, 'kv': kv, 'ki': ki}
        if self.mode == 'dob':       # validates C_ue* (unstable poles refused)
            self.check_dob(self.gains(), gains, self.dob_omega / (2 * np.pi))
            return {'mode': 'dob', 'gains': gains,
                    'controller': self._make_dob(self.gains(), gains, self.dob_omega)}
        if not force:
            self.check_gains(kp, kv, ki)
        return {'mode': self.mode, 'gains': gains}

    def install_gains(self, prepared):
        """The install step of :meth:`set_gains` (reference swaps and six-element copies);
        ValueError when an iteration started or the mode changed since the prepare step."""
        self._check_gains_settable()
        if prepared['mode'] != self.mode:
            raise ValueError(f'the mode changed to {self.mode} while the gains were prepared '
                             f'for {prepared["mode"]}: set them again')
        g = prepared['gains']
        if self.mode == 'dob':
            self.controller = prepared['controller']
            self.dob_tuned = g
            return
        self.cascade.set_gains(g['kp'], g['kv'], g['ki'])

    def check_gains(self, kp, kv, ki, postures=None):
        """ValueError unless every joint's sampled two-mass loop is asymptotically stable at
        ``postures`` (default :meth:`stability_postures`) under these gains. Reads only the
        model: safe beside the loop."""
        kp, kv, ki = validate_gains(kp, kv, ki)
        q = self.stability_postures() if postures is None else postures
        ok, reasons = check_gains_stable(self.params, self.model, kp, kv, ki, q, self.dt)
        if not ok:
            raise ValueError('gains refused, the sampled two-mass loop would not be '
                             'asymptotically stable: ' + '; '.join(reasons))

    def check_dob(self, c, ct, q_bandwidth, postures=None):
        """ValueError with the reason unless the DOB framework is well posed for C = ``c``,
        C_t = ``ct`` and Q of ``q_bandwidth`` Hz on the nominal two-mass joints at ``postures``
        (default :meth:`stability_postures`): C_t^-1 stable and proper, C stabilising G and
        eq 4.6 (:func:`flexbot_control.dob_check.check_dob_admissible`).  Reads only the
        model: safe beside the loop."""
        q = self.stability_postures() if postures is None else postures
        verdict = check_dob_admissible(self.params, self.model, c, ct, q_bandwidth, self.dt, q)
        if not verdict.ok:
            raise ValueError('DOB refused: ' + verdict.message())

    def _make_dob(self, c, ct, omega):
        return DOBController((c['kp'], c['kv'], c['ki']), (ct['kp'], ct['kv'], ct['ki']),
                             self.dt, self.torque_limit, omega_n=omega)

    def set_mode(self, mode, excitation=None, tuned_gains=None, q_bandwidth=0.0):
        """'pid', 'dob' (C_t = tuned_gains or C, Q of eq. 4.11 with q_bandwidth Hz) or
        'identification' (excitation: dict of flexbot_control.excitation parameters):
        :meth:`prepare_mode` then :meth:`apply_mode`."""
        self.apply_mode(self.prepare_mode(mode, excitation, tuned_gains, q_bandwidth))

    def _check_reconfigurable(self, what):
        if self.state == 'running':
            raise ValueError(f'an iteration is running: the {what} changes only between '
                             'iterations')
        if self.state == 'armed':
            raise ValueError(f'{self._run_task.name} is armed: abort it before changing the '
                             f'{what}')

    def prepare_mode(self, mode, excitation=None, tuned_gains=None, q_bandwidth=0.0):
        """The prepare step of :meth:`set_mode`: validates and builds what the mode needs (the
        DOB realisation, the identification experiment) without changing anything; ValueError
        with the reason. Returns an opaque dict for :meth:`apply_mode`."""
        if mode not in ('pid', 'dob', 'identification'):
            raise ValueError(f"unknown mode {mode!r}; valid: pid, dob, identification")
        self._check_reconfigurable('mode')
        prepared = {'mode': mode, 'controller': self.cascade}
        if mode == 'dob':
            bw = q_bandwidth_hz(q_bandwidth, self.dt)     # (0, rate/4] Hz, 0 = 20 Hz
            ct = tuned_gains or self.gains()
            ct = dict(zip(('kp', 'kv', 'ki'), validate_gains(ct['kp'], ct['kv'], ct['ki'])))
            self.check_dob(self.gains(), ct, bw)
            prepared['controller'] = self._make_dob(self.gains(), ct, 2 * np.pi * bw)
            prepared['dob_omega'] = 2 * np.pi * bw
            prepared['dob_tuned'] = {k: np.array(v, float) for k, v in ct.items()}
        elif mode == 'identification':
            if not excitation:
                raise ValueError('identification mode needs an excitation')
            prepared['task'] = self._identification_task(excitation)
            prepared['excitation'] = excitation
        return prepared

    def apply_mode(self, prepared):
        """The install step of :meth:`set_mode`: swaps in what :meth:`prepare_mode` built
        (references only); ValueError when an iteration started meanwhile."""
        self._check_reconfigurable('mode')
        mode = prepared['mode']
        leaving_identification = (self.mode == 'identification' and mode != 'identification')
        self.controller = prepared['controller']
        if mode == 'dob':
            self.dob_omega = prepared['dob_omega']
            self.dob_tuned = prepared['dob_tuned']
        elif mode == 'identification':
            self.excitation_spec = prepared['excitation']
            self.task = prepared['task']
        if leaving_identification:
            self.task = None        # the experiment is no task for the other modes
        self.mode = mode
        self.controller.reset()
        self._hold_theta = None

    # ------------------------------------------------------------------ tasks
    def load_trajectory(self, traj: Trajectory, name='trajectory'):
        """Validate a load-side trajectory, precompute F1 and the RNE feedforward (F2) and make
        it the task: :meth:`prepare_trajectory` then :meth:`install_task`."""
        return self.install_task(self.prepare_trajectory(traj, name))

    def _check_task_loadable(self):
        self._check_reconfigurable('trajectory')
        if self.mode == 'identification':
            raise ValueError("identification mode runs its own experiment; set_mode('pid') "
                             'first to load a task')

    def install_task(self, task):
        """The install step: make a :class:`LoadedTask` from :meth:`prepare_trajectory` the
        task (a reference swap); ValueError when an iteration is armed or running."""
        if not isinstance(task, LoadedTask):
            raise ValueError(f'task must be a LoadedTask, got {type(task).__name__}')
        self._check_task_loadable()
        self.task = task
        return task

    def _joint_columns(self, what, joints, arr, T):
        """(indices, (T, k) float array) of one servo input, validated (ValueError)."""
        idx = []
        for jn in joints:
            if isinstance(jn, (int, np.integer)) and 0 <= int(jn) < 6:
                idx.append(int(jn))
            elif jn in JOINT_NAMES:
                idx.append(JOINT_NAMES.index(jn))
            else:
                raise ValueError(f'{what}: unknown joint {jn!r}; valid: {list(JOINT_NAMES)}')
        if not idx:
            raise ValueError(f'{what}: no joints named')
        if len(set(idx)) != len(idx):
            raise ValueError(f'{what}: a joint is named twice ({list(joints)})')
        try:
            a = np.array(arr, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f'{what} must be numeric') from exc
        if a.size != T * len(idx):
            raise ValueError(f'{what} has {a.size} values, expected {T} samples x {len(idx)} '
                             f'joints = {T * len(idx)}')
        a = a.reshape(T, len(idx))
        if not np.all(np.isfinite(a)):
            i, c = np.argwhere(~np.isfinite(a))[0]
            raise ValueError(f'{what} is not finite at sample {i}, {JOINT_NAMES[idx[c]]}')
        return idx, a

    def _motor_reference_columns(self, mref, T):
        """Validated columns, position, velocity, acceleration of a MotorReference; its position
        and velocity divided by N must lie within the joint limits (ValueError says by how
        much)."""
        if not isinstance(mref, MotorReference):
            raise ValueError(f'motor_reference must be a MotorReference, got '
                             f'{type(mref).__name__}')
        idx, pos = self._joint_columns('motor reference', mref.joints, mref.position, T)
        if T < 3 and (mref.velocity is None or mref.acceleration is None):
            raise ValueError('a motor reference of fewer than 3 samples needs its velocity and '
                             'acceleration')
        vel = (np.gradient(pos, self.dt, axis=0, edge_order=2) if mref.velocity is None else
               self._joint_columns('motor reference velocity', mref.joints, mref.velocity, T)[1])
        acc = (np.gradient(vel, self.dt, axis=0, edge_order=2) if mref.acceleration is None
               else self._joint_columns('motor reference acceleration', mref.joints,
                                        mref.acceleration, T)[1])
        N = self.N[idx]
        p = self.params
        lo = np.asarray(p.position_lower, float)[idx]
        hi = np.asarray(p.position_upper, float)[idx]
        vl = np.asarray(p.velocity_limit, float)[idx]
        q, dq = pos / N, vel / N
        over = np.maximum(q - hi, lo - q)
        vover = np.abs(dq) - vl
        problems = []
        for c, jn in enumerate(idx):
            i = int(np.argmax(over[:, c]))
            if over[i, c] > 1e-9:
                problems.append(f'{JOINT_NAMES[jn]} position {q[i, c]:.6f} rad leaves '
                                f'[{lo[c]:.6f}, {hi[c]:.6f}] by {over[i, c]:.6f} rad at t='
                                f'{i * self.dt:.4f} s')
            i = int(np.argmax(vover[:, c]))
            if vover[i, c] > 1e-9:
                problems.append(f'{JOINT_NAMES[jn]} velocity |{dq[i, c]:.6f}| rad/s exceeds '
                                f'{vl[c]:.6f} rad/s by {vover[i, c]:.6f} rad/s at t='
                                f'{i * self.dt:.4f} s')
        if problems:
            raise ValueError('motor reference / N beyond the joint limits: '
                             + '; '.join(problems))
        return idx, pos, vel, acc

    def prepare_trajectory(self, traj: Trajectory, name='trajectory', motor_reference=None,
                           feedforward=None):
        """The prepare step of :meth:`load_trajectory`: the motor reference F1 = N q and the
        RNE feedforward of the whole trajectory, as a :class:`LoadedTask`; changes nothing.

        Servo inputs for shaping (sec 5.3-5.4), both validated here (ValueError, nothing
        changes): ``motor_reference`` (:class:`MotorReference`) replaces F1 on its joints, and
        the RNE feedforward is then computed from the modified trajectory (those joints at
        theta*/N with its derivatives, the others at q); ``feedforward``
        (:class:`AddedFeedforward`) is added per sample to the feedforward of its joints after
        the hold-interval mean (a learned torque is applied as learned), |torque| <= the
        torque limit. ``traj`` stays the desired load trajectory of the result's load errors."""
        self._check_task_loadable()
        if not isinstance(traj, Trajectory):
            raise ValueError(f'traj must be a flexbot_control.trajectory.Trajectory, got '
                             f'{type(traj).__name__}')
        T = len(traj)
        mref = None if motor_reference is None else self._motor_reference_columns(
            motor_reference, T)
        added = None
        if feedforward is not None:
            if not isinstance(feedforward, AddedFeedforward):
                raise ValueError(f'feedforward must be an AddedFeedforward, got '
                                 f'{type(feedforward).__name__}')
            added = self._joint_columns('feedforward torque', feedforward.joints,
                                        feedforward.torque, T)
            lim = self.torque_limit[added[0]]
            peak = np.max(np.abs(added[1]), axis=0)
            if np.any(peak > lim):
                c = int(np.argmax(peak - lim))
                raise ValueError(f'feedforward torque of {JOINT_NAMES[added[0][c]]} reaches '
                                 f'{peak[c]:.4g} N m, beyond its torque limit {lim[c]:.4g} N m')
        if mref is not None:
            return self._prepare_with_motor_reference(traj, name, mref, added)
        tau_l = load_torques(self.model, traj.q, traj.dq, traj.ddq, data=self._prep_data)
        if self.deflection_compensation:
            theta_ref, dtheta_ref = deflected_motor_reference(
                traj.q, traj.dq, tau_l, self.dt, self.N, self.params.joint_stiffness)
            # the motor follows theta_ref: its inertia and damping act on that motion
            dq_m = dtheta_ref / self.N
            ddq_m = np.gradient(dq_m, self.dt, axis=0) if len(dq_m) > 1 else traj.ddq
        else:
            theta_ref, dtheta_ref = _f1(traj.q, traj.dq, self.N)
            dq_m, ddq_m = traj.dq, traj.ddq
        u_ff = motor_torque_from_load(tau_l, dq_m, ddq_m, self.N, self.params.motor_inertia,
                                      self.params.motor_damping)
        return self._loaded(name, traj, theta_ref, dtheta_ref, u_ff, added)

    def _loaded(self, name, traj, theta_ref, dtheta_ref, u_ff, added, meta=None):
        # mean over the hold interval [t_k, t_k+1] (trapezoidal rule): see the module docstring
        u_ff[:-1] += u_ff[1:]
        u_ff[:-1] *= 0.5
        if added is not None:                  # once here, never per sample
            u_ff[:, added[0]] += added[1]
        # at rest before the start the robot needs the start's static torque, not u_ff[0],
        # the mean over the first sample, which holds the first acceleration too (a fast
        # reference would be pushed off its start)
        u_hold = gravity_feedforward(self.model, theta_ref[0] / self.N, self.N,
                                     data=self._prep_data)
        return LoadedTask(name, traj, np.ascontiguousarray(theta_ref),
                          np.ascontiguousarray(dtheta_ref), np.ascontiguousarray(u_ff),
                          np.zeros_like(u_ff), meta=meta or {}, u_hold=u_hold)

    def _prepare_with_motor_reference(self, traj, name, mref, added):
        """F1 replaced on the motor reference's joints; the RNE feedforward of the modified
        trajectory (sec 5.3: "the resulting feedforward torques" follow from the reshaped
        motor reference): those joints at theta*/N, dtheta*/N, ddtheta*/N."""
        idx, pos, vel, acc = mref
        q, dq, ddq = traj.q.copy(), traj.dq.copy(), traj.ddq.copy()
        N = self.N[idx]
        q[:, idx], dq[:, idx], ddq[:, idx] = pos / N, vel / N, acc / N
        tau_l = load_torques(self.model, q, dq, ddq, data=self._prep_data)
        if self.deflection_compensation:
            theta_ref, dtheta_ref = deflected_motor_reference(
                traj.q, traj.dq, tau_l, self.dt, self.N, self.params.joint_stiffness)
            dq_m = dtheta_ref / self.N
            ddq_m = np.gradient(dq_m, self.dt, axis=0) if len(dq_m) > 1 else traj.ddq.copy()
        else:
            theta_ref, dtheta_ref = _f1(traj.q, traj.dq, self.N)
            dq_m, ddq_m = dq.copy(), ddq.copy()
        theta_ref[:, idx], dtheta_ref[:, idx] = pos, vel
        dq_m[:, idx], ddq_m[:, idx] = vel / N, acc / N
        u_ff = motor_torque_from_load(tau_l, dq_m, ddq_m, self.N, self.params.motor_inertia,
                                      self.params.motor_damping)
        return self._loaded(name, traj, theta_ref, dtheta_ref, u_ff, added,
                            meta={'motor_reference_joints': [JOINT_NAMES[j] for j in idx]})

    def _identification_task(self, spec):
        joint = spec.get('joint')
        if joint not in JOINT_NAMES:
            raise ValueError(f'excitation joint {joint!r} unknown; valid: {list(JOINT_NAMES)}')
        j = JOINT_NAMES.index(joint)
        kind = spec.get('type')
        required = {'sweep': ('f_start', 'f_end', 'duration'),
                    'sine_by_sine': ('frequencies',)}.get(kind, ())
        missing = [k for k in required if spec.get(k) is None]
        if missing:
            raise ValueError(f'{kind} excitation needs {", ".join(missing)}')
        try:
            amp = float(spec.get('amplitude', 0.0))
        except (TypeError, ValueError) as exc:
            raise ValueError(f'excitation amplitude must be a number, got '
                             f'{spec.get("amplitude")!r}') from exc
        amps = spec.get('amplitudes')                                  # sine-by-sine, per f
        amps = np.asarray([] if amps is None else amps, dtype=float).reshape(-1)
        if kind == 'sine_by_sine' and amps.size:
            if amps.size != len(spec['frequencies']):
                raise ValueError(f'amplitudes must be empty or one per frequency '
                                 f'({len(spec["frequencies"])}), got {amps.size}')
        else:
            amps = np.array([amp])
        lim = self.torque_limit[j]
        if not np.all(np.isfinite(amps)) or np.any(amps <= 0) or np.any(amps > lim):
            raise ValueError(f'excitation amplitude must be in (0, {lim:g}] N m for {joint}, '
                             f'got {amps.tolist() if amps.size > 1 else amps[0]}')
        if kind == 'sweep':
            ex = sine_sweep(spec['f_start'], spec['f_end'], amp, spec['duration'], self.dt,
                            'logarithmic' if spec.get('logarithmic') else 'linear',
                            fade=float(spec.get('fade') or 0.0))
        elif kind == 'sine_by_sine':
            ex = sine_by_sine(spec['frequencies'], amps if amps.size > 1 else amps[0], self.dt,
                              dwell=spec.get('dwell', 2.0), settle=spec.get('settle', 1.0))
        else:
            raise ValueError(f"excitation type must be 'sweep' or 'sine_by_sine', got {kind!r}")
        T = len(ex.u)
        q0 = self.params.posture('identification')
        if spec.get('posture') is not None and len(spec['posture']):
            q0 = np.asarray(spec['posture'], dtype=float)
            lo, hi = self.params.position_lower, self.params.position_upper
            if q0.shape != (6,) or not np.all(np.isfinite(q0)) or np.any(q0 < lo) \
                    or np.any(q0 > hi):
                raise ValueError(f'excitation posture must be 6 finite load-side angles within '
                                 f'the joint limits [rad], got {spec["posture"]!r}')
        q = np.tile(q0, (T, 1))
        traj = from_dense(q, self.dt)
        theta_ref, dtheta_ref = motor_reference(traj.q, traj.dq, self.N)
        u_ff = np.tile(gravity_feedforward(self.model, q0, self.N, data=self._prep_data),
                       (T, 1))
        excitation = np.zeros((T, 6))
        excitation[:, j] = ex.u
        gains = identification_gains(j)
        return LoadedTask(f'identification:{joint}', traj, theta_ref, dtheta_ref,
                          u_ff + excitation, excitation, gains=gains,
                          meta={'excitation': ex, 'joint': joint})

    def start_posture(self):
        """Where the motor holds the task's start, in load-side units: theta_ref[0] / N (the
        start posture itself with F1 = N q; offset by tau_l/k with deflection compensation)."""
        if self.task is None:
            raise ValueError('no task loaded: call set_trajectory (or set_mode identification)')
        return self.task.theta_ref[0] / self.N

    # ------------------------------------------------------------------ iterations
    def arm(self, wait_for_stamp=False):
        """Request an iteration. By default it starts at the first sample at which the robot
        stands at the task's start. With ``wait_for_stamp`` it starts at the first sample
        stamped at or after the one :meth:`start_at` names (the first sample after the
        simulator's reset); until then it commands the start's feedforward alone, under which
        the reset robot rests in equilibrium, so every iteration begins from the same state."""
        if self.task is None:
            raise ValueError('no task loaded: call set_trajectory first')
        if self.state in ('armed', 'running'):
            raise ValueError(f'an iteration is already {self.state}')
        T = len(self.task.traj)
        self._run_task = self.task
        self.rec = {k: np.zeros((T, 6)) for k in ('theta', 'dtheta', 'tau')}
        self.rec['q'] = np.full((T, 6), np.nan)       # ground truth, as it arrives
        self._rec_rows = tuple(self.rec[k] for k in ('theta', 'dtheta', 'tau', 'q'))
        self._have_q = np.zeros(T, dtype=bool)
        self._pending_load = {}
        self.start_stamp_ns = None
        self._saved_gains = None
        if self.task.gains is not None:
            self._saved_gains = self.gains()
            g = self.task.gains
            self.cascade.set_gains(g['kp'], g['kv'], g['ki'])
        self.state = 'armed'
        self.status = ''
        self.i = 0
        self._sat_run.fill(0)
        self._sat_any = False
        self._wait_stamp = bool(wait_for_stamp)
        self._start_stamp = None

    def start_at(self, stamp_ns):
        """With arm(wait_for_stamp=True): start at the first sample stamped >= stamp_ns."""
        self._start_stamp = int(stamp_ns)

    def start_torque(self):
        """The motor torque an iteration armed with ``wait_for_stamp`` commands until its start
        (the start's feedforward, see :meth:`arm`): a copy, or None when none is armed."""
        if self.state != 'armed' or self._run_task is None:
            return None
        task = self._run_task
        return np.array(task.u_ff[0] if task.u_hold is None else task.u_hold, dtype=float)

    def abort(self, status='aborted', message='aborted'):
        if self.state in ('armed', 'running'):
            self._finish(status, message)

    def _finish(self, status, message):
        self.n_run = self.i
        self.status, self.message = status, message
        self.state = 'idle'
        self.iterations += 1
        self._hold_theta = None
        if self._saved_gains is not None:
            g = self._saved_gains
            self.cascade.set_gains(g['kp'], g['kv'], g['ki'])
            self._saved_gains = None

    def update(self, theta, dtheta, q_load=None, stamp_ns=None):
        """One servo sample (hot path): the motor torque [N m] for the measured motor state
        (while armed and waiting for the start stamp: the start's feedforward, see :meth:`arm`).
        ``q_load``: the ground truth of this sample when it comes with it (the in-process
        coupling), else None and :meth:`record_load` files it when it arrives; ``stamp_ns``: the
        sample's stamp."""
        if self.state == 'running':
            return self._run_sample(theta, dtheta, q_load)
        if self.state == 'armed' and self._wait_stamp:
            if self._start_stamp is None or stamp_ns is None or stamp_ns < self._start_stamp:
                # feedforward of the start alone: after the sim's reset the robot rests in
                # static equilibrium under exactly this torque, however many samples pass
                task = self._run_task
                np.copyto(self._u, task.u_ff[0] if task.u_hold is None else task.u_hold)
                return self._u
            self.state = 'running'
            self.start_stamp_ns = stamp_ns
            self.controller.reset()
            self.i = 0
            u = self._run_sample(theta, dtheta, q_load)
            self._flush_pending_load()
            return u
        if self.state == 'armed':
            t0 = self._run_task.theta_ref[0]
            np.subtract(theta, t0, out=self._e)
            np.divide(self._e, self.N, out=self._e)
            if np.max(np.abs(self._e)) < self.start_tolerance:
                self.state = 'running'
                self.start_stamp_ns = stamp_ns
                self.controller.reset()
                self.i = 0
                u = self._run_sample(theta, dtheta, q_load)
                self._flush_pending_load()
                return u
        if self._hold_theta is None:
            self._hold_theta = np.array(theta, dtype=float)
            self._hold_ff = gravity_feedforward(self.model, self._hold_theta / self.N, self.N,
                                                data=self.data)
            self.controller.reset()
        return self.controller.update(self._hold_theta, self._zero, theta, dtheta,
                                      self._hold_ff, out=self._u)

    def _run_sample(self, theta, dtheta, q_load):
        i = self.i
        task = self._run_task
        # the rows of this sample, indexed once (each index makes a view)
        ref, u_ff = task.theta_ref[i], task.u_ff[i]
        u = self.controller.update(ref, task.dtheta_ref[i], theta, dtheta, u_ff, out=self._u)
        chatter = self._chatter
        if chatter is not None:
            fb = self._fb
            np.subtract(u, u_ff, out=fb)
            if i == 0:
                chatter.reset(fb)
            chattering = chatter.update(fb)
        else:
            chattering = False
        rec_theta, rec_dtheta, rec_tau, rec_q = self._rec_rows
        rec_theta[i] = theta
        rec_dtheta[i] = dtheta
        rec_tau[i] = u
        if q_load is not None:
            rec_q[i] = q_load
            self._have_q[i] = True
        self.i = i + 1
        # safety: load-side error (from the motor side), sustained saturation, position
        # limits; every sample, so in place on preallocated buffers, and the reductions over
        # six values in Python on a list (a numpy reduction costs more than the arithmetic)
        e = self._e
        np.subtract(ref, theta, out=e)
        np.multiply(e, self._invN, out=e)
        np.abs(e, out=e)
        errs = e.tolist()
        err = max(errs)
        total = sum(errs)
        if total != total:                       # a NaN (which max may skip): report it
            err = math.nan
        sat, run = self._sat, self._sat_run
        np.abs(u, out=self._qt)                  # u is clipped: at the limit = saturated
        np.greater_equal(self._qt, self.torque_limit, out=sat)
        if True in sat.tolist():
            np.add(run, 1, out=run)
            np.multiply(run, sat, out=run)       # consecutive saturated samples per joint
            self._sat_any = True
        elif self._sat_any:                      # a run ended: all back to 0
            run.fill(0)
            self._sat_any = False
        beyond = q_load is not None and self._beyond_limits(q_load)
        if not err < self.abort_error:   # also catches NaN
            j = int(np.nanargmax(e)) if np.isfinite(err) else 0
            self._finish('unstable', f'aborted at {i * self.dt:.3f} s: {JOINT_NAMES[j]} '
                         f'load-side error {err:.3g} rad exceeds {self.abort_error:g} rad')
        elif chattering:
            self._finish('unstable', f'aborted at {i * self.dt:.3f} s: '
                         + chatter.message(JOINT_NAMES))
        elif self._sat_any and _max(run) >= self.abort_sat_samples:
            j = int(np.argmax(run))
            self._finish('unstable', f'aborted at {i * self.dt:.3f} s: {JOINT_NAMES[j]} torque '
                         f'saturated for {self.abort_sat_samples * self.dt:g} s')
        elif beyond:
            self._finish('limit', f'aborted at {i * self.dt:.3f} s: a joint reached its '
                         'position limit')
        elif self.i >= len(task.traj):
            self._finish('ok', f'{self.i} samples ({self.i * self.dt:.3f} s)')
        return u

    def _beyond_limits(self, q_load):
        """True when a joint of q_load is on or beyond its position limit (|q - mid| >= half
        range - LIMIT_REACHED; the reduction over the six values on a list). "On" counts: the
        simulator's hard stop clamps the load exactly at the limit, where a strict test never
        fired and a step onto the stop ran on against it."""
        qt = self._qt
        np.subtract(q_load, self._q_mid, out=qt)
        np.abs(qt, out=qt)
        np.subtract(qt, self._q_half, out=qt)
        return max(qt.tolist()) >= -LIMIT_REACHED

    def record_load(self, stamp_ns, q_load):
        """Ground truth of one sample that arrives on its own (the load joint-state topic,
        published after the encoders so that a separate servo answers first): stored by its
        stamp in the armed, running or last iteration, and checked against the position limits
        while running ('limit' ends the iteration at the sample it arrives in, at most a sample
        or two after the one it belongs to). Samples from before the start are ignored; those
        that arrive while armed are kept until the start stamp is known."""
        if self.rec is None:
            return
        start = self.start_stamp_ns
        if start is None:
            if self.state == 'armed':
                pend = self._pending_load
                pend[int(stamp_ns)] = np.array(q_load, dtype=float)
                if len(pend) > 64:
                    del pend[min(pend)]
            return
        idx, rem = divmod(int(stamp_ns) - start, self._dt_ns)
        if rem or idx < 0 or idx >= len(self._have_q):
            return
        self.rec['q'][idx] = q_load
        self._have_q[idx] = True
        if self.state == 'running' and self._beyond_limits(q_load):
            j = int(np.argmax(self._qt))
            self._finish('limit', f'aborted at {self.i * self.dt:.3f} s: {JOINT_NAMES[j]} '
                         f'reached its position limit at {idx * self.dt:.3f} s')

    def _flush_pending_load(self):
        pend, self._pending_load = self._pending_load, {}
        for stamp in sorted(pend):
            self.record_load(stamp, pend[stamp])

    def load_complete(self):
        """True when the ground truth of every sample of the last iteration has arrived."""
        return self.rec is None or bool(self._have_q[:self.n_run].all())

    def result(self, include_signals=False):
        """Metrics of the last finished iteration (eq. 3.27 and error norms) and its signals."""
        n = self.n_run
        task = self._run_task
        rec = self.rec
        if task is None or rec is None:
            return {'status': self.status, 'message': self.message or 'no iteration run yet',
                    'samples': 0, 'metrics': None, 'task': task.name if task else '',
                    'mode': self.mode, 'iteration': self.iterations,
                    **({'signals': {}} if include_signals else {})}
        if n == 0:
            m = None
        else:
            # load-side norms only with the ground truth of every sample (else NaN)
            whole = bool(self._have_q[:n].all())
            m = iteration_metrics(task.theta_ref[:n], task.dtheta_ref[:n], rec['theta'][:n],
                                  rec['dtheta'][:n], task.traj.q[:n] if whole else None,
                                  rec['q'][:n] if whole else None,
                                  rec['tau'][:n], self.torque_limit, self.w1, self.w2,
                                  gear_ratio=self.N, dt=self.dt)
        out = {'status': self.status, 'message': self.message, 'samples': n,
               'metrics': m, 'task': task.name, 'mode': self.mode, 'iteration': self.iterations}
        if include_signals:
            out['signals'] = {
                'time': np.arange(n) * self.dt,
                'motor_position_ref': task.theta_ref[:n],
                'motor_velocity_ref': task.dtheta_ref[:n],
                'motor_position': rec['theta'][:n], 'motor_velocity': rec['dtheta'][:n],
                'load_position_ref': task.traj.q[:n], 'load_position': rec['q'][:n],
                'torque': rec['tau'][:n], 'feedforward': task.u_ff[:n] - task.excitation[:n],
                'excitation': task.excitation[:n]}
        return out
