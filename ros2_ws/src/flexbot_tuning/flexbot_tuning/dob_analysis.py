"""Stability analysis of the DOB tuning framework (dissertation ch. 4, sec 4.3, eqs 4.3-4.11).

The framework (Fig 4.3): a fixed controller C that stabilises the nominal plant G, the tuned
controller C_t entering only through its inverse C_t^-1, and a low-pass Q:

    C_ue*(s) = C C_t / (C_t + Q (C - C_t))                                     (eq 4.3)
    C(s)     = (Kv s^2 + (Kv Kp + Ki) s + Kp Ki) / s^2                          (eq 4.9)
    C_t(s)   = (Kvt s^2 + (Kvt Kpt + Kit) s + Kpt Kit) / s^2                    (eq 4.10)
    Q(s)     = wn^2 / (s^2 + 2 wn s + wn^2), wn = 2 pi f_Q (f_Q = 20 Hz in sec 4.4) (eq 4.11)

G is u -> dtheta_m (eq 2.7 of the nominal joint, or any fitted model, sec 4.4), so the error E*
is the motor velocity error.  Isolating C_t^-1 (Fig 4.4) leaves, from C_t^-1's output to its
input, G_EU = -C Q / (1 - Q + C G); the loop is G_EU and C_t^-1 in positive feedback.  This
module checks, as sec 4.3 does:

* C stabilises G, Q stable; eq 4.6  ||Q / (1 + G C)||_inf < 1  (then Ghat_EU of eq 4.4,
  (CG - Q)/(1 + CG - Q), and so G_EU, are stable);
* C_t^-1 stable (C_t minimum phase, limitation 1); eq 4.7  ||C_t^-1 C Q/(1 - Q + C G)||_inf < 1;
* eq 4.8 (Q = 1): ||1/(C_t G)|| < 1, a LOWER bound on C_t.  Over all frequencies it always fails
  (G -> 0), so it is read, as the text says, "within the pass band of Q": the sup is taken over
  w <= the -3 dB frequency of Q.  Informational; the guarantee rests on eq 4.7.
* G and C minimum phase (limitation 2) are reported but are not required for the verdict: they
  make W_u = -Q/(G C) of Theorem 2 stable, but the same conclusion follows without them.  With
  minimal blocks C = Nc/Dc, C_t = Nt/Dt, Q = Nq/Dq, G = Ng/Dg, the characteristic polynomial of
  Fig 4.3 is  chi = phi Nt + Nc Nq Dg Dt  with  phi = Dq (Dc Dg + Nc Ng) - Nq Dc Dg.  If C
  stabilises G and Q is stable, phi / (Dq (Dc Dg + Nc Ng)) = 1 - Q S (S = 1/(1 + G C)) has no
  encirclement of 0 when ||Q S|| < 1 (eq 4.6), so phi is Hurwitz; then chi / (phi Nt) =
  1 - C_t^-1 G_EU and eq 4.7 with Nt Hurwitz make chi Hurwitz (argument principle; the same on
  the unit circle in discrete time).  A non-minimum-phase G or C never enters.

Two evaluations (:func:`analyze_dob`):

* continuous: the blocks above;
* sampled, as the servo runs it (flexbot_control.dob.DOBController in the lockstep loop): period
  dt, the plant under a zero-order hold with ``delay_samples`` whole samples of torque delay,
  seen on the sampled motor position P_d(z) = z^-d ZOH[G(s)/s]; the servo's velocity is the
  encoders' backward difference D(z) = (z - 1)/(dt z), so e_v = D e_p exactly.  The servo
  realises a PID as  Kv e_v + (Kv Kp + Ki) e_p + Kp Ki * trapezoid(e_p)  (eq 4.9 times s, with
  s -> D on the derivative and the Tustin integrator dt/2 (z+1)/(z-1)), and the filter part of
  C_ue* by Tustin (bilinear) c2d; so the sampled blocks are that PID for C and C_t and the Tustin
  Q.  Eqs 4.6-4.7 are homogeneous (C, C_t -> C D, C_t D with G -> G/D changes nothing), so
  they are evaluated on the position form (P_d, the sampled PIDs on e_p).  The verdict covers
  eq 4.3 built from these sampled blocks; the servo realises eq 4.3 as one filter (D on Kv only,
  Tustin on the rest), which is not exactly the same rational function, so the actual sampled
  closed loop of that realisation on P_d is computed as well (``closed_loop_stable``) and the
  two realisations' largest relative difference is reported (``realisation_gap``).

H-infinity norms: python-control's ``norm(sys, 'inf')`` needs slycot, which is not installed, so
:func:`hinf_norm` takes the sup of |H| on a dense log grid (continuous: 1e-3 to 1e6 rad/s;
discrete: up to the Nyquist frequency pi/dt, which is on the grid) and refines the largest local
maxima with scipy.optimize.minimize_scalar (bounded, in log frequency).  The grid and the
refinement are hand-written because no installed library computes a norm without slycot.

No rclpy here.  Units: SI, motor side; gains Kp [1/s], Kv [N m s/rad], Ki [N m/rad].
"""
from __future__ import annotations

from dataclasses import dataclass, field
from numbers import Real

import control
import numpy as np
from scipy.optimize import minimize_scalar

SAMPLE_TIME = 0.5e-3            # the servo period [s] (2 kHz)
Q_BANDWIDTH_HZ = 20.0           # sec 4.4: wn = 40 pi
W_MIN, W_MAX = 1e-3, 1e6        # continuous frequency grid [rad/s]
GRID_POINTS = 3000
AXES = ('kp', 'kv', 'ki')

__all__ = ['AXES', 'Check', 'DOBAnalysis', 'DOBEvaluation', 'GainAxisRange', 'Interval',
           'Margin', 'Q_BANDWIDTH_HZ', 'SAMPLE_TIME', 'analyze_dob', 'condition_4_6',
           'condition_4_7', 'condition_4_8', 'equivalent_controller', 'g_eu', 'g_eu_hat',
           'gain_axis_range', 'hinf_norm', 'nominal_joint_plant', 'pid_tf', 'q_filter_tf',
           'sampled_pid_tf', 'sampled_plant', 'sampled_q_filter', 'servo_controller']


# ---- validation ---------------------------------------------------------------------------------
def _real(name, value) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (Real, np.floating,
                                                                     np.integer)):
        raise ValueError(f'{name} must be a real number, got {value!r} '
                         f'({type(value).__name__})')
    v = float(value)
    if not np.isfinite(v):
        raise ValueError(f'{name} must be finite, got {value!r}')
    return v


def _gains(name, gains, *, fixed: bool) -> tuple[float, float, float]:
    """(kp, kv, ki) of eq 4.9 (fixed=True: all > 0, a minimum-phase stabilising PID, as
    sec 4.4 asks of C) or eq 4.10 (kv > 0 so C_t^-1 is proper; kp, ki >= 0)."""
    if isinstance(gains, dict):
        try:
            gains = (gains['kp'], gains['kv'], gains['ki'])
        except KeyError as exc:
            raise ValueError(f'{name} needs keys kp, kv, ki, got {sorted(gains)}') from exc
    if isinstance(gains, (str, bytes)) or not hasattr(gains, '__len__') or len(gains) != 3:
        raise ValueError(f'{name} must be three gains (kp, kv, ki), got {gains!r}')
    kp, kv, ki = (_real(f'{name}[{k}]', g) for k, g in zip(AXES, gains))
    if fixed and min(kp, kv, ki) <= 0.0:
        raise ValueError(f'{name}: the fixed controller C (eq 4.9) needs kp, kv, ki > 0, got '
                         f'kp={kp:g}, kv={kv:g}, ki={ki:g}')
    if not fixed and (kp < 0.0 or ki < 0.0 or kv <= 0.0):
        raise ValueError(f'{name}: the tuned controller C_t (eq 4.10) needs kv > 0 (C_t^-1 '
                         f'proper) and kp, ki >= 0, got kp={kp:g}, kv={kv:g}, ki={ki:g}')
    return kp, kv, ki


def _dt(dt) -> float:
    v = _real('dt', dt)
    if v <= 0.0:
        raise ValueError(f'dt must be > 0 s, got {dt!r}')
    return v


def _q_bandwidth(f_hz, dt) -> float:
    f = _real('q_bandwidth_hz', f_hz)
    if f <= 0.0 or f > 0.25 / dt:
        raise ValueError(f'q_bandwidth_hz must be in (0, {0.25 / dt:g}] Hz (a quarter of the '
                         f'{1 / dt:g} Hz sample rate), got {f_hz!r}')
    return f


def _delay(d) -> int:
    if isinstance(d, (bool, np.bool_)) or not isinstance(d, (int, np.integer)) or d < 0:
        raise ValueError(f'delay_samples must be an integer >= 0, got {d!r}')
    return int(d)


def _polys(sys):
    num, den = control.tfdata(sys)
    return (np.trim_zeros(np.atleast_1d(np.asarray(num[0][0], float)), 'f'),
            np.trim_zeros(np.atleast_1d(np.asarray(den[0][0], float)), 'f'))


def _tf(name, sys, *, continuous=None, tf_only=False):
    """A SISO, proper python-control TransferFunction (or StateSpace unless ``tf_only``) with
    finite coefficients."""
    kinds = (control.TransferFunction,) if tf_only else (control.TransferFunction,
                                                         control.StateSpace)
    if not isinstance(sys, kinds):
        raise ValueError(f'{name} must be a python-control '
                         f'{"TransferFunction" if tf_only else "TransferFunction or StateSpace"}'
                         f', got {type(sys).__name__}')
    if sys.ninputs != 1 or sys.noutputs != 1:
        raise ValueError(f'{name} must be SISO, got {sys.noutputs}x{sys.ninputs}')
    if isinstance(sys, control.StateSpace):
        if not all(np.all(np.isfinite(m)) for m in (sys.A, sys.B, sys.C, sys.D)):
            raise ValueError(f'{name} has non-finite state-space matrices')
    else:
        num, den = _polys(sys)
        if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))) or den.size == 0:
            raise ValueError(f'{name} has non-finite coefficients or a zero denominator')
        if num.size > den.size:
            raise ValueError(f'{name} must be proper (numerator degree {num.size - 1} > '
                             f'denominator degree {den.size - 1})')
    if continuous is True and sys.isdtime(strict=True):
        raise ValueError(f'{name} must be a continuous-time transfer function, got dt={sys.dt}')
    return sys


def _same_time_base(*systems):
    dts = {0 if s.dt in (None, 0) else s.dt for s in systems}
    if len(dts) > 1:
        raise ValueError(f'all blocks must share one time base, got dt values {sorted(dts)}')
    return dts.pop()


# ---- continuous blocks ---------------------------------------------------------------------------
def pid_tf(kp, kv, ki) -> control.TransferFunction:
    """C(s) of eq 4.9 / C_t(s) of eq 4.10, (Kv s + Ki)(s + Kp)/s^2 on the velocity error, in
    minimal form: a zero gain cancels an integrator exactly (Ki = 0: Kv (s + Kp)/s; Kp = 0:
    (Kv s + Ki)/s; both: Kv), so no spurious pole-zero pair at s = 0 enters a loop."""
    kp, kv, ki = (_real(n, g) for n, g in zip(AXES, (kp, kv, ki)))
    if ki == 0.0 and kp == 0.0:
        return control.tf([kv], [1.0])
    if ki == 0.0:
        return control.tf([kv, kv * kp], [1.0, 0.0])
    if kp == 0.0:
        return control.tf([kv, ki], [1.0, 0.0])
    return control.tf([kv, kv * kp + ki, kp * ki], [1.0, 0.0, 0.0])


def q_filter_tf(bandwidth_hz=Q_BANDWIDTH_HZ, dt=SAMPLE_TIME) -> control.TransferFunction:
    """Q(s) = wn^2/(s^2 + 2 wn s + wn^2), eq 4.11, wn = 2 pi bandwidth_hz (the dissertation's
    "20 Hz bandwidth" is wn = 40 pi; |Q| = 1/2 there, -3 dB at 0.644 wn).  The bandwidth must be
    at most a quarter of the servo's sample rate 1/dt."""
    w = 2 * np.pi * _q_bandwidth(bandwidth_hz, _dt(dt))
    return control.tf([w * w], [1.0, 2.0 * w, w * w])


def equivalent_controller(c, ct, q) -> control.TransferFunction:
    """C_ue* = C C_t / (C_t + Q (C - C_t)), eq 4.3, on the polynomials (no cancellation):
    num = Nc Nt Dq, den = Nt Dc Dq + Nq (Nc Dt - Nt Dc).  Continuous or discrete (one time
    base)."""
    for n, s in (('C', c), ('C_t', ct), ('Q', q)):
        _tf(n, s)
    dt = _same_time_base(c, ct, q)
    (nc, dc), (nt, dt_), (nq, dq) = _polys(c), _polys(ct), _polys(q)
    num = np.polymul(np.polymul(nc, nt), dq)
    den = np.polyadd(np.polymul(np.polymul(nt, dc), dq),
                     np.polymul(nq, np.polysub(np.polymul(nc, dt_), np.polymul(nt, dc))))
    den = np.trim_zeros(den, 'f')
    if den.size == 0 or not np.any(den):
        raise ValueError('C_t + Q (C - C_t) is identically zero: eq 4.3 is undefined')
    return control.tf(num, den, dt)


def g_eu(g, c, q) -> control.TransferFunction:
    """G_EU = -C Q / (1 - Q + C G) (Fig 4.4: from C_t^-1's output back to its input)."""
    return -(c * q) / (1 - q + c * g)


def g_eu_hat(g, c, q) -> control.TransferFunction:
    """Ghat_EU = (C G - Q) / (1 + C G - Q), eq 4.4 (same characteristic equation as G_EU)."""
    return (c * g - q) / (1 + c * g - q)


# ---- sampled blocks (the servo) ------------------------------------------------------------------
def sampled_pid_tf(kp, kv, ki, dt=SAMPLE_TIME) -> control.TransferFunction:
    """The servo's sampled PID on the POSITION error e_p (eq 4.9 times s):
    Kv D(z) + (Kv Kp + Ki) + Kp Ki dt/2 (z + 1)/(z - 1), D(z) = (z - 1)/(dt z) the encoders'
    backward-difference velocity (e_v = D e_p), the integral by the trapezoidal rule."""
    kp, kv, ki = (_real(n, g) for n, g in zip(AXES, (kp, kv, ki)))
    dt = _dt(dt)
    b, c = kv * kp + ki, kp * ki
    if c == 0.0:
        return control.tf([kv + b * dt, -kv], [dt, 0.0], dt)
    # over the common denominator 2 dt z (z - 1)
    num = np.polyadd(np.polyadd(2 * kv * np.array([1.0, -2.0, 1.0]),
                                2 * b * dt * np.array([1.0, -1.0, 0.0])),
                     c * dt * dt * np.array([1.0, 1.0, 0.0]))
    return control.tf(num, [2 * dt, -2 * dt, 0.0], dt)


# The sampled blocks with poles near z = 1 are kept in state space: a polynomial in z with
# several roots within w dt of 1 loses most of its digits (the coefficients are rounded to 1e-16
# while the polynomial's value near z = 1 is ~(w dt)^m), so its roots and its response at low
# frequency would be wrong.  State-space c2d (expm / bilinear on matrices) keeps them.
def sampled_q_filter(bandwidth_hz=Q_BANDWIDTH_HZ, dt=SAMPLE_TIME) -> control.StateSpace:
    """Q of eq 4.11 by Tustin (bilinear), as the servo discretises the filter part of eq 4.3."""
    return control.c2d(control.ss(q_filter_tf(bandwidth_hz, dt)), _dt(dt), method='tustin')


def sampled_plant(g, dt=SAMPLE_TIME, delay_samples=0) -> control.StateSpace:
    """P_d(z) = z^-d ZOH[G(s)/s]: torque -> sampled motor position for a velocity plant G
    (u -> dtheta_m), zero-order hold, ``delay_samples`` whole samples of torque delay."""
    _tf('G', g, continuous=True, tf_only=True)
    dt, d = _dt(dt), _delay(delay_samples)
    ng, dg = _polys(g)
    pd = control.c2d(control.ss(control.tf(ng, np.polymul(dg, [1.0, 0.0]))), dt, method='zoh')
    if d:
        pd = pd * control.ss(control.tf([1.0], [1.0] + [0.0] * d, dt))
    return pd


def servo_controller(c_gains, ct_gains, bandwidth_hz=Q_BANDWIDTH_HZ,
                     dt=SAMPLE_TIME) -> control.StateSpace:
    """K_d(z): the servo's sampled DOB controller on the position error, as
    flexbot_control.dob.DOBController realises eq 4.3: with K(s) = s C_ue*(s) = a s + R(s)
    (a = the high-frequency gain of C_ue*, R proper with the pole at s = 0),
    K_d = a D(z) + Tustin[R](z); the servo's u for e_v = D e_p is a e_v + Tustin[R] e_p."""
    c = pid_tf(*_gains('c_gains', c_gains, fixed=True))
    ct = pid_tf(*_gains('ct_gains', ct_gains, fixed=False))
    dt = _dt(dt)
    cue = equivalent_controller(c, ct, q_filter_tf(bandwidth_hz, dt))
    num, den = _polys(cue)
    a = num[0] / den[0] if num.size == den.size else 0.0
    # R = s (N - a Dn)/Dn, proper; cancel the factor s exactly (Dn has the root s = 0 of C's
    # integrators as exact trailing zeros) so no hidden mode at z = 1 enters the realisation
    diff = np.concatenate([np.zeros(den.size - num.size), num]) - a * den
    diff[0] = 0.0                     # exactly, by the choice of a
    rnum = np.polymul(np.trim_zeros(diff, 'f'), [1.0, 0.0])
    while rnum.size and den.size > 1 and rnum[-1] == 0.0 and den[-1] == 0.0:
        rnum, den = rnum[:-1], den[:-1]
    r = control.c2d(control.ss(control.tf(rnum, den)), dt, method='tustin')
    return r + control.ss(control.tf([a, -a], [dt, 0.0], dt))


def nominal_joint_plant(joint, posture=None, params=None) -> control.TransferFunction:
    """G(s) = dtheta_m/u (eq 2.7) of a joint of the NOMINAL robot (flexbot_description) at a
    posture (None: the identification posture), the analysis plant when no fit is at hand."""
    from flexbot_description.linearize import two_mass_parameters, two_mass_tf
    from flexbot_description.params import load_robot_params
    params = load_robot_params() if params is None else params
    return two_mass_tf(two_mass_parameters(params, joint, posture), 'dtheta_m/u')


# ---- H-infinity norm by gridding -----------------------------------------------------------------
def _freqfun(sys):
    """w [rad/s] -> the response on the imaginary axis (continuous) or the unit circle
    (discrete, w <= pi/dt).  Continuous transfer functions by their polynomials; discrete
    systems and state space by C (x I - A)^-1 B + D, one batched numpy solve for all w (see the
    note above sampled_q_filter on polynomials in z)."""
    disc = sys.isdtime(strict=True)
    dt = float(sys.dt) if disc else 0.0
    if isinstance(sys, control.TransferFunction) and not disc:
        num, den = _polys(sys)
        return lambda w: np.polyval(num, 1j * np.asarray(w)) / np.polyval(den, 1j * np.asarray(w))
    ss = sys if isinstance(sys, control.StateSpace) else control.ss(sys)
    a, b, c, d = (np.asarray(m, float) for m in (ss.A, ss.B, ss.C, ss.D))
    n = a.shape[0]

    def fn(w):
        w = np.atleast_1d(np.asarray(w, float))
        x = np.exp(1j * w * dt) if disc else 1j * w
        if n == 0:
            return np.full(w.shape, d[0, 0], dtype=complex)
        m = x[:, None, None] * np.eye(n) - a
        sol = np.linalg.solve(m, np.broadcast_to(b, (w.size, n, 1)))
        return (c @ sol)[:, 0, 0] + d[0, 0]
    return fn


def _grid(dt):
    if dt:
        return np.geomspace(W_MIN, np.pi / dt, GRID_POINTS)
    return np.geomspace(W_MIN, W_MAX, GRID_POINTS)


def hinf_norm(fn, w_lo=W_MIN, w_hi=W_MAX, n=GRID_POINTS, refine=3) -> tuple[float, float]:
    """sup_{w_lo <= w <= w_hi} |fn(w)| and the w [rad/s] where it is attained.

    ``fn`` maps an array of frequencies [rad/s] to complex responses.  Log grid of ``n``
    points (both ends included) plus a bounded scalar refinement (scipy minimize_scalar in
    log10 w) around the ``refine`` largest local maxima; inf if the response is not finite
    somewhere on the grid (a pole on the axis)."""
    w_lo, w_hi = _real('w_lo', w_lo), _real('w_hi', w_hi)
    if not 0 < w_lo < w_hi:
        raise ValueError(f'need 0 < w_lo < w_hi, got {w_lo!r}, {w_hi!r}')
    w = np.geomspace(w_lo, w_hi, int(n))
    with np.errstate(divide='ignore', invalid='ignore'):
        mag = np.abs(fn(w))
    bad = ~np.isfinite(mag)
    if np.any(bad):
        return float('inf'), float(w[np.argmax(bad)])
    inner = np.flatnonzero((mag[1:-1] >= mag[:-2]) & (mag[1:-1] >= mag[2:])) + 1
    cand = np.concatenate([inner, [0, w.size - 1]])
    cand = cand[np.argsort(mag[cand])[::-1][:max(int(refine), 1)]]
    best, w_best = float(mag[cand[0]]), float(w[cand[0]])
    lw = np.log10(w)
    for k in cand:
        lo, hi = lw[max(k - 1, 0)], lw[min(k + 1, w.size - 1)]
        res = minimize_scalar(lambda x: -abs(fn(np.array([10.0 ** x]))[0]), bounds=(lo, hi),
                              method='bounded', options={'xatol': 1e-9})
        if np.isfinite(res.fun) and -res.fun > best:
            best, w_best = float(-res.fun), float(10.0 ** res.x)
    return best, w_best


# ---- results -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Margin:
    """One small-gain condition: the H-infinity norm, where it peaks, and its distance from 1."""
    name: str
    norm: float
    peak_hz: float
    required: bool = True

    @property
    def ok(self) -> bool:
        return bool(self.norm < 1.0)

    @property
    def margin(self) -> float:
        """1 - norm: > 0 when the condition holds (how far from 1)."""
        return 1.0 - self.norm

    @property
    def sentence(self) -> str:
        rel = '<' if self.ok else '>='
        return (f'{self.name} = {self.norm:.4g} at {self.peak_hz:.4g} Hz {rel} 1 '
                f'(margin {self.margin:+.3g})')


@dataclass(frozen=True)
class Check:
    """A structural condition of sec 4.3 (limitations 1-3) with the sentence saying why."""
    name: str
    ok: bool
    sentence: str
    required: bool = True


def _margin(name, fn, dt, w_hi=None, required=True) -> Margin:
    w_top = (np.pi / dt if dt else W_MAX) if w_hi is None else w_hi
    norm, wp = hinf_norm(fn, W_MIN, w_top)
    return Margin(name, norm, wp / (2 * np.pi), required)


def condition_4_6(g, c, q) -> Margin:
    """Eq 4.6: ||Q / (1 + G C)||_inf (continuous: w up to 1e6 rad/s; discrete: up to
    Nyquist).  Any consistent SISO blocks (velocity form, or position form in discrete time)."""
    for n, s in (('G', g), ('C', c), ('Q', q)):
        _tf(n, s)
    dt = _same_time_base(g, c, q)
    gf, cf, qf = _freqfun(g), _freqfun(c), _freqfun(q)
    return _margin('eq 4.6 ||Q/(1+GC)||_inf', lambda w: qf(w) / (1 + gf(w) * cf(w)), dt)


def condition_4_7(g, c, ct, q) -> Margin:
    """Eq 4.7: ||C_t^-1 C Q / (1 - Q + C G)||_inf = ||C_t^-1 G_EU||_inf (Fig 4.4)."""
    for n, s in (('G', g), ('C', c), ('C_t', ct), ('Q', q)):
        _tf(n, s)
    dt = _same_time_base(g, c, ct, q)
    gf, cf, tf_, qf = _freqfun(g), _freqfun(c), _freqfun(ct), _freqfun(q)
    return _margin('eq 4.7 ||C_t^-1 C Q/(1-Q+CG)||_inf',
                   lambda w: cf(w) * qf(w) / (tf_(w) * (1 - qf(w) + cf(w) * gf(w))), dt)


def _passband(q, dt):
    """Largest w of the low-frequency band where |Q| >= 1/sqrt(2) (the -3 dB pass band)."""
    w = _grid(dt)
    mag = np.abs(_freqfun(q)(w))
    out = np.flatnonzero(mag < 1 / np.sqrt(2))
    if out.size == 0:
        return float(w[-1])
    if out[0] == 0:
        raise ValueError('Q has no pass band (|Q| < 1/sqrt(2) already at the lowest frequency)')
    return float(w[out[0] - 1])


def condition_4_8(g, ct, q) -> Margin:
    """Eq 4.8 read as a lower bound (Q = 1 in its pass band): sup |1/(C_t G)| over
    w <= the -3 dB frequency of Q.  Informational (``required=False``): eq 4.7 decides."""
    for n, s in (('G', g), ('C_t', ct), ('Q', q)):
        _tf(n, s)
    dt = _same_time_base(g, ct, q)
    gf, tf_ = _freqfun(g), _freqfun(ct)
    return _margin('eq 4.8 sup_{|Q|>=-3dB} |1/(C_t G)|', lambda w: 1 / (tf_(w) * gf(w)), dt,
                   w_hi=_passband(q, dt), required=False)


def _stable_roots(roots, dt, tol=1e-9):
    roots = np.atleast_1d(roots)
    if roots.size == 0:
        return True, None
    if dt:
        k = int(np.argmax(np.abs(roots)))
        return bool(np.abs(roots[k]) < 1 - tol), roots[k]
    k = int(np.argmax(roots.real))
    return bool(roots[k].real < -tol), roots[k]


def _fmt_root(r, dt):
    if r is None:
        return 'none'
    if dt:
        return f'z = {r.real:.6g}{r.imag:+.3g}j (|z| = {abs(r):.6f})'
    return f's = {r.real:.4g}{r.imag:+.4g}j'


def _root_check(name, roots, dt, what, required=True) -> Check:
    ok, worst = _stable_roots(roots, dt)
    side = 'inside the unit circle' if dt else 'in the open left half plane'
    if ok:
        return Check(name, True, f'{name}: every {what} {side}', required)
    return Check(name, False, f'{name} fails: {what} at {_fmt_root(worst, dt)} not {side}',
                 required)


def _zeros(sys):
    return np.atleast_1d(sys.zeros()) if not _is_static(sys) else np.zeros(0)


def _poles(sys):
    return np.atleast_1d(sys.poles()) if not _is_static(sys) else np.zeros(0)


def _is_static(sys):
    if isinstance(sys, control.StateSpace):
        return sys.nstates == 0
    num, den = _polys(sys)
    return num.size <= 1 and den.size <= 1


def _ss(sys):
    return sys if isinstance(sys, control.StateSpace) else control.ss(sys)


def _loop_poles(plant, ctrl):
    """Poles of the loop u = -ctrl y, y = plant u: eigenvalues of the interconnected state
    matrix of the two realisations (every mode of both blocks kept; better conditioned than the
    roots of the characteristic polynomial)."""
    loop = control.feedback(_ss(plant), _ss(ctrl))
    return np.linalg.eigvals(loop.A) if loop.nstates else np.zeros(0)


@dataclass(frozen=True)
class DOBEvaluation:
    """The analysis in one time base.  ``guaranteed`` when every required check and margin
    holds; ``failed`` is the first that does not (a sentence) or None.  ``closed_loop_stable``
    is the actual nominal loop's verdict (continuous: eq 4.3 on G; sampled: the servo's
    realisation :func:`servo_controller` on :func:`sampled_plant`), with its worst pole."""
    domain: str
    checks: tuple
    margins: dict
    closed_loop_stable: bool
    worst_pole: complex
    integrands: dict = field(repr=False, compare=False, default_factory=dict)

    @property
    def guaranteed(self) -> bool:
        return self.failed is None

    @property
    def failed(self):
        order = [self._check('C stabilises G'), self._check('Q stable'),
                 self.margins['eq 4.6'], self._check('C_t^-1 stable'), self.margins['eq 4.7']]
        for item in order:
            if not item.ok:
                return item.sentence
        return None

    def _check(self, name):
        return next(c for c in self.checks if c.name == name)

    def summary(self) -> str:
        head = (f'{self.domain}: {"guaranteed stable" if self.guaranteed else "NOT guaranteed"}'
                f'{"" if self.guaranteed else " (" + self.failed + ")"}; nominal loop '
                f'{"stable" if self.closed_loop_stable else "UNSTABLE"}')
        lines = [head] + ['  ' + m.sentence for m in self.margins.values()]
        lines += ['  ' + c.sentence + ('' if c.required else ' [not required]')
                  for c in self.checks]
        return '\n'.join(lines)


@dataclass(frozen=True)
class DOBAnalysis:
    """:func:`analyze_dob`'s result: both evaluations and where they differ.  ``guaranteed``
    is True only when both the continuous and the sampled analysis guarantee stability."""
    continuous: DOBEvaluation
    sampled: DOBEvaluation
    differences: tuple
    realisation_gap: float
    c_gains: tuple
    ct_gains: tuple
    q_bandwidth_hz: float
    dt: float
    delay_samples: int

    @property
    def guaranteed(self) -> bool:
        return self.continuous.guaranteed and self.sampled.guaranteed

    @property
    def failed(self):
        """The first failing condition (continuous first) as a sentence, or None."""
        for ev in (self.continuous, self.sampled):
            if not ev.guaranteed:
                return f'{ev.domain}: {ev.failed}'
        return None

    def summary(self) -> str:
        return '\n'.join([f'DOB framework C={self.c_gains} C_t={self.ct_gains} '
                          f'Q {self.q_bandwidth_hz:g} Hz, dt={self.dt:g} s, delay '
                          f'{self.delay_samples}: '
                          f'{"GUARANTEED STABLE" if self.guaranteed else "not guaranteed"}',
                          self.continuous.summary(), self.sampled.summary(),
                          'differences:'] + ['  ' + d for d in self.differences])


# ---- the analysis -------------------------------------------------------------------------------
def _evaluate(domain, g, c, ct, q, actual_loop, dt) -> DOBEvaluation:
    """Checks and margins of sec 4.3 for consistent blocks (velocity or position form);
    actual_loop = (plant, controller) of the nominal loop as it runs."""
    checks = (
        _root_check('C stabilises G', _loop_poles(g, c), dt, 'closed-loop pole of G with C'),
        _root_check('Q stable', _poles(q), dt, 'pole of Q'),
        _root_check('C_t^-1 stable', _zeros(ct), dt, 'zero of C_t (pole of C_t^-1)'),
        _root_check('G minimum phase', _zeros(g), dt, 'zero of G', required=False),
        _root_check('C minimum phase', _zeros(c), dt, 'zero of C', required=False),
    )
    margins = {'eq 4.6': condition_4_6(g, c, q), 'eq 4.7': condition_4_7(g, c, ct, q),
               'eq 4.8': condition_4_8(g, ct, q)}
    ok, worst = _stable_roots(_loop_poles(*actual_loop), dt)
    gf, cf, tf_, qf = _freqfun(g), _freqfun(c), _freqfun(ct), _freqfun(q)
    integrands = {'eq 4.6': lambda w: qf(w) / (1 + gf(w) * cf(w)),
                  'eq 4.7': lambda w: cf(w) * qf(w) / (tf_(w) * (1 - qf(w) + cf(w) * gf(w)))}
    return DOBEvaluation(domain, checks, margins, ok, worst, integrands)


def _first_divergence_hz(fc, fd, dt, rel=0.05):
    w = _grid(dt)
    a, b = fc(w), fd(w)
    with np.errstate(divide='ignore', invalid='ignore'):
        d = np.abs(b - a) / np.maximum(np.abs(a), 1e-300)
    k = np.flatnonzero(d > rel)
    return None if k.size == 0 else float(w[k[0]] / (2 * np.pi))


def analyze_dob(g, c_gains, ct_gains, q_bandwidth_hz=Q_BANDWIDTH_HZ, dt=SAMPLE_TIME,
                delay_samples=0) -> DOBAnalysis:
    """Is the DOB framework (Fig 4.3, eq 4.3) guaranteed stable on the nominal plant ``g``?

    g: continuous python-control TransferFunction u -> dtheta_m (eq 2.7, or a fit of
    identification data, sec 4.4); c_gains, ct_gains: (kp, kv, ki) of eqs 4.9 / 4.10 (or dicts);
    q_bandwidth_hz: f_Q of eq 4.11 (wn = 2 pi f_Q), 0 < f_Q <= 1/(4 dt); dt: servo period;
    delay_samples: whole samples of torque delay in the sampled loop.  Evaluates the checks and
    margins of sec 4.3 in continuous time and on the sampled blocks of the servo (see the module
    docstring), and says where the two differ.  ValueError on bad input."""
    _tf('G', g, continuous=True)
    dt = _dt(dt)
    fq = _q_bandwidth(q_bandwidth_hz, dt)
    d = _delay(delay_samples)
    cg = _gains('c_gains', c_gains, fixed=True)
    tg = _gains('ct_gains', ct_gains, fixed=False)
    c, ct, q = pid_tf(*cg), pid_tf(*tg), q_filter_tf(fq, dt)
    cont = _evaluate('continuous', g, c, ct, q, (g, equivalent_controller(c, ct, q)), 0)
    pd = sampled_plant(g, dt, d)
    cd, ctd, qd = sampled_pid_tf(*cg, dt), sampled_pid_tf(*tg, dt), sampled_q_filter(fq, dt)
    kd = servo_controller(cg, tg, fq, dt)
    samp = _evaluate(f'sampled (dt={dt:g} s, delay {d})', pd, cd, ctd, qd, (pd, kd), dt)
    # the servo's realisation vs eq 4.3 of the sampled blocks, up to Nyquist
    w = _grid(dt)
    fc, ft, fqd = _freqfun(cd)(w), _freqfun(ctd)(w), _freqfun(qd)(w)
    struct = fc * ft / (ft + fqd * (fc - ft))                # eq 4.3, pointwise
    rel_gap = np.abs(_freqfun(kd)(w) - struct) / np.abs(struct)
    k_gap = int(np.argmax(rel_gap))
    gap, gap_hz = float(rel_gap[k_gap]), float(w[k_gap] / (2 * np.pi))
    diffs = []
    for key in ('eq 4.6', 'eq 4.7', 'eq 4.8'):
        mc, md = cont.margins[key], samp.margins[key]
        rel = (md.norm - mc.norm) / mc.norm if mc.norm > 0 else np.inf
        line = (f'{key}: continuous {mc.norm:.4g} at {mc.peak_hz:.4g} Hz, sampled {md.norm:.4g} '
                f'at {md.peak_hz:.4g} Hz ({rel:+.1%})')
        if key in cont.integrands:
            # the sampled integrand is the continuous one times a factor 1 + O(w dt); in the
            # position form the G/s and s C scalings cancel, so they compare directly
            fdiv = _first_divergence_hz(cont.integrands[key], samp.integrands[key], dt)
            line += ('; integrands within 5 % up to Nyquist' if fdiv is None else
                     f'; integrands differ by more than 5 % from {fdiv:.3g} Hz')
        if mc.ok != md.ok:
            line += f'; HOLDS ONLY {"continuous" if mc.ok else "sampled"}'
        diffs.append(line)
    for ch_c, ch_d in zip(cont.checks, samp.checks):
        if ch_c.ok != ch_d.ok:
            diffs.append(f'{ch_c.name}: continuous {"ok" if ch_c.ok else "fails"}, sampled '
                         f'{"ok" if ch_d.ok else "fails"} ({(ch_d if ch_c.ok else ch_c).sentence})')
    if cont.closed_loop_stable != samp.closed_loop_stable:
        word = {True: 'stable', False: 'unstable'}
        diffs.append(f'nominal loop: continuous {word[cont.closed_loop_stable]}, sampled '
                     f'{word[samp.closed_loop_stable]} (worst {_fmt_root(samp.worst_pole, dt)})')
    diffs.append(f'servo realisation of eq 4.3 vs eq 4.3 of the sampled blocks: largest relative '
                 f'difference {gap:.3g} at {gap_hz:.4g} Hz')
    return DOBAnalysis(cont, samp, tuple(diffs), gap, cg, tg, fq, dt, d)


# ---- stable range along one gain axis (Table 4.1) ------------------------------------------------
@dataclass(frozen=True)
class Interval:
    """A closed range of one gain; ``*_at_scan_edge`` when it reaches the end of the scan (the
    true range may extend further)."""
    lo: float
    hi: float
    lo_at_scan_edge: bool
    hi_at_scan_edge: bool

    def __str__(self):
        lo = f'<={self.lo:.4g}' if self.lo_at_scan_edge and self.lo > 0 else f'{self.lo:.4g}'
        hi = f'>={self.hi:.4g}' if self.hi_at_scan_edge else f'{self.hi:.4g}'
        return f'{lo} - {hi}'


@dataclass(frozen=True)
class GainAxisRange:
    """Guaranteed (eqs 4.6-4.7) and actually stable (nominal loop) gains along one axis of C_t,
    the others at C's values; continuous and sampled."""
    axis: str
    values: np.ndarray
    guaranteed: dict          # domain -> bool array over values
    stable: dict
    intervals: dict           # (kind, domain) -> tuple of Interval, kind 'guaranteed'|'stable'

    def row(self, kind='guaranteed', domain='sampled') -> str:
        iv = self.intervals[(kind, domain)]
        return ', '.join(str(i) for i in iv) if iv else 'none'


def _ct_with(cg, axis, value):
    out = list(cg)
    out[AXES.index(axis)] = float(value)
    return tuple(out)


def gain_axis_range(g, c_gains, axis, values=None, q_bandwidth_hz=Q_BANDWIDTH_HZ,
                    dt=SAMPLE_TIME, delay_samples=0, decades=3.0, points=37,
                    refine_steps=20) -> GainAxisRange:
    """The range of one C_t gain (``axis`` 'kp', 'kv' or 'ki') that the analysis guarantees,
    the other two at C's values (Table 4.1's layout), and the range where the nominal loop is
    actually stable, in continuous time and sampled.

    values: the gains to scan (default: C's value times 10^[-decades, decades] on ``points``
    log-spaced values, plus 0 for kp and ki, which C_t may have).  Interval ends between two
    scanned values are refined by ``refine_steps`` bisections (geometric; arithmetic next to 0).
    Eq 4.6 and the checks on C and Q do not depend on C_t: if they fail nothing is guaranteed."""
    cg = _gains('c_gains', c_gains, fixed=True)
    if axis not in AXES:
        raise ValueError(f'axis must be one of {list(AXES)}, got {axis!r}')
    dt = _dt(dt)
    fq = _q_bandwidth(q_bandwidth_hz, dt)
    d = _delay(delay_samples)
    _tf('G', g, continuous=True)
    base = cg[AXES.index(axis)]
    if values is None:
        values = base * np.logspace(-decades, decades, int(points))
        if axis != 'kv':
            values = np.concatenate([[0.0], values])
    try:
        values = np.array(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'values must be numbers, got {values!r}') from exc
    if values.ndim != 1 or values.size < 1 or not np.all(np.isfinite(values)):
        raise ValueError('values must be a non-empty 1-D array of finite gains')
    if np.any(np.diff(values) <= 0):
        raise ValueError('values must be strictly increasing')
    for v in values:               # validates each gain (kv > 0, kp, ki >= 0)
        _gains('C_t', _ct_with(cg, axis, v), fixed=False)

    c, q = pid_tf(*cg), q_filter_tf(fq, dt)
    pd = sampled_plant(g, dt, d)
    cd, qd = sampled_pid_tf(*cg, dt), sampled_q_filter(fq, dt)
    blocks = {'continuous': (g, c, q, 0), 'sampled': (pd, cd, qd, dt)}
    fixed_ok = {}
    for dom, (gg, cc, qq, ddt) in blocks.items():
        ok = (_stable_roots(_loop_poles(gg, cc), ddt)[0]
              and _stable_roots(_poles(qq), ddt)[0] and condition_4_6(gg, cc, qq).ok)
        fixed_ok[dom] = ok

    def guaranteed(dom, v):
        if not fixed_ok[dom]:
            return False
        gg, cc, qq, ddt = blocks[dom]
        tg = _ct_with(cg, axis, v)
        ct = pid_tf(*tg) if dom == 'continuous' else sampled_pid_tf(*tg, dt)
        if not _stable_roots(_zeros(ct), ddt)[0]:
            return False
        return condition_4_7(gg, cc, ct, qq).ok

    def stable(dom, v):
        tg = _ct_with(cg, axis, v)
        if dom == 'continuous':
            ct = pid_tf(*tg)
            return _stable_roots(_loop_poles(g, equivalent_controller(c, ct, q)), 0)[0]
        return _stable_roots(_loop_poles(pd, servo_controller(cg, tg, fq, dt)), dt)[0]

    masks = {('guaranteed', dom): np.array([guaranteed(dom, v) for v in values])
             for dom in blocks}
    masks.update({('stable', dom): np.array([stable(dom, v) for v in values]) for dom in blocks})
    preds = {'guaranteed': guaranteed, 'stable': stable}

    def edge(kind, dom, v_in, v_out):
        """Bisect between a value inside (v_in) and outside (v_out) the set."""
        f = preds[kind]
        for _ in range(int(refine_steps)):
            m = (0.5 * (v_in + v_out) if min(v_in, v_out) == 0.0 else np.sqrt(v_in * v_out))
            if f(dom, m):
                v_in = m
            else:
                v_out = m
        return float(v_in)

    intervals = {}
    for (kind, dom), mask in masks.items():
        runs = []
        k = 0
        while k < values.size:
            if not mask[k]:
                k += 1
                continue
            j = k
            while j + 1 < values.size and mask[j + 1]:
                j += 1
            lo = values[k] if k == 0 else edge(kind, dom, values[k], values[k - 1])
            hi = values[j] if j == values.size - 1 else edge(kind, dom, values[j], values[j + 1])
            runs.append(Interval(float(lo), float(hi), k == 0, j == values.size - 1))
            k = j + 1
        intervals[(kind, dom)] = tuple(runs)
    return GainAxisRange(axis, values,
                         {dom: masks[('guaranteed', dom)] for dom in blocks},
                         {dom: masks[('stable', dom)] for dom in blocks}, intervals)
