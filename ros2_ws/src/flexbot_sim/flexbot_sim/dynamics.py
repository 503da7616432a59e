"""Flexible-joint robot dynamics: eqs. 2.9-2.10 of the dissertation for six joints.

Load side (eq. 2.9), q, dq [rad, rad/s]:
    M_l(q) ddq + C(q, dq) dq + G(q) + D_l dq + F_lc sgn(dq)
        = K_j (theta/N - q - q~) + D_j (dtheta/N - dq - dq~)
Motor side (eq. 2.10), theta, dtheta [motor rad, rad/s]:
    J_m ddtheta + D_m dtheta + F_mc sgn(dtheta)
        = tau_m - N^-1 [K_j (theta/N - q - q~) + D_j (dtheta/N - dq - dq~)]
with the transmission error q~ = A sin(h theta + phi), dq~ = A h cos(h theta + phi) dtheta
(eq. 2.1; h = 8 for the RV reducers of J1-J3, 2 for the harmonic drives of J4-J6).  The
rigid-body terms M_l, C, G (and the payload) come from pinocchio: ``pinocchio.aba`` gives the
load accelerations for the load-side torque K_j(..) + D_j(..) - D_l dq - F_lc sgn(dq).

Integration: kick-drift-kick leapfrog (velocity Verlet) with ``substeps`` fixed steps per servo
sample, one force evaluation (one aba) per substep.  It is symplectic and second order: with
damping and friction off it conserves energy to O((omega h)^2) without drift, and its
oscillation frequency error is (omega h)^2/24 (0.4 % at omega h = 0.3).  Its stability limit is
omega h < 2 for an undamped mode and |lambda| h < 2 for a real (friction/damping) rate.  The
default number of substeps comes from the parameters (:func:`default_substeps`), from the
model linearised over a set of postures with no payload (the stiffest case; a payload only adds
inertia): the fastest undamped mode omega_max must satisfy omega_max h <= 0.3 (accuracy; 6.7x
inside the stability limit) and the fastest damping rate (dampers plus the Coulomb slopes
F_c/v_s) rate_max h <= 1.0 (2x inside it).  Velocity-dependent forces use the
half-step velocity (the usual explicit leapfrog treatment of damping).

Coulomb friction sgn(v) is smoothed to tanh(v / v_s) (load side) and tanh(dtheta / (N v_s))
(motor side): a discontinuous sgn makes the ODE ill posed at v = 0 (a fixed-step scheme
chatters around zero velocity and sticking needs an event-driven solver).  The tanh is C^inf and
its slope F_c / v_s is a finite damping that the step size rule above accounts for; the price is
that a joint under a steady load creeps at a speed ~ v_s * load/F_c instead of sticking.

Joint position limits are hard stops implemented as an inelastic clamp on the load side: when q
leaves [lower, upper] it is put back on the limit and its outward velocity is zeroed; each new
contact increments ``limit_hits`` and ``limit_active`` flags the joints on a stop.  Brakes hold
the motor (theta fixed, dtheta = 0, motor torque ignored); the load still swings on the reducer.
``lock_joints`` (a test facility) fixes a joint's motor and load side rigidly.  No rclpy here.
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import scipy.linalg

from flexbot_description.model import build_model, payload_inertia, validate_payload
from flexbot_description.params import RobotParams

from flexbot_sim.drive import DriveParams, window_means

N_J = 6
# integrator margins (see module docstring)
OSC_LIMIT = 0.3      # |Im lambda| h for an accurate oscillation (stability limit: 2)
RATE_LIMIT = 1.0     # |lambda| h (stability limit: 2)


def _sym(M: np.ndarray) -> np.ndarray:
    """pinocchio's crba fills the upper triangle only."""
    return np.triu(M) + np.triu(M, 1).T


def linear_matrices(params: RobotParams, friction: bool = True, damping: bool = True):
    """Stiffness K (12x12) and damping C (12x12) of the linear part of eqs. 2.9-2.10 on the
    stacked coordinates [q; theta]: generalised forces = -K [q; theta] - C [dq; dtheta] (spring
    and dampers; viscous friction D_l, D_m; with ``friction`` the linearised Coulomb slope is
    NOT included here, see :func:`coulomb_slopes`)."""
    N = params.gear_ratio
    kj = params.joint_stiffness
    dj = params.joint_damping if damping else np.zeros(N_J)
    dm = params.motor_damping if damping else np.zeros(N_J)
    dl = params.load_damping if friction else np.zeros(N_J)
    K = np.block([[np.diag(kj), np.diag(-kj / N)], [np.diag(-kj / N), np.diag(kj / N ** 2)]])
    C = np.block([[np.diag(dj + dl), np.diag(-dj / N)],
                  [np.diag(-dj / N), np.diag(dj / N ** 2 + dm)]])
    return K, C


def coulomb_slopes(params: RobotParams) -> np.ndarray:
    """d/dv of F_c tanh(v / v_s) at v = 0 for [load; motor] (12,) [N m s/rad]."""
    vs = params.coulomb_velocity
    return np.concatenate([params.load_coulomb / vs,
                           params.motor_coulomb / (params.gear_ratio * vs)])


def sample_postures(params: RobotParams, count: int = 24, seed: int = 20240501) -> list:
    """The named postures plus ``count`` deterministic pseudo-random postures inside the joint
    limits (used to bound the stiffest mode)."""
    rng = np.random.default_rng(seed)
    lo, hi = params.position_lower, params.position_upper
    out = [v.copy() for v in params.postures.values()]
    out += [lo + (hi - lo) * rng.random(N_J) for _ in range(count)]
    return out


def drive_matrices(params: RobotParams, drive: DriveParams | None = None, friction=True,
                   damping=True):
    """Stiffness K, damping C (18x18) and the motor-side masses (12,) of eqs. 2.9-2.10 with the
    drive train of flexbot_sim.drive (D.2) on the coordinates [q; theta; theta_in] (theta_in =
    the reducer input of a joint with a drive-train shaft; a dead coordinate, mass 0, for a
    rigid one): the reducer couples q with theta_in (shaft) or theta (rigid), the shaft theta
    with theta_in.  ``drive=None``: the drive of ``params`` (its ``drive`` section)."""
    drive = DriveParams.of(params) if drive is None else drive
    N = params.gear_ratio
    kj = params.joint_stiffness
    dj = params.joint_damping if damping else np.zeros(N_J)
    dm = params.motor_damping if damping else np.zeros(N_J)
    dl = params.load_damping if friction else np.zeros(N_J)
    jr, jin, ks, ds = drive.shaft_coefficients(params.motor_inertia)
    shaft = drive.has_shaft
    if not damping:
        ds = np.zeros(N_J)
    K = np.zeros((3 * N_J, 3 * N_J))
    C = np.zeros((3 * N_J, 3 * N_J))
    ii = np.arange(N_J)
    q_i, th_i, in_i = ii, ii + N_J, ii + 2 * N_J
    g_i = np.where(shaft, in_i, th_i)               # the reducer's motor-side coordinate
    for M, c in ((K, kj), (C, dj)):
        M[q_i, q_i] += c
        M[q_i, g_i] -= c / N
        M[g_i, q_i] -= c / N
        M[g_i, g_i] += c / N ** 2
    for M, c in ((K, ks), (C, ds)):
        M[th_i, th_i] += c
        M[th_i, in_i] -= c
        M[in_i, th_i] -= c
        M[in_i, in_i] += c
    C[q_i, q_i] += dl
    C[th_i, th_i] += dm
    masses = np.concatenate([jr, jin])
    return K, C, masses, g_i


def fastest_eigenvalues(params: RobotParams, postures=None, drive: bool = True
                        ) -> tuple[float, float]:
    """(omega_max, rate_max) [1/s] over ``postures`` (default :func:`sample_postures`) with no
    payload, from the model linearised at rest (gravity stiffness neglected, < 1 % of k_j):
    omega_max = the fastest undamped mode, sqrt of the largest eigenvalue of K v = w^2 M v (a
    moving joint is not damped by its Coulomb friction, so the modes must be resolved without
    it); rate_max = the largest |lambda| of the full state matrix with the dampers, viscous
    friction and the Coulomb slopes F_c / v_s at v = 0 (the stiffest damping rate).  With
    ``drive`` the drive-train shafts of flexbot_sim.drive are included (their modes are the
    fastest); the current loop (D.1) is integrated exactly and sets no limit."""
    model = build_model(params, payload_mass=0.0)
    data = model.createData()
    dp = DriveParams.of(params) if drive else DriveParams.ideal()
    K, C, masses, _ = drive_matrices(params, dp)
    C = C.copy()
    C[np.arange(12), np.arange(12)] += coulomb_slopes(params)
    live = np.concatenate([np.ones(2 * N_J, bool), dp.has_shaft])    # drop dead theta_in
    K, C = K[np.ix_(live, live)], C[np.ix_(live, live)]
    n = int(live.sum())
    w_osc = w_rate = 0.0
    for q in (sample_postures(params) if postures is None else postures):
        M = np.zeros((3 * N_J, 3 * N_J))
        M[:N_J, :N_J] = _sym(pin.crba(model, data, np.asarray(q, float)))
        M[N_J:, N_J:] = np.diag(masses)
        M = M[np.ix_(live, live)]
        w2 = scipy.linalg.eigh(K, M, eigvals_only=True)
        w_osc = max(w_osc, float(np.sqrt(max(w2.max(), 0.0))))
        Minv = np.linalg.inv(M)
        A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ C]])
        w_rate = max(w_rate, float(np.abs(np.linalg.eigvals(A)).max()))
    return w_osc, w_rate


def default_substeps(params: RobotParams, dt: float = 5e-4, eigenvalues=None,
                     drive: bool = True) -> int:
    """Smallest number of leapfrog substeps per servo sample ``dt`` meeting the margins of the
    module docstring: omega_max h <= 0.3 and rate_max h <= 1.0 with h = dt / substeps
    (``eigenvalues``: a precomputed :func:`fastest_eigenvalues` result; ``drive``: with the
    drive-train modes of flexbot_sim.drive)."""
    w_osc, w_rate = (fastest_eigenvalues(params, drive=drive) if eigenvalues is None
                     else eigenvalues)
    return max(1, math.ceil(w_osc * dt / OSC_LIMIT - 1e-12),
               math.ceil(w_rate * dt / RATE_LIMIT - 1e-12))


class FlexibleJointRobot:
    """Six flexible joints, eqs. 2.9-2.10, integrated one servo sample at a time.

    ``FlexibleJointRobot(params, substeps=None, dt=5e-4, payload_mass=None, payload_com=None,
    q0=None, drive=True)``: ``params`` from :func:`flexbot_sim.truth.load_truth_params`;
    ``substeps`` per servo sample (default :func:`default_substeps` for the nominal sample
    ``dt``); payload (default: the file's) on tool0; the robot starts in static equilibrium at
    ``q0`` (default: the 'home' posture), brakes off, nothing locked, friction/damping/TE on;
    ``drive``: the drive of flexbot_sim.drive (current loop, transport delay, drive-train
    shafts) from the file's ``drive`` section, False = the plant of eqs. 2.9-2.10 alone (torque
    = command over the sample, rigid shafts; also the substeps are then chosen without the
    shaft modes: the path before the drive existed, kept for comparisons).

    Attributes (numpy arrays of shape (6,), views of the state: read them, do not assign into
    them; use :meth:`reset`):
      q, dq          load-side joint positions [rad] and velocities [rad/s]
      theta, dtheta  motor (rotor, encoder) positions [motor rad] and velocities [motor rad/s]
      theta_in, dtheta_in  reducer-input positions/velocities of joints with a drive-train
                     shaft (equal to nothing meaningful on rigid joints) [motor rad, rad/s]
      ddq, ddtheta   accelerations of the last force evaluation (end of the last substep)
      tau_applied    motor torque command applied in the last step (after the torque limit;
                     0 on a braked or locked joint) [N m]
      tau_motor      electromagnetic torque at the end of the last step (the command through
                     the current loop and transport delay of (D.1); = tau_applied without the
                     drive) [N m]
      brakes         bool (6,), True = brake holds that motor (see :meth:`set_brakes`)
      locked         bool (6,), joints locked rigid by :meth:`lock_joints`
      limit_hits     int (6,), number of hard-stop contacts since reset
      limit_active   bool (6,), joint currently on its hard stop
      saturation_count int (6,), samples in which the command exceeded the torque limit
      time           simulated time [s];  substeps, model (pinocchio.Model), data
      friction, damping, transmission_error, drive   switches (see :meth:`set_switches`)
    Main call: :meth:`step` (tau_motor, dt) advances one servo sample.
    """

    def __init__(self, params: RobotParams, substeps: int | None = None, dt: float = 5e-4,
                 payload_mass: float | None = None, payload_com=None, q0=None,
                 drive: bool = True):
        self.params = params
        if not (isinstance(dt, (int, float, np.floating)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f'dt must be finite and > 0, got {dt!r}')
        if not isinstance(drive, (bool, np.bool_)):
            raise ValueError(f'drive must be a bool, got {drive!r}')
        self.drive_params = DriveParams.of(params)
        w_osc, w_rate = fastest_eigenvalues(params, drive=bool(drive))
        if substeps is None:
            substeps = default_substeps(params, dt, (w_osc, w_rate))
        if (isinstance(substeps, (bool, np.bool_))
                or not isinstance(substeps, (int, float, np.integer, np.floating))
                or int(substeps) != substeps or substeps < 1):
            raise ValueError(f'substeps must be an integer >= 1, got {substeps!r}')
        self.substeps = int(substeps)
        self.dt_nominal = float(dt)
        self.omega_max = w_osc           # fastest undamped mode [rad/s] (no payload)
        self.rate_max = w_rate           # fastest damped |eigenvalue| [1/s]
        # largest substep inside the method's stability limit (2) with 25 % margin
        self.h_max = 1.5 / max(w_osc, w_rate, 1e-9)

        self.model = build_model(params, payload_mass=0.0)
        self.data = self.model.createData()
        self._jid6 = self.model.getJointId('joint_6')
        self._inertia6_bare = self.model.inertias[self._jid6].copy()
        self.payload_mass = 0.0
        self.payload_com = np.zeros(3)

        p = params
        self._N = p.gear_ratio.copy()
        self._invN = 1.0 / p.gear_ratio
        self._kj = p.joint_stiffness.copy()
        self._lo = p.position_lower.copy()
        self._hi = p.position_upper.copy()
        self._tau_lim = p.torque_limit.copy()
        self._neg_tau_lim = -p.torque_limit

        # One contiguous vector z = [q, theta, theta_in, dq, dtheta, dtheta_in | u |
        # tanh(v/v_s) (load, rotor) | sin(h theta + phi) | cos(h theta + phi) dtheta | 1] (73).
        # All forces of eqs. 2.9-2.10 and (D.2) are linear in z, so a single 18x73
        # matrix-vector product gives them (spring, shaft, dampers, viscous friction, input,
        # Coulomb, transmission error); the arguments of the nonlinear parts, v / v_s and
        # h theta + phi (the constant 1 carries phi), are linear in z too: one 24x73 product.
        # The hot path is a handful of ufuncs and two dots per force evaluation.
        # theta_in is the reducer input behind a drive-train shaft; on a rigid joint it is a
        # dead coordinate (no force, zero inverse mass) and the reducer acts on theta.
        self._z = np.zeros(12 * N_J + 1)
        z = self._z
        z[72] = 1.0
        self._x = z[:18]
        self._v = z[18:36]
        self.q = z[0:6]
        self.theta = z[6:12]
        self.theta_in = z[12:18]
        self.dq = z[18:24]
        self.dtheta = z[24:30]
        self.dtheta_in = z[30:36]
        self._vlm = z[18:30]              # [dq, dtheta] (Coulomb)
        self._u = z[36:42]                # motor torque of the current force evaluation
        self._tanh = z[42:54]
        self._te2 = z[54:66].reshape(2, N_J)
        self._te = z[54:66]
        self._te_c = self._te2[1]
        self._arg = np.zeros(4 * N_J)     # [v / v_s (12) | h theta + phi, h theta + phi + pi/2]
        self._arg_v = self._arg[:2 * N_J]
        self._arg_te = self._arg[2 * N_J:]
        self._a = np.zeros(3 * N_J)
        self.ddq = self._a[:N_J]
        self.ddtheta = self._a[N_J:2 * N_J]
        self.ddtheta_in = self._a[2 * N_J:]
        self._am = self._a[N_J:]          # motor-side accelerations (rotor, input)
        # work arrays
        self._F = np.zeros(3 * N_J)
        self._Fl = self._F[:N_J]
        self._Fm = self._F[N_J:]
        self._t12 = np.zeros(3 * N_J)
        self._qc = np.zeros(N_J)
        self._t6 = np.zeros(N_J)
        self._cmd_new = np.zeros(N_J)
        self._ones = np.ones(N_J)
        self._du = np.zeros(N_J)
        # the inputs of the current loop's window means (D.1), contiguous for one product
        self._drv_y = np.zeros(3 * N_J)
        self.tau_motor = self._drv_y[:N_J]          # torque state of the current loop (end of step)
        self._u_old = self._drv_y[N_J:2 * N_J]      # the command of the previous sample (delay)
        self.tau_applied = self._drv_y[2 * N_J:]    # the command of the last step (clipped, masked)
        self._h_v = np.zeros(3 * N_J)     # the substep h and h/2 as arrays: a ufunc with a
        self._hh_v = np.zeros(3 * N_J)    # Python float operand converts it on every call
        self._inv_m_eff = np.zeros(2 * N_J)   # 1/J_r, 1/J_in; 0 on held/dead coordinates
        self._inv_r = self._inv_m_eff[:N_J]
        self.drive = bool(drive)
        self._shaft = self.drive_params.has_shaft.copy()

        self.brakes = np.zeros(N_J, dtype=bool)
        self.locked = np.zeros(N_J, dtype=bool)
        self._any_locked = False
        self._free_idx = np.arange(N_J)
        self._any_held = False            # any brake or lock
        self._any_limit = False
        self.limit_hits = np.zeros(N_J, dtype=np.int64)
        self.limit_active = np.zeros(N_J, dtype=bool)
        self.saturation_count = np.zeros(N_J, dtype=np.int64)
        self.time = 0.0
        self.friction = True
        self.damping = True
        self.transmission_error = True
        self._drive_dt = -1.0             # sample time the drive coefficients are for
        self._h = self._hh = -1.0
        self._dt_cached = -1.0
        self._rebuild_coefficients()
        self._update_inv_m_eff()
        self.set_payload(p.payload.mass if payload_mass is None else payload_mass,
                         p.payload.com if payload_com is None else payload_com)
        self.reset(p.posture('home') if q0 is None else q0)

    # ------------------------------------------------------------------ configuration
    def _rebuild_coefficients(self):
        """The 18x72 force matrix W (F = W z) and the motor-side masses for the current
        switches."""
        p = self.params
        dp = self.drive_params if self.drive else DriveParams.ideal()
        K, C, masses, g_i = drive_matrices(p, dp, friction=self.friction, damping=self.damping)
        self._shaft = dp.has_shaft.copy()
        self._dp = dp
        W = np.zeros((3 * N_J, 12 * N_J + 1))
        A = np.zeros((4 * N_J, 12 * N_J + 1))              # arguments of tanh and sin
        W[:, :36] = -np.hstack([K, C])                    # springs, dampers, viscous friction
        W[N_J:2 * N_J, 36:42] = np.eye(N_J)                # + tau_m on the rotor
        self._fric_on = bool(self.friction and np.any(
            (p.load_coulomb > 0) | (p.motor_coulomb > 0)))
        if self._fric_on:                                  # - F_c tanh(v / v_s), load and rotor
            W[:2 * N_J, 42:54] = -np.diag(np.concatenate([p.load_coulomb, p.motor_coulomb]))
        self._inv_vs = 1.0 / np.concatenate([p.coulomb_velocity,
                                             p.gear_ratio * p.coulomb_velocity])
        ii12 = np.arange(2 * N_J)
        A[ii12, 18 + ii12] = self._inv_vs                  # [dq, dtheta] / v_s
        self._te_on = bool(self.transmission_error and np.any(p.te_amplitude > 0))
        if self._te_on:
            # e = k_j q~ + d_j dq~ enters as -e on the load side, +e/N on the reducer's
            # motor-side coordinate (theta, or theta_in behind a shaft)
            dj = p.joint_damping if self.damping else np.zeros(N_J)
            ks = p.joint_stiffness * p.te_amplitude                # times sin(h theta + phi)
            kc = dj * p.te_amplitude * p.te_harmonic               # times cos(..) dtheta
            ii = np.arange(N_J)
            W[ii, 54 + ii] = -ks
            W[g_i, 54 + ii] = ks / p.gear_ratio
            W[ii, 60 + ii] = -kc
            W[g_i, 60 + ii] = kc / p.gear_ratio
        ii = np.arange(N_J)
        for r, phase in ((2 * N_J, p.te_phase), (3 * N_J, p.te_phase + 0.5 * np.pi)):
            A[r + ii, N_J + ii] = p.te_harmonic                # h theta (the rotor angle)
            A[r + ii, 72] = phase                              # + phi (sin), + phi + pi/2 (cos)
        self._W = W
        self._A = A
        self._masses = masses
        self._K_shaft = (K[np.arange(N_J) + N_J, np.arange(N_J) + N_J] * self._shaft)
        self._inv_masses = np.where(masses > 0, 1.0 / np.where(masses > 0, masses, 1.0), 0.0)
        self._tanh[:] = 0.0
        self._te2[:] = 0.0
        self._drive_dt = -1.0
        self._dt_cached = -1.0
        if hasattr(self, 'brakes'):
            self._update_inv_m_eff()

    def _drive_coefficients(self, dt: float) -> None:
        """Mean torque of the current loop (D.1) over each leapfrog kick window of a sample of
        ``dt`` (flexbot_sim.drive.window_means): window 0 = the first half kick [0, h/2],
        window n = [(n - 1/2) h, (n + 1/2) h] around force evaluation n, window S = the last
        half kick [S h - h/2, S h]; plus the torque at the end of the sample."""
        S = self.substeps
        h = dt / S
        wins = [(0.0, 0.5 * h)] + [((n - 0.5) * h, min((n + 0.5) * h, dt))
                                   for n in range(1, S + 1)]
        wins[-1] = ((S - 0.5) * h, dt)
        dp = self._dp
        C = window_means(dp.current_loop_bandwidth_hz, dp.transport_delay, dt, wins)
        self._drv = np.ascontiguousarray(C)            # (S + 2, 3, 6)
        # the same as one matrix on y = [tau_m(0), u_old, u_new] (18,): means = D y, one
        # product per sample instead of a broadcast multiply and an axis reduction
        D = np.zeros(((S + 2) * N_J, 3 * N_J))
        jj = np.arange(N_J)
        for n in range(S + 2):
            for i in range(3):
                D[n * N_J + jj, i * N_J + jj] = C[n, i]
        self._drv_D = D
        self._drv_means = np.zeros((S + 2, N_J))
        self._drv_flat = self._drv_means.reshape(-1)   # a view: the product's output
        self._drv_rows = tuple(self._drv_means[n] for n in range(S + 2))
        self._drive_ideal = bool(np.all(dp.transport_delay == 0)
                                 and np.all(~np.isfinite(dp.current_loop_bandwidth_hz)))
        self._drive_dt = dt

    def set_switches(self, friction: bool | None = None, damping: bool | None = None,
                     transmission_error: bool | None = None, drive: bool | None = None) -> None:
        """Turn model parts on/off (energy tests): ``friction`` = Coulomb on both sides and the
        load-side viscous D_l; ``damping`` = reducer d_j, motor d_m and shaft d_s;
        ``transmission_error`` = q~; ``drive`` = the current loop, transport delay and
        drive-train shafts of flexbot_sim.drive (off: torque = command, shafts rigid, the input
        side follows the rotor).  The state is kept (switching the drive off puts each reducer
        input on its rotor); accelerations are re-evaluated; the substeps stay."""
        if drive is not None and not isinstance(drive, (bool, np.bool_)):
            raise ValueError(f'drive must be a bool, got {drive!r}')
        if drive is not None and not drive and self.drive:
            self.theta_in[self._shaft] = self.theta[self._shaft]
            self.dtheta_in[self._shaft] = self.dtheta[self._shaft]
        if drive is not None and drive and not self.drive:
            np.copyto(self.theta_in, self.theta)
            np.copyto(self.dtheta_in, self.dtheta)
        if drive is not None:
            self.drive = bool(drive)
            np.copyto(self.tau_motor, self.tau_applied)
        for name, val in (('friction', friction), ('damping', damping),
                          ('transmission_error', transmission_error)):
            if val is not None:
                if not isinstance(val, (bool, np.bool_)):
                    raise ValueError(f'{name} must be a bool, got {val!r}')
                setattr(self, name, bool(val))
        self._rebuild_coefficients()
        self._evaluate()

    def _update_inv_m_eff(self):
        """1/J of the rotor (0 on braked or locked joints) and of the reducer input (0 on
        locked joints and where there is no shaft)."""
        np.copyto(self._inv_m_eff, self._inv_masses)
        held = self.brakes | self.locked
        self._inv_m_eff[:N_J][held] = 0.0
        self._inv_m_eff[N_J:][self.locked] = 0.0
        self._any_held = bool(held.any())
        self._any_locked = bool(self.locked.any())

    def _mask(self, mask, name) -> np.ndarray:
        m = np.asarray(mask)
        if m.shape == () and isinstance(mask, (bool, np.bool_)):
            return np.full(N_J, bool(mask))
        if m.shape != (N_J,):
            raise ValueError(f'{name} must be a bool or 6 bools, got {mask!r}')
        if m.dtype != bool:
            if not np.all(np.isin(m, (0, 1))):
                raise ValueError(f'{name} must be a bool or 6 bools, got {mask!r}')
            m = m.astype(bool)
        return m.copy()

    def set_brakes(self, engaged) -> None:
        """Engage (True) or release (False) the motor brakes: one bool for all or 6 bools.
        An engaged brake holds theta where it is and zeroes dtheta."""
        m = self._mask(engaged, 'brakes')
        self.brakes[:] = m
        self.dtheta[m] = 0.0
        self.tau_motor[m] = 0.0           # the amplifier is off under a brake
        self._u_old[m] = 0.0
        self._update_inv_m_eff()
        self._evaluate()

    def lock_joints(self, mask) -> None:
        """Test facility: lock joints rigid (motor AND load side fixed where they are, zero
        velocity); 6 bools (True = locked) or one bool.  Unlocking frees them again."""
        m = self._mask(mask, 'lock mask')
        self.locked[:] = m
        self._free_idx = np.flatnonzero(~m)
        self.dq[m] = 0.0
        self.dtheta[m] = 0.0
        self.dtheta_in[m] = 0.0
        self.tau_motor[m] = 0.0
        self._u_old[m] = 0.0
        self._update_inv_m_eff()
        self._evaluate()

    def set_payload(self, mass: float, com) -> None:
        """Payload of ``mass`` [kg] with COM ``com`` [m] in tool0 (radius of gyration from the
        parameter file), rigidly on joint_6.  ValueError on bad input (state unchanged)."""
        m, c = validate_payload(mass, com)
        inertia = self._inertia6_bare.copy()
        if m > 0:
            inertia = inertia + payload_inertia(self.model, m, c,
                                                self.params.payload.radius_of_gyration)
        self.model.inertias[self._jid6] = inertia
        self.payload_mass = m
        self.payload_com = c.copy()
        self._evaluate()

    def configuration_key(self) -> tuple:
        """What the state reached from a reset depends on besides the reset's own arguments:
        brakes, locks, model switches, payload, substeps (a key of flexbot_sim.rest.RestCache)."""
        return (self.brakes.tobytes(), self.locked.tobytes(), self.friction, self.damping,
                self.transmission_error, self.drive, float(self.payload_mass),
                np.asarray(self.payload_com, dtype=float).tobytes(), self.substeps)

    # ------------------------------------------------------------------ state
    def _check_q(self, q, name='q_load', check_limits=True) -> np.ndarray:
        arr = np.asarray(q, dtype=float)
        if arr.shape != (N_J,):
            raise ValueError(f'{name} must have 6 values, got shape {arr.shape}')
        if not np.all(np.isfinite(arr)):
            raise ValueError(f'{name} must be finite, got {arr.tolist()}')
        if check_limits:
            bad = (arr < self._lo) | (arr > self._hi)
            if bad.any():
                names = [self.params.joint_names[i] for i in np.flatnonzero(bad)]
                raise ValueError(f'{name} outside the joint limits at {names}: {arr.tolist()}')
        return arr.copy()

    def transmission_error_of(self, theta) -> np.ndarray:
        """q~ = A sin(h theta + phi) [rad, load side] (eq. 2.1) for motor angles theta (0 when
        the transmission error is switched off)."""
        p = self.params
        if not self.transmission_error:
            return np.zeros(N_J)
        return p.te_amplitude * np.sin(p.te_harmonic * np.asarray(theta) + p.te_phase)

    def gravity_torque(self, q=None) -> np.ndarray:
        """G(q) of eq. 2.9 [N m] (pinocchio), at the current q by default."""
        qq = self.q if q is None else self._check_q(q, 'q', check_limits=False)
        return pin.computeGeneralizedGravity(self.model, self.data, qq).copy()

    def reset(self, q_load, dq=None, theta=None) -> None:
        """Place the robot at load-side posture ``q_load`` (inside the limits) with load
        velocity ``dq`` (default 0) in static equilibrium under gravity:
        theta = N (q + G(q)/k_j + q~(theta)) (fixed point; q~ is tiny), dtheta = N (dq + dq~)
        (no reducer deflection rate).  The holding motor torque is then G/N; behind a
        drive-train shaft the reducer input sits at that theta and the rotor ahead of it by the
        shaft's twist G / (N k_s).  ``theta`` (motor angles) overrides the equilibrium (e.g. an
        undeflected start theta = N q for tests; shafts untwisted).  The current loop starts
        at the holding torque (equilibrium) or at 0 (with ``theta``).
        Resets time, limit and saturation counters; keeps brakes, locks, switches and payload.
        ValueError on bad input (state unchanged)."""
        q = self._check_q(q_load)
        v = np.zeros(N_J) if dq is None else self._check_q(dq, 'dq', check_limits=False)
        th_given = None if theta is None else self._check_q(theta, 'theta', check_limits=False)
        p = self.params
        twist = np.zeros(N_J)                 # rotor ahead of the reducer input (shafts)
        hold = np.zeros(N_J)
        if th_given is not None:
            theta = th_given
        else:
            G = pin.computeGeneralizedGravity(self.model, self.data, q)
            hold = G / self._N
            if self.drive and self._shaft.any():
                _, _, ks, _ = self._dp.shaft_coefficients(p.motor_inertia)
                sh = self._shaft
                twist[sh] = hold[sh] / ks[sh]
            # the reducer's motor-side angle; the TE is a function of the rotor angle
            theta = self._N * (q + G / self._kj)
            for _ in range(50):
                new = self._N * (q + G / self._kj + self.transmission_error_of(theta + twist))
                done = np.max(np.abs(new - theta)) < 1e-13 * (1 + np.max(np.abs(new)))
                theta = new
                if done:
                    break
        theta_rotor = theta + twist
        if self.transmission_error:
            slope = p.te_amplitude * p.te_harmonic * np.cos(p.te_harmonic * theta_rotor
                                                           + p.te_phase)
            dtheta = self._N * v / (1.0 - self._N * slope)
        else:
            dtheta = self._N * v
        self.q[:] = q
        self.theta[:] = theta_rotor
        self.theta_in[:] = theta
        self.dq[:] = v
        self.dtheta[:] = dtheta
        self.dtheta_in[:] = dtheta
        self.dq[self.locked] = 0.0
        self.dtheta[self.locked | self.brakes] = 0.0
        self.dtheta_in[self.locked] = 0.0
        held = self.locked | self.brakes
        self.tau_motor[:] = np.where(held, 0.0, hold) if self.drive else 0.0
        self._u_old[:] = self.tau_motor
        self.tau_applied[:] = 0.0
        self.limit_hits[:] = 0
        self.limit_active[:] = False
        self._any_limit = False
        self.saturation_count[:] = 0
        self.time = 0.0
        np.copyto(self._u, self.tau_motor)
        self._evaluate()

    # ------------------------------------------------------------------ forces
    def _forces(self):
        """Generalised forces F = [load-side torque for aba; motor-side net torque] at the
        current state and applied torque (hot path: in place, no allocation)."""
        if self._fric_on or self._te_on:
            np.dot(self._A, self._z, out=self._arg)   # v / v_s, h theta + phi (+ pi/2)
        if self._fric_on:
            np.tanh(self._arg_v, out=self._tanh)
        if self._te_on:
            np.sin(self._arg_te, out=self._te)    # sin, then cos (= sin(.. + pi/2))
            np.multiply(self._te_c, self.dtheta, out=self._te_c)
        np.dot(self._W, self._z, out=self._F)

    def _evaluate(self):
        """Accelerations at the current state (one force evaluation)."""
        self._forces()
        if self._any_locked:
            self._locked_load_accel()
        else:
            np.copyto(self.ddq, pin.aba(self.model, self.data, self.q, self.dq, self._Fl))
        np.multiply(self._Fm, self._inv_m_eff, out=self._am)

    def _locked_load_accel(self):
        """Load accelerations with the locked joints held (ddq = 0 there):
        M_ff ddq_f = tau_f - h_f(q, dq) on the free joints (crba + nonLinearEffects)."""
        self.ddq[:] = 0.0
        idx = self._free_idx
        if idx.size == 0:
            return
        M = pin.crba(self.model, self.data, self.q)
        h = pin.nonLinearEffects(self.model, self.data, self.q, self.dq)
        if idx.size == 1:
            i = idx[0]
            self.ddq[i] = (self._Fl[i] - h[i]) / M[i, i]
        else:
            self.ddq[idx] = np.linalg.solve(_sym(M)[np.ix_(idx, idx)], self._Fl[idx] - h[idx])

    def _clamp_limits(self) -> None:
        """Inelastic hard stops (see module docstring).  :meth:`step` calls it only when its
        own clamp of q (the same two ufuncs) changed a bit of it."""
        q, qc, t = self.q, self._qc, self._t6
        np.maximum(q, self._lo, out=qc)
        np.minimum(qc, self._hi, out=qc)
        np.subtract(qc, q, out=t)
        if np.dot(t, t) != 0.0:
            low = q < self._lo
            high = q > self._hi
            hit = low | high
            self.limit_hits += hit & ~self.limit_active
            np.copyto(q, qc)
            self.dq[low & (self.dq < 0)] = 0.0
            self.dq[high & (self.dq > 0)] = 0.0
            self.limit_active |= hit
            self._any_limit = True

    def _hold_at_stops(self) -> None:
        """A joint pressed against its stop keeps zero velocity (no outward motion)."""
        act = self.limit_active
        at_hi = act & (self.q >= self._hi) & (self.dq > 0)
        at_lo = act & (self.q <= self._lo) & (self.dq < 0)
        self.dq[at_hi | at_lo] = 0.0

    def _release_limits(self) -> None:
        """A joint leaves its stop when it is off the limit value."""
        on = (self.q <= self._lo) | (self.q >= self._hi)
        self.limit_active &= on
        self._any_limit = bool(self.limit_active.any())

    # ------------------------------------------------------------------ main call
    def step(self, tau_motor, dt: float) -> None:
        """Advance one servo sample of ``dt`` [s] with motor torques ``tau_motor`` [N m]
        (6 finite values, zero-order hold over the sample; clipped to the torque limits).
        ValueError (state untouched) for a wrong size, non-finite values or a bad dt.

        Hot path (2 kHz): the force evaluations of :meth:`_evaluate` and the hard-stop test of
        :meth:`_clamp_limits` are inlined in the substep loop, every buffer is bound to a local
        once per sample, and the rare cases (a stop reached, a locked joint) leave the loop
        through the methods; the arithmetic is that of those methods, operation for
        operation."""
        try:
            tau = np.asarray(tau_motor, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f'tau_motor must be 6 numbers [N m], got {tau_motor!r}') from None
        if tau.shape != (N_J,):
            raise ValueError(f'tau_motor must have 6 values, got shape {tau.shape}')
        if dt != self._dt_cached:
            if not (isinstance(dt, (int, float, np.floating)) and math.isfinite(dt) and dt > 0):
                raise ValueError(f'dt must be finite and > 0, got {dt!r}')
            h = dt / self.substeps
            if h > self.h_max:
                raise ValueError(f'dt={dt} with {self.substeps} substeps gives a substep '
                                 f'{h:.3g} s above the stable maximum {self.h_max:.3g} s')
            self._dt_cached = dt
            self._h = h
            self._hh = 0.5 * h
            self._h_v.fill(h)
            self._hh_v.fill(0.5 * h)
        # the command of this sample: clipped to the limits (into a scratch buffer, so that a
        # non-finite command leaves the state untouched), none on braked/locked motors.  The
        # clipped command equals the command bit for bit unless a value was clipped or is
        # inf; NaN survives the clip, so the sum of the clipped values tests for it.
        c = self._cmd_new
        np.maximum(tau, self._neg_tau_lim, out=c)
        np.minimum(c, self._tau_lim, out=c)
        if c.tobytes() != tau.tobytes() or not math.isfinite(sum(c.tolist())):
            if not np.isfinite(tau).all():
                raise ValueError(f'tau_motor must be finite, got {tau.tolist()}')
            self.saturation_count += c != tau
        cmd = self.tau_applied
        cmd[:] = c
        if self._any_held:
            cmd[self.brakes | self.locked] = 0.0
        u, du = self._u, self._du
        drive = self.drive
        if drive:
            # (D.1): the mean torque over each kick window from (tau_m(0), u_old, u_new)
            if dt != self._drive_dt:
                self._drive_coefficients(dt)
            np.dot(self._drv_D, self._drv_y, out=self._drv_flat)
            rows = self._drv_rows
            u_new = rows[0]
        else:
            u_new = cmd
        # the stored rotor acceleration used the previous torque: correct it (linear in u)
        np.subtract(u_new, u, out=du)
        u[:] = u_new
        np.multiply(du, self._inv_r, out=du)
        ddtheta = self.ddtheta
        np.add(ddtheta, du, out=ddtheta)

        x, v, a, t = self._x, self._v, self._a, self._t12
        h_v, hh_v = self._h_v, self._hh_v
        multiply, add, dot = np.multiply, np.add, np.dot
        q, qc, lo, hi = self.q, self._qc, self._lo, self._hi
        z, W, F, Fl, A, arg = self._z, self._W, self._F, self._Fl, self._A, self._arg
        fric, te_on = self._fric_on, self._te_on
        nonlin = fric or te_on
        tanh_in, tanh_out = self._arg_v, self._tanh
        sin_in, sin_out = self._arg_te, self._te
        te_c, dtheta = self._te_c, self.dtheta
        Fm, inv_m, am = self._Fm, self._inv_m_eff, self._am
        aba, model, data, dq, ddq = pin.aba, self.model, self.data, self.dq, self.ddq
        locked = self._any_locked
        multiply(a, hh_v, out=t)
        add(v, t, out=v)                                  # half kick
        last = self.substeps - 1
        for k in range(self.substeps):
            multiply(v, h_v, out=t)
            add(x, t, out=x)                              # drift
            # hard stops (:meth:`_clamp_limits`): the clamp changes nothing inside the limits
            np.maximum(q, lo, out=qc)
            np.minimum(qc, hi, out=qc)
            if qc.tobytes() != q.tobytes():
                self._clamp_limits()
            if drive:
                u[:] = rows[k + 1]                        # torque over this kick window
            # force evaluation (:meth:`_forces`, :meth:`_evaluate`)
            if nonlin:
                dot(A, z, out=arg)                        # v / v_s, h theta + phi (+ pi/2)
                if fric:
                    np.tanh(tanh_in, out=tanh_out)
                if te_on:
                    np.sin(sin_in, out=sin_out)
                    multiply(te_c, dtheta, out=te_c)
            dot(W, z, out=F)
            if locked:
                self._locked_load_accel()
            else:
                ddq[:] = aba(model, data, q, dq, Fl)
            multiply(Fm, inv_m, out=am)
            multiply(a, h_v if k < last else hh_v, out=t)
            add(v, t, out=v)                              # kick (two merged halves) / last half
            if self._any_limit:
                self._hold_at_stops()
        if drive:
            self.tau_motor[:] = rows[-1]
            self._u_old[:] = cmd
        else:
            self.tau_motor[:] = cmd
        if locked:
            self.dq[self.locked] = 0.0
            self.dtheta[self.locked] = 0.0
            self.dtheta_in[self.locked] = 0.0
        if self._any_limit:
            self._release_limits()
        self.time += dt

    # ------------------------------------------------------------------ energy
    def _gear_angle(self) -> np.ndarray:
        """The reducer's motor-side angle: theta_in behind a shaft, theta on a rigid joint."""
        return np.where(self._shaft, self.theta_in, self.theta)

    def total_energy(self) -> float:
        """Kinetic energy of both sides + reducer and shaft spring energy + gravity potential
        [J]: 1/2 dq' M dq + 1/2 sum (J_r dtheta^2 + J_in dtheta_in^2)
        + 1/2 sum k_j (theta_g/N - q - q~)^2 + 1/2 sum k_s (theta - theta_in)^2 + U_g(q)
        (theta_g the reducer's motor-side angle; U_g = pinocchio's potential energy, zero at the
        base frame height)."""
        ke = self.kinetic_energy()
        pe_s = 0.5 * float(np.sum(self._kj * self.deflection() ** 2))
        tw = np.where(self._shaft, self.theta - self.theta_in, 0.0)
        pe_sh = 0.5 * float(np.sum(self._K_shaft * tw ** 2))
        pe_g = pin.computePotentialEnergy(self.model, self.data, self.q)
        return float(ke + pe_s + pe_sh + pe_g)

    def kinetic_energy(self) -> float:
        """Kinetic energy of both sides [J] (rotor and reducer input)."""
        ke = pin.computeKineticEnergy(self.model, self.data, self.q, self.dq)
        m = self._masses
        return float(ke + 0.5 * np.sum(m[:N_J] * self.dtheta ** 2)
                     + 0.5 * np.sum(m[N_J:] * self.dtheta_in ** 2))

    def deflection(self) -> np.ndarray:
        """Reducer deflection theta_g/N - q - q~ [rad, load side] (theta_g: the reducer's
        motor-side angle; the transmission error is a function of the rotor angle)."""
        return self._gear_angle() * self._invN - self.q - self.transmission_error_of(self.theta)


def measure_joint_frf(robot: FlexibleJointRobot, joint: int, q=None, f_lo: float = 1.0,
                      f_hi: float = 100.0, period: float = 2.0, settle: float = 1.0,
                      amplitude: float | None = None, seed: int = 0, dt: float = 5e-4):
    """Measure the frequency response u -> dtheta_m of one joint of the simulator with the other
    joints locked rigid (an analysis/test facility; cf. the single-joint identification of
    sec. 2.5, Fig. 2.7).

    The joint is reset to posture ``q`` (default: the robot's current q) in equilibrium and
    driven by its gravity-holding torque G_i/N_i plus a random-phase multisine (lines k/period
    in [f_lo, f_hi], rms ``amplitude``, default 1 % of the torque limit) plus a weak PD on the
    motor position (0.5 Hz) that only keeps the joint from drifting.  Because the simulation is
    noise-free, the ratio of the spectra of the APPLIED torque (all of it) and the motor
    velocity over one steady-state period is the open-loop response at each line.  The value
    is corrected for the sampling (the velocity sample at the end of the torque's ZOH interval
    leads it by half a sample: multiplied by exp(-j w dt / 2)).  The robot's locks are restored
    afterwards; its state is left where the run ended.  Returns (f [Hz], H [rad/s / N m]).
    """
    i = int(joint)
    if not 0 <= i < N_J:
        raise ValueError(f'joint index {joint} out of range 0..5')
    if not (0 < f_lo < f_hi < 0.5 / dt):
        raise ValueError('need 0 < f_lo < f_hi < Nyquist')
    n_per = int(round(period / dt))
    if abs(n_per * dt - period) > 1e-9:
        raise ValueError('period must be a whole number of samples')
    params = robot.params
    saved_locks = robot.locked.copy()
    q0 = robot.q.copy() if q is None else np.asarray(q, dtype=float)
    robot.lock_joints(np.ones(N_J, dtype=bool))
    robot.reset(q0)
    lock = np.ones(N_J, dtype=bool)
    lock[i] = False
    robot.lock_joints(lock)
    tm_J = params.motor_inertia[i] + _sym(pin.crba(robot.model, robot.data, q0))[i, i] / \
        params.gear_ratio[i] ** 2
    u_hold = robot.gravity_torque()[i] / params.gear_ratio[i]
    amp = 0.01 * params.torque_limit[i] if amplitude is None else float(amplitude)
    k = np.arange(int(np.ceil(f_lo * period)), int(np.floor(f_hi * period)) + 1)
    rng = np.random.default_rng(seed)
    phases = rng.uniform(0, 2 * np.pi, k.size)
    a_line = amp * np.sqrt(2.0 / k.size)
    n_settle = int(round(settle / dt))
    n_total = n_settle + n_per
    t = np.arange(n_total) * dt
    excitation = (a_line * np.sin(2 * np.pi * np.outer(t, k / period) + phases)).sum(axis=1)
    kv = tm_J * 2 * np.pi * 0.5
    kp = 2 * np.pi * 0.5
    theta0 = robot.theta[i]
    tau = np.zeros(N_J)
    u_log = np.empty(n_per)
    y_log = np.empty(n_per)
    for n in range(n_total):
        tau[i] = u_hold + excitation[n] - kv * (robot.dtheta[i] + kp * (robot.theta[i] - theta0))
        robot.step(tau, dt)
        if n >= n_settle:
            u_log[n - n_settle] = robot.tau_applied[i]
            y_log[n - n_settle] = robot.dtheta[i]
    robot.lock_joints(saved_locks)
    U = np.fft.rfft(u_log)[k]
    Y = np.fft.rfft(y_log)[k]
    f = k / period
    H = Y / U * np.exp(-1j * np.pi * f * dt)
    return f, H
