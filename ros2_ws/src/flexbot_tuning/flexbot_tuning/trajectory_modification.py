"""Trajectory modification of sec 5.3 (eqs 5.7-5.10): reshape the motor reference of one joint so
that the single-mass model of its load (Fig 5.2) follows the desired load-side trajectory.

The model (eq 5.8, a torque balance on J_l with the motor side held on its reference):

    J_l theta_l'' + d_j theta_l' + k_j theta_l = (d_j / N) theta_m' + (k_j / N) theta_m,

i.e. G(s) = theta_l / theta_m = (d_j s + k_j) / (N (J_l s^2 + d_j s + k_j)), DC gain 1/N,
omega_n = sqrt(k_j / J_l), zeta = d_j / (2 sqrt(k_j J_l)), one zero at s = -k_j / d_j.

Eq 5.1 as printed, (1 / (N k_j)) [1 - e^{-zeta omega_n t} (cos omega_d t + zeta omega_n / omega_d
sin omega_d t)], is not the step response of eq 5.8: it drops the damper's input term
(d_j/N) theta_m' and carries a 1/k_j that a unit motor step does not give (the steady state of
eq 5.8 is theta_m / N).  The step response of eq 5.8 is
(1/N) [1 - e^{-zeta omega_n t} (cos omega_d t - zeta omega_n / omega_d sin omega_d t)]
(:func:`step_response_closed_form`); the log decrement of eqs 5.2-5.6 holds for both (the ratio
of two peaks one period apart is e^{zeta omega_n T_d} whatever the phase).

Choices (DESIGN.md sec 8 leaves them open):

* Discretisation: zero-order hold of G (in closed form from the partial fractions of G(s)/s,
  checked against ``scipy.signal.cont2discrete`` in the tests), exact at the samples for
  a motor position held between samples.  The servo's motor moves continuously; for a smooth
  reference the ZOH model lags the continuous one by about dt/2 (at 2 kHz and the step task's
  1.25 rad/s peak load velocity: ~3e-4 rad at the peak of the move, nothing at rest).  ZOH is
  chosen over the first-order hold (exact for a piecewise-linear motor motion) because the FOH
  model has a sampling zero at z ~ -1.15, outside the unit circle, so it has no stable inverse;
  the ZOH model of this relative-degree-1 G has only the image of the continuous zero,
  z = exp(-k_j dt / d_j) ~ 0.64, and therefore a stable exact inverse.
* Inverse of eq 5.8 ("solving eq 5.8 again", sec 5.3): the exact inverse of the same ZOH model,
  run forward in time with a one-sample preview (the ZOH model has one sample of delay; the
  reference is known in advance).  Why: the modified reference then makes the discrete model's
  output equal the desired trajectory at every sample (to round-off), and it needs no
  derivatives, which delta theta_d,l (a desired trajectory minus a simulated one) does not have
  in closed form.
* Consequence, by linearity: with an exact inverse G^-1, eq 5.10 gives
  N q + G^-1 (q - G N q) = G^-1 q, the same reference as the "direct" inversion the text reports
  as worse.  :func:`direct_reference` therefore solves eq 5.8 the way the text describes it, as
  an ODE for theta_m driven by theta_l = q and the reference's own derivatives (continuous
  inverse, its first-order ODE (d_j/N) theta_m' + (k_j/N) theta_m = J_l q'' + d_j q' + k_j q
  discretised exactly for a piecewise-linear right-hand side, FOH); ``inverse='discrete'`` gives
  the exact discrete inverse, identical to eq 5.10.  The difference between the two methods is
  only that of the inverse used (see the tests for the numbers).

The rest of the robot (an extension of eq 5.8, optional): the single-mass model sees only its
own inertia J_l.  The load torque the rest of the arm puts on the joint, tau_ext = tau_l -
J_l q'' (tau_l the rigid-body load torque of the desired motion, eq 2.9: gravity, Coriolis and
centrifugal terms, the other joints' accelerations through M(q), the posture's change of
M_jj), enters the torque balance as J_l theta_l'' + d_j theta_l' + k_j theta_l = (d_j / N)
theta_m' + (k_j / N) theta_m - tau_ext.  Solved for theta_m with theta_l = q, that adds
N tau_ext / (d_j s + k_j) to the reference (:func:`deflection_reference`): in steady state the
quasi-static deflection N tau_ext / k_j (the gravity sag tau_g / k_j, which eqs 5.7-5.10 cannot
touch: G has DC gain 1/N).  Discretised exactly for a torque linear between samples (FOH).

Initial state: the model starts at rest in equilibrium with the first sample (theta_l = theta_m /
N), so every filter runs on deviations from the first sample.  All arrays are 1-D over time for
one joint; filtering is ``scipy.signal.lfilter`` (vectorised over time).  No rclpy here.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.signal import cont2discrete, lfilter, lfilter_zi

from .checks import finite, positive, signal

__all__ = ['SingleMass', 'TrajectoryModification', 'LimitReport', 'discrete_model',
           'load_response', 'motor_for_load', 'modify_reference', 'direct_reference',
           'deflection_reference', 'step_response_closed_form', 'derivatives',
           'check_reference_limits']


@dataclass(frozen=True)
class SingleMass:
    """The single-mass load model of eq 5.8 (Fig 5.2): load inertia Jl [kg m^2], reducer
    stiffness kj [N m/rad] and damping dj [N m s/rad] (load side), gear ratio N."""
    Jl: float
    kj: float
    dj: float
    N: float

    def __post_init__(self):
        for name in ('Jl', 'kj', 'dj', 'N'):
            object.__setattr__(self, name, positive(f'single-mass parameter {name}',
                                                     getattr(self, name)))

    @classmethod
    def from_two_mass(cls, tm) -> 'SingleMass':
        """From a two-mass model (flexbot_description.linearize.TwoMass: Jl, kj, dj, N)."""
        return cls(tm.Jl, tm.kj, tm.dj, tm.N)

    @classmethod
    def from_log_decrement(cls, omega_d, delta, Jl, N) -> 'SingleMass':
        """k_j and d_j from a measured damped frequency omega_d [rad/s] (eq 5.4) and log
        decrement delta = ln(x1/x2) (eq 5.3): eqs 5.5 and 5.6.

        Eq 5.5 as printed, k_j = omega_d^2 J_l sqrt((2 pi)^2 + delta^2) / (2 pi), misses a square:
        zeta = delta / r with r = sqrt((2 pi)^2 + delta^2) (eq 5.3) gives sqrt(1 - zeta^2) =
        2 pi / r, so omega_n = omega_d r / (2 pi) and k_j = J_l omega_n^2 = omega_d^2 J_l r^2 /
        (2 pi)^2, which is used here.  Eq 5.6, d_j = 2 delta sqrt(k_j J_l) / r, is 2 zeta
        sqrt(k_j J_l) and holds as printed."""
        wd, dl = positive('omega_d', omega_d), positive('delta', delta)
        Jl = positive('Jl', Jl)
        r = np.hypot(2 * np.pi, dl)
        kj = wd ** 2 * Jl * (r / (2 * np.pi)) ** 2              # eq 5.5, corrected
        dj = 2 * dl * np.sqrt(kj * Jl) / r                     # eq 5.6
        return cls(Jl, kj, dj, N)

    @property
    def omega_n(self) -> float:
        """sqrt(k_j / J_l) [rad/s]."""
        return float(np.sqrt(self.kj / self.Jl))

    @property
    def zeta(self) -> float:
        """d_j / (2 sqrt(k_j J_l))."""
        return float(self.dj / (2.0 * np.sqrt(self.kj * self.Jl)))

    @property
    def omega_d(self) -> float:
        """omega_n sqrt(1 - zeta^2) [rad/s] (NaN when overdamped)."""
        z = self.zeta
        return float(self.omega_n * np.sqrt(1 - z * z)) if z < 1 else float('nan')

    def tf(self):
        """(num, den) of G(s) = theta_l / theta_m of eq 5.8, highest power first."""
        return ([self.dj, self.kj], [self.N * self.Jl, self.N * self.dj, self.N * self.kj])


def _dt(dt) -> float:
    return positive('dt', dt)


HOLDS = ('zoh', 'foh')


def _zoh_closed_form(m: SingleMass, dt: float):
    """ZOH of G(s) = (d s + k) / (N (J s^2 + d s + k)) in closed form: G(z) = (1 - z^-1)
    Z{G(s)/s} with G(s)/s = A0/s + sum_i A_i/(s - p_i), A0 = 1/N, A_i = (d p_i + k) /
    (N J p_i (p_i - p_j)), r_i = exp(p_i dt).  None for (nearly) repeated poles (critical
    damping), where cont2discrete is used.  Why: scipy's cont2discrete costs ~0.15 ms, and
    ~10-60 ms when LAPACK's threads compete on a loaded machine (the bench's "new model"
    figure); this is a few microseconds of scalar arithmetic."""
    J, d, k, N = m.Jl, m.dj, m.kj, m.N
    disc = complex(d * d - 4.0 * J * k)
    p1 = (-d + disc ** 0.5) / (2.0 * J)
    p2 = (-d - disc ** 0.5) / (2.0 * J)
    if abs(p1 - p2) < 1e-6 * abs(p1):
        return None
    A1 = (d * p1 + k) / (N * J * p1 * (p1 - p2))
    A2 = (d * p2 + k) / (N * J * p2 * (p2 - p1))
    r1, r2 = np.exp(p1 * dt), np.exp(p2 * dt)
    a = np.array([1.0, -(r1 + r2).real, (r1 * r2).real])
    c = A1 * r2 + A2 * r1
    b = a / N + np.array([(A1 + A2).real, (-c - A1 - A2).real, c.real])
    b[0] = 0.0                         # A0 + A1 + A2 = 0: G is strictly proper (round-off)
    return b, a


def _foh_first_order(c: float, alpha: float, dt: float):
    """FOH of c / (s + alpha) in closed form: ((z - 1)^2 / (T z)) Z{H(s)/s^2} =
    c / (alpha^2 T) [(alpha T + r - 1) + (1 - r - alpha T r) z^-1] / (1 - r z^-1),
    r = exp(-alpha T)."""
    aT = alpha * dt
    r = np.exp(-aT)
    g = c / (alpha * aT)
    return np.array([g * (aT + r - 1.0), g * (1.0 - r - aT * r)]), np.array([1.0, -r])


@lru_cache(maxsize=64)
def _discrete(m: SingleMass, dt: float, hold: str):
    cf = _zoh_closed_form(m, dt) if hold == 'zoh' else None
    if cf is not None:
        b, a = cf
    else:
        num, den = m.tf()
        b, a, _ = cont2discrete((num, den), dt, method=hold)
        b = np.asarray(b, dtype=float).ravel()
        a = np.asarray(a, dtype=float).ravel()
        b[np.abs(b) < 1e-14 * np.max(np.abs(b))] = 0.0   # cont2discrete leaves ~1e-20 for b[0]
    b.flags.writeable = False
    a.flags.writeable = False
    return b, a


def discrete_model(m: SingleMass, dt, hold: str = 'zoh'):
    """Discretisation of eq 5.8 (scipy.signal.cont2discrete; cached per model, dt and hold):
    (b, a) in powers of z^-1 for ``lfilter``.  ``hold='zoh'`` (the model of this module): exact
    for a motor held between samples, b[0] = 0 (one sample of delay).  ``hold='foh'``: exact for
    a motor moving linearly between samples (the continuous motion of a servo following a
    sampled reference), used to judge the ZOH model's dt/2 lag; it has a zero near -1.15, so no
    stable inverse."""
    if hold not in HOLDS:
        raise ValueError(f'hold must be one of {list(HOLDS)}, got {hold!r}')
    return _discrete(m, _dt(dt), hold)


def load_response(m: SingleMass, theta_m, dt, rest=None, hold: str = 'zoh') -> np.ndarray:
    """theta_l,est of eq 5.8 for the motor motion ``theta_m`` (samples every dt, held between
    samples, or linear between them with ``hold='foh'``).  Before the first sample the motor
    stood at ``rest`` (default theta_m[0]) and the load at rest / N."""
    x = signal('theta_m', theta_m)
    x0 = x[0] if rest is None else finite('rest', rest)
    b, a = discrete_model(m, dt, hold)
    return lfilter(b, a, x - x0) + x0 / m.N


def motor_for_load(m: SingleMass, theta_l, dt) -> np.ndarray:
    """Eq 5.8 solved for theta_m: the exact inverse of the ZOH model, so that
    ``load_response(m, motor_for_load(m, y, dt), dt, rest=N y[0]) == y`` at every sample
    (round-off): the motor stood at N y[0] before the first sample.

    The model's one-sample delay makes theta_m[k] depend on theta_l[k+1] (a preview of one sample
    of the known reference).  The last output sample acts on no output sample of the model and
    holds the one before it (the motor stops where it is).
    ``theta_l[0]`` is the equilibrium the model starts from.  The inverse's only pole is the ZOH
    image of the zero -k_j/d_j, exp(-k_j dt/d_j) in (0, 1): always stable."""
    y = signal('theta_l', theta_l)
    b, a = discrete_model(m, dt)
    nz = np.flatnonzero(b)
    lead, bs = int(nz[0]), b[nz[0]:nz[-1] + 1]
    zeros = np.roots(bs) if bs.size > 1 else np.zeros(0)
    if np.any(np.abs(zeros) >= 1.0):             # cannot happen for eq 5.8 with ZOH; guard anyway
        raise ValueError(f'the discrete model of eq 5.8 has zeros {zeros} on or outside the unit '
                         'circle: no stable inverse')
    dev = y - y[0]
    u = np.empty_like(dev)
    u[:dev.size - lead] = lfilter(a, bs, dev[lead:])
    u[dev.size - lead:] = u[dev.size - lead - 1]
    return u + m.N * y[0]


def step_response_closed_form(m: SingleMass, t) -> np.ndarray:
    """Load response of eq 5.8 to a unit motor step at t = 0 (underdamped, zeta < 1):
    (1/N) [1 - e^{-zeta omega_n t} (cos omega_d t - (zeta omega_n / omega_d) sin omega_d t)]
    (see the module docstring for how it differs from eq 5.1 as printed); 0 for t < 0."""
    t = np.asarray(t, dtype=float)
    if m.zeta >= 1:
        raise ValueError(f'the closed form is for an underdamped joint, zeta = {m.zeta:.3g} >= 1')
    s, wd = m.zeta * m.omega_n, m.omega_d
    y = (1.0 - np.exp(-s * t) * (np.cos(wd * t) - s / wd * np.sin(wd * t))) / m.N
    return np.where(t >= 0, y, 0.0)


def derivatives(x, dt, dx=None):
    """(velocity, acceleration) of a sampled signal: second-order central differences
    (``numpy.gradient``, one-sided second order at the ends), error O(dt^2 x''').  With the
    exact velocity ``dx`` given, the acceleration is its difference instead."""
    x = signal('x', x)
    dt = _dt(dt)
    v = np.gradient(x, dt, edge_order=2) if dx is None else signal('dx', dx, x.size)
    return v, np.gradient(v, dt, edge_order=2)


@dataclass
class TrajectoryModification:
    """Everything of eqs 5.7-5.10 for one joint, sampled every ``dt`` (motor side in motor rad,
    load side in load rad):

    theta_dm (eq 5.7), theta_l_est (eq 5.8), delta_theta_dl (eq 5.9), delta_theta_dm (eq 5.8
    solved again), theta_dm_star (eq 5.10, plus ``deflection`` when a load torque of the rest of
    the robot was given) with its velocity and acceleration, and the load-side equivalent
    q_star = theta_dm_star / N (with dq_star, ddq_star) from which the servo's RNE feedforward
    follows.  ``deflection``: N tau_ext / (d_j s + k_j) [motor rad] (zeros without tau_ext)."""
    dt: float
    theta_dm: np.ndarray
    theta_l_est: np.ndarray
    delta_theta_dl: np.ndarray
    delta_theta_dm: np.ndarray
    theta_dm_star: np.ndarray
    dtheta_dm_star: np.ndarray
    ddtheta_dm_star: np.ndarray
    N: float
    deflection: np.ndarray | None = None

    @property
    def q_star(self) -> np.ndarray:
        return self.theta_dm_star / self.N

    @property
    def dq_star(self) -> np.ndarray:
        return self.dtheta_dm_star / self.N

    @property
    def ddq_star(self) -> np.ndarray:
        return self.ddtheta_dm_star / self.N


def modify_reference(m: SingleMass, q_desired, dt, dq=None, ddq=None,
                     load_torque=None) -> TrajectoryModification:
    """Eqs 5.7-5.10 for one joint's desired load trajectory ``q_desired`` [rad] (1-D, every dt).

    theta_d,m = N q (5.7); theta_l,est = eq 5.8 driven by theta_d,m; delta theta_d,l = q -
    theta_l,est (5.9); delta theta_d,m = eq 5.8 inverted on delta theta_d,l
    (:func:`motor_for_load`); theta*_d,m = theta_d,m + delta theta_d,m (5.10).  ``dq``/``ddq``,
    the reference's exact derivatives when known, make the derivatives of theta* = N dq + (d/dt)
    delta theta_d,m exact in their main part; the correction's are central differences.
    ``load_torque``: tau_ext [N m] per sample, the load torque of the rest of the robot beyond
    J_l q'' (module docstring); its :func:`deflection_reference` is added to theta*."""
    q = signal('q_desired', q_desired)
    dt = _dt(dt)
    if dq is not None:
        dq = signal('dq', dq, q.size)
    if ddq is not None:
        ddq = signal('ddq', ddq, q.size)
    theta_dm = m.N * q                                        # eq 5.7
    theta_l_est = load_response(m, theta_dm, dt)              # eq 5.8
    delta_l = q - theta_l_est                                 # eq 5.9
    delta_m = motor_for_load(m, delta_l, dt)                  # eq 5.8 solved again
    star = theta_dm + delta_m                                 # eq 5.10
    defl = np.zeros_like(star)
    if load_torque is not None:
        defl = deflection_reference(m, signal('load_torque', load_torque, q.size), dt)
        star = star + defl
    dd_v, dd_a = derivatives(delta_m + defl, dt)
    if dq is not None:
        v = m.N * dq + dd_v
        a = (m.N * ddq if ddq is not None else m.N * np.gradient(dq, dt, edge_order=2)) + dd_a
    else:
        v, a = derivatives(star, dt)
    return TrajectoryModification(dt, theta_dm, theta_l_est, delta_l, delta_m, star, v, a, m.N,
                                  defl)


def deflection_reference(m: SingleMass, load_torque, dt) -> np.ndarray:
    """N tau_ext / (d_j s + k_j) [motor rad]: the motor offset that makes the spring and damper
    of eq 5.8 carry the load torque ``tau_ext`` [N m] of the rest of the robot (module
    docstring) while the load stays on its reference; N tau_ext / k_j in steady state.  Exact
    for a torque linear between samples (FOH), starting in equilibrium with the first
    sample's torque."""
    tau = signal('load_torque', load_torque)
    b, a = _inverse_ode(m, _dt(dt))
    out, _ = lfilter(b, a, tau, zi=lfilter_zi(b, a) * tau[0])
    return out


def direct_reference(m: SingleMass, q_desired, dt, dq=None, ddq=None,
                     inverse: str = 'continuous', load_torque=None) -> np.ndarray:
    """The "direct" alternative of sec 5.3: eq 5.8 solved for theta_m with theta_l = theta_d,l.

    ``inverse='continuous'`` (default, the text's reading): the first-order ODE
    (d_j/N) theta_m' + (k_j/N) theta_m = J_l q'' + d_j q' + k_j q with the reference's exact
    derivatives ``dq``, ``ddq`` (required), solved exactly for a right-hand side linear between
    samples (FOH discretisation of 1 / ((d_j/N) s + k_j/N), starting at equilibrium).
    ``inverse='discrete'``: the exact inverse of the ZOH model (:func:`motor_for_load`), which by
    linearity equals eq 5.10's reference (module docstring).  ``load_torque``: tau_ext [N m] of
    the rest of the robot, added to the right-hand side (module docstring)."""
    q = signal('q_desired', q_desired)
    dt = _dt(dt)
    tau = None if load_torque is None else signal('load_torque', load_torque, q.size)
    if inverse == 'discrete':
        out = motor_for_load(m, q, dt)
        return out if tau is None else out + deflection_reference(m, tau, dt)
    if inverse != 'continuous':
        raise ValueError(f"inverse must be 'continuous' or 'discrete', got {inverse!r}")
    if dq is None or ddq is None:
        raise ValueError('the continuous inverse needs the reference velocity dq and '
                         'acceleration ddq')
    dq, ddq = signal('dq', dq, q.size), signal('ddq', ddq, q.size)
    rhs = m.Jl * ddq + m.dj * dq + m.kj * (q - q[0])
    if tau is not None:
        rhs = rhs + tau
    b, a = _inverse_ode(m, dt)
    # start at rest with the first right-hand side (a nonzero J_l q''(0) is then no spurious step)
    out, _ = lfilter(b, a, rhs, zi=lfilter_zi(b, a) * rhs[0])
    return out + m.N * q[0]


@lru_cache(maxsize=64)
def _inverse_ode(m: SingleMass, dt: float):
    """FOH discretisation of 1 / ((d_j/N) s + k_j/N) = (N/d_j) / (s + k_j/d_j): exact for a
    right-hand side linear between samples (closed form, :func:`_foh_first_order`)."""
    return _foh_first_order(m.N / m.dj, m.kj / m.dj, dt)


@dataclass
class LimitReport:
    """How far a motor reference leaves the joint's limits (load side, as the parameter file
    states them): excesses in rad and rad/s (0 when inside), the sample of the worst one."""
    ok: bool
    position_excess: float
    position_sample: int
    velocity_excess: float
    velocity_sample: int
    message: str


def check_reference_limits(theta_m, dtheta_m, N, position_lower, position_upper,
                           velocity_limit, dt=None) -> LimitReport:
    """Check a (modified) motor reference against load-side position limits [rad] and the
    velocity limit [rad/s] of its joint (compared as theta_m / N, dtheta_m / N); reports the
    largest excess of each, never raises for an excess (only for bad input)."""
    th = signal('theta_m', theta_m)
    dth = signal('dtheta_m', dtheta_m, th.size)
    N = positive('N', N)
    try:
        lo, hi, vl = float(position_lower), float(position_upper), float(velocity_limit)
    except (TypeError, ValueError) as exc:
        raise ValueError('limits must be numbers') from exc
    if np.isnan(lo) or np.isnan(hi) or not lo < hi:
        raise ValueError(f'position limits must satisfy lower < upper, got {lo} / {hi}')
    if not vl > 0 or np.isnan(vl):
        raise ValueError(f'velocity_limit must be > 0, got {vl}')
    q, dq = th / N, dth / N
    pe = np.maximum(np.maximum(q - hi, lo - q), 0.0)
    ve = np.maximum(np.abs(dq) - vl, 0.0)
    ip, iv = int(np.argmax(pe)), int(np.argmax(ve))
    p_x, v_x = float(pe[ip]), float(ve[iv])
    at = (lambda i: f't={i * dt:.4f} s') if dt is not None else (lambda i: f'sample {i}')
    parts = []
    if p_x > 0:
        parts.append(f'position {q[ip]:.6f} rad leaves [{lo:.6f}, {hi:.6f}] by {p_x:.6f} rad '
                     f'at {at(ip)}')
    if v_x > 0:
        parts.append(f'velocity |{dq[iv]:.6f}| rad/s exceeds {vl:.6f} by {v_x:.6f} rad/s at '
                     f'{at(iv)}')
    ok = not parts
    return LimitReport(ok, p_x, ip, v_x, iv, 'within limits' if ok else '; '.join(parts))
