"""Barrier functions on the closed-loop poles of the two-mass joints (sec 3.4, eqs 3.10-3.15).

Per joint, the open loop of eq 2.12 on the two-mass model (eq 2.7 integrated: theta_m/u of
eq 2.3) is L(s) = G_dmu(s) (Kv s^2 + (Kp Kv + Ki) s + Kp Ki) / s^2, with G_dmu = beta(s)/alpha(s),
beta = J_l s^2 + d_j s + k_j, alpha = J_m J_l s^3 + J_d s^2 + J_k s + k_j d_m (eqs 2.5-2.7).
The closed-loop poles are the roots of s^2 alpha(s) + beta(s) C_num(s) (eq 3.10 asks their real
parts < 0).

* :func:`barrier_313`: eq 3.13, B = max over s = -sigma_0 + j omega of gamma / |1 + L(s)|^2,
  with the maximiser omega* and the analytic gradient w.r.t. (Kp, Kv, Ki) of eqs 3.14-3.15
  (gamma dw/dx (-2 w)/(w^T w)^2, w = [Re, Im](1 + L(s*)); the text's theta/phi/delta algebra is
  the real and imaginary parts of the complex products written here; omega* moves with the
  gains but dB/domega = 0 there, so the gradient at fixed s* is the total one).  The search:
  |1 + L|^-2 on a dense grid of omega (0 and a log grid up to 10x the largest pole/zero
  modulus, where the peaks sit near the imaginary parts of the poles) and
  scipy.optimize.minimize_scalar (bounded) on the bracket around each grid peak.  L is strictly
  proper, so 1/|1 + L|^2 -> 1 as omega -> inf: B >= gamma always, and when no finite peak rises
  above that asymptote B = gamma with gradient 0 (omega* = inf).  B is +inf
  when a closed-loop pole has Re >= -sigma_0 (the barrier's domain: the text assumes the poles
  never cross the line, and an extended-value barrier makes that checkable).
* :func:`barrier_312`: both forms of eq 3.12, B1 = -sum ln(zeta (-Re c)), B2 = sum zeta/(-Re c)
  (the text prints B2 = -sum(-zeta/Re c), which is negative and falls to -inf as Re c -> 0-; its
  stated intent, a barrier growing without bound, is the sign used here), with the gradient from
  the root sensitivity dc/dx = -(dP/dx)(c) / P'(c); optional shift sigma_0 (Re c + sigma_0).
* :func:`combined_objective`: eq 3.11, J + B, with the barrier's gradient computed apart from the
  measured cost's (sec 3.4).
* :func:`choose_barrier_parameters`: sigma_0 and gamma such that the initial barrier is
  ``ratio`` (default 0.1: "an order of magnitude less", sec 3.7) of J(x_1).
* :class:`Barrier`: all joints (the parameter vector of :mod:`flexbot_tuning.esc`), value and
  gradient for the seeker, the continuous pole check (left of -sigma_0) and the sampled check of
  the servo (linearize.stability_report with dt = 0.5 ms, backward-difference velocity, no extra
  delay), used by :mod:`flexbot_tuning.stepsize` as a hard constraint.

The models are the controller's (nominal or identified) two-mass joints, never the plant's
truth.  No rclpy here.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
from flexbot_description.linearize import TwoMass, motor_state_space, stability_report
from scipy import linalg, optimize

from .checks import positive

SERVO_DT = 5e-4            # the servo's sample time [s] (2 kHz)


def as_two_mass(tm) -> TwoMass:
    """A :class:`flexbot_description.linearize.TwoMass` from anything with Jm, Jl, N, kj, dj, dm
    (e.g. flexbot_sim's copy of the class)."""
    if isinstance(tm, TwoMass):
        return tm
    try:
        return TwoMass(tm.Jm, tm.Jl, tm.N, tm.kj, tm.dj, tm.dm)
    except AttributeError as exc:
        raise ValueError(f'a joint model needs Jm, Jl, N, kj, dj, dm; got {tm!r}') from exc


def _gains(gains) -> np.ndarray:
    try:
        g = np.array(gains, dtype=float).ravel()
    except (TypeError, ValueError) as exc:
        raise ValueError(f'gains must be (Kp, Kv, Ki) numbers, got {gains!r}') from exc
    if g.shape != (3,):
        raise ValueError(f'gains must be (Kp, Kv, Ki), got {np.shape(gains)}')
    if not np.all(np.isfinite(g)) or np.any(g < 0):
        raise ValueError(f'gains must be finite and >= 0, got Kp={g[0]}, Kv={g[1]}, Ki={g[2]}')
    return g


def _positive(x, name) -> float:
    """checks.positive with this module's argument order (value first)."""
    return positive(name, x)


def plant_polynomials(tm) -> tuple[np.ndarray, np.ndarray]:
    """(beta, alpha), highest power first, of G_dmu = dtheta_m/u (eq 2.7, eqs 2.5-2.6)."""
    tm = as_two_mass(tm)
    N2 = tm.N ** 2
    jd = tm.Jm * tm.dj + tm.Jl * (tm.dj / N2 + tm.dm)
    jk = tm.Jm * tm.kj + tm.Jl * tm.kj / N2 + tm.dj * tm.dm
    return (np.array([tm.Jl, tm.dj, tm.kj]),
            np.array([tm.Jm * tm.Jl, jd, jk, tm.kj * tm.dm]))


def controller_numerator(gains) -> np.ndarray:
    """Kv s^2 + (Kp Kv + Ki) s + Kp Ki, the numerator of C(s) of eq 2.12."""
    kp, kv, ki = _gains(gains)
    return np.array([kv, kp * kv + ki, kp * ki])


def characteristic_polynomial(tm, gains) -> np.ndarray:
    """s^2 alpha(s) + beta(s) C_num(s): its roots are the closed-loop poles (eq 3.10)."""
    beta, alpha = plant_polynomials(tm)
    return _characteristic(beta, alpha, controller_numerator(gains))


def _characteristic(beta, alpha, cnum, alpha_s2=None) -> np.ndarray:
    """s^2 alpha(s) + beta(s) cnum(s); ``alpha_s2``: np.polymul(alpha, [1, 0, 0]) if known.
    np.polymul is np.convolve of the polynomials stripped of leading zeros, so without such
    zeros the convolution is the same array (the Barrier's per-point path)."""
    if alpha_s2 is None:
        alpha_s2 = np.polymul(alpha, [1.0, 0.0, 0.0])
    if beta[0] != 0 and cnum[0] != 0:
        return np.polyadd(alpha_s2, np.convolve(beta, cnum))
    return np.polyadd(alpha_s2, np.polymul(beta, cnum))


def closed_loop_poles(tm, gains) -> np.ndarray:
    """Closed-loop poles of the continuous loop (roots of :func:`characteristic_polynomial`)."""
    return np.roots(characteristic_polynomial(tm, gains))


def open_loop(tm, gains, s) -> np.ndarray:
    """L(s) = G_dmu(s) C_num(s) / s^2 at complex ``s`` (vectorised)."""
    beta, alpha = plant_polynomials(tm)
    s = np.asarray(s, dtype=complex)
    return _open_loop(beta, alpha, controller_numerator(gains), s)


def _open_loop(beta, alpha, cnum, s):
    """L(s) of :func:`open_loop` from the polynomials, s a complex array (or 0-d array)."""
    return _polyval(beta, s) / _polyval(alpha, s) * _polyval(cnum, s) / s ** 2


_ZERO = np.zeros((), dtype=complex)


def _polyval(p, x):
    """np.polyval(p, x) of a coefficient array p and a complex array x (0-d: a point), the
    same Horner steps from the same zero (y = y x + p_i), without its argument handling: eq
    3.13's search evaluates L at single points ~40 times per barrier evaluation."""
    y = _ZERO if x.ndim == 0 else np.zeros_like(x)
    for pv in p:
        y = y * x + pv
    return y


def open_loop_gain_derivative(tm, gains, s) -> np.ndarray:
    """dL/d(Kp, Kv, Ki) at ``s``, shape (3,) + s.shape: G_dmu/s^2 times
    (Kv s + Ki, s^2 + Kp s, s + Kp) (the rows of the text's dw/dx after eq 3.15)."""
    kp, kv, ki = _gains(gains)
    beta, alpha = plant_polynomials(tm)
    s = np.asarray(s, dtype=complex)
    h = np.polyval(beta, s) / np.polyval(alpha, s) / s ** 2
    return np.stack([h * (kv * s + ki), h * (s * s + kp * s), h * (s + kp)])


# ------------------------------------------------------------- the servo's check, fast (sec 3.5)
_ZOH_CACHE: dict = {}


def _zoh_plant(tm: TwoMass, dt: float):
    """(Ad, Bd) of eq 2.2 under a zero-order hold at dt (scipy expm of the augmented matrix),
    cached per (model, dt): the tuner asks for the same joint hundreds of times."""
    key = (tm, float(dt))
    hit = _ZOH_CACHE.get(key)
    if hit is None:
        ss = motor_state_space(tm)
        a, b = np.asarray(ss.A, float), np.asarray(ss.B, float)
        m = np.zeros((5, 5))
        m[:4, :4], m[:4, 4:] = a * dt, b * dt
        e = linalg.expm(m)
        hit = (e[:4, :4].copy(), e[:4, 4:].copy())
        if len(_ZOH_CACHE) > 256:
            _ZOH_CACHE.clear()
        _ZOH_CACHE[key] = hit
    return hit


def sampled_pole_modulus(tm, gains, dt: float = SERVO_DT) -> float:
    """Largest |z| of the sampled loop the servo runs (ZOH plant, no extra delay, backward-
    difference velocity, trapezoidal PI: the loop of linearize.closed_loop_poles with dt and
    velocity='difference'), for Kp, Kv, Ki > 0, from one 6x6 eigenvalue problem.

    States (plant x, theta_m[k-1], v) with e_v = -((Kp + 1/dt) theta_m - theta_m[k-1]/dt),
    u = (Kv + Ki dt/2) e_v + Ki v, v' = v + dt e_v: v is the trapezoidal integral's state taken
    half a sample ahead, so the realisation has order 2 like the servo's (poles z = 1, z = 0 of
    the controller).  ~0.1 ms against ~8 ms for the python-control route (same poles; test)."""
    tm = as_two_mass(tm)
    kp, kv, ki = _gains(gains)
    if min(kp, kv, ki) <= 0:
        raise ValueError('sampled_pole_modulus needs Kp, Kv, Ki > 0 (use stability_report)')
    ad, bd = _zoh_plant(tm, dt)
    c = np.zeros((1, 4))
    c[0, 0] = 1.0
    ev_theta, ev_q1 = -(kp + 1.0 / dt), 1.0 / dt     # e_v = ev_theta theta + ev_q1 q1
    g = kv + 0.5 * ki * dt                           # u = g e_v + ki v
    acl = np.zeros((6, 6))
    acl[:4, :4] = ad + g * ev_theta * (bd @ c)
    acl[:4, 4:5] = g * ev_q1 * bd
    acl[:4, 5:6] = ki * bd
    acl[4, 0] = 1.0                                  # q1' = theta
    acl[5, 0] = dt * ev_theta                        # v' = v + dt e_v
    acl[5, 4] = dt * ev_q1
    acl[5, 5] = 1.0
    return float(np.max(np.abs(np.linalg.eigvals(acl))))


_PLANT_CACHE: dict = {}


def _plant(tm: TwoMass):
    """(beta, alpha, roots of alpha, roots of beta, s^2 alpha) of the model, cached per model
    (they do not depend on the gains; eq 3.13's search and the pole check ask for them at every
    point).  Read only."""
    hit = _PLANT_CACHE.get(tm)
    if hit is None:
        beta, alpha = plant_polynomials(tm)
        hit = (beta, alpha, np.roots(alpha), np.roots(beta), np.polymul(alpha, [1.0, 0.0, 0.0]))
        if len(_PLANT_CACHE) > 256:
            _PLANT_CACHE.clear()
        _PLANT_CACHE[tm] = hit
    return hit


@dataclass(frozen=True)
class BarrierResult:
    """Eq 3.13 for one joint: value B, maximiser omega* [rad/s] on s = -sigma_0 + j omega, the
    gradient dB/d(Kp, Kv, Ki) (eq 3.15), and the largest closed-loop real part [1/s]."""
    value: float
    omega: float
    gradient: np.ndarray
    max_real_part: float


def _search_grid(tm, gains, sigma0, points, poles, cnum):
    """The omega grid of eq 3.13's search; ``poles`` the closed-loop poles at ``gains``,
    ``cnum`` their controller numerator."""
    roots_alpha, roots_beta = _plant(tm)[2:4]
    roots = np.concatenate([roots_alpha, roots_beta, poles,
                            np.roots(cnum) if gains[1] > 0 else []])
    scale = max(np.max(np.abs(roots)) if roots.size else 1.0, sigma0, 1.0)
    lo = min(1e-3, 1e-3 * sigma0)
    return np.concatenate([[0.0], np.geomspace(lo, 10.0 * scale, int(points))])


def barrier_313(tm, gains, sigma0: float, gamma: float = 1.0,
                points: int = 4000) -> BarrierResult:
    """Eq 3.13 for one joint, with its maximiser and analytic gradient (see module docstring).

    Returns value +inf (gradient nan) when a closed-loop pole has Re >= -sigma_0."""
    tm = as_two_mass(tm)
    g = _gains(gains)
    sigma0 = _positive(sigma0, 'sigma0')
    gamma = _positive(gamma, 'gamma')
    if int(points) != points or points < 10:
        raise ValueError(f'points must be an integer >= 10, got {points!r}')
    return _barrier_313(tm, g, sigma0, gamma, points, closed_loop_poles(tm, g))


def _barrier_313(tm: TwoMass, g: np.ndarray, sigma0: float, gamma: float, points: int,
                 poles: np.ndarray) -> BarrierResult:
    """:func:`barrier_313` of checked arguments (g from _gains, sigma0 and gamma floats > 0)
    and the closed-loop poles at g; the polynomials are computed once, not per evaluation of
    the search's objective."""
    worst = float(np.max(poles.real))
    if worst >= -sigma0:
        return BarrierResult(np.inf, np.nan, np.full(3, np.nan), worst)
    beta, alpha = _plant(tm)[:2]
    cnum = controller_numerator(g)

    def f(om):        # -(1 / |1 + L|^2), to minimise
        return -1.0 / np.abs(1.0 + _open_loop(beta, alpha, cnum, np.asarray(
            -sigma0 + 1j * om, dtype=complex))) ** 2

    om = _search_grid(tm, g, sigma0, points, poles, cnum)
    vals = f(om)
    # interior local maxima of 1/|1+L|^2 (and omega = 0, a maximum by symmetry when it beats its
    # neighbour); L is strictly proper, so 1/|1+L|^2 -> 1 as omega -> inf: that limit is the
    # floor gamma of eq 3.13, independent of the gains (gradient 0)
    peaks = [0] if vals[0] <= vals[1] else []
    peaks += list(np.flatnonzero((vals[1:-1] <= vals[:-2]) & (vals[1:-1] <= vals[2:])) + 1)
    best_om, best_v = np.inf, -1.0
    for k in peaks:
        lo, hi = om[max(k - 1, 0)], om[k + 1]
        res = optimize.minimize_scalar(f, bounds=(lo, hi), method='bounded',
                                       options={'xatol': 1e-12 * max(hi, 1.0)})
        cand = (float(res.x), float(res.fun)) if res.fun < vals[k] else (om[k], vals[k])
        if k == 0 and vals[0] <= res.fun:
            cand = (0.0, float(vals[0]))
        if cand[1] < best_v:
            best_om, best_v = cand
    if best_v >= -1.0:          # no finite peak above the asymptote
        return BarrierResult(gamma, np.inf, np.zeros(3), worst)
    s = -sigma0 + 1j * best_om
    w1 = 1.0 + open_loop(tm, g, s)
    w = np.array([w1.real, w1.imag])
    dL = open_loop_gain_derivative(tm, g, s)
    dw = np.stack([dL.real, dL.imag], axis=1)       # (3, 2): rows Kp, Kv, Ki
    grad = gamma * dw @ (-2.0 * w) / (w @ w) ** 2    # eq 3.15
    return BarrierResult(float(gamma * -best_v), float(best_om), grad, worst)


def barrier_312(tm, gains, zeta: float = 1.0, form: str = 'log', sigma0: float = 0.0):
    """Eq 3.12 for one joint: (value, gradient w.r.t. (Kp, Kv, Ki)).

    ``form='log'``: B1 = -sum_n ln(zeta (-(Re c_n + sigma_0))); ``form='inverse'``:
    B2 = sum_n zeta / (-(Re c_n + sigma_0)) (sign: see module docstring).  +inf (gradient nan)
    when a pole has Re c >= -sigma_0.  Gradient by root sensitivity (simple poles)."""
    tm = as_two_mass(tm)
    g = _gains(gains)
    zeta = _positive(zeta, 'zeta')
    sigma0 = float(sigma0)
    if not np.isfinite(sigma0) or sigma0 < 0:
        raise ValueError(f'sigma0 must be finite and >= 0, got {sigma0!r}')
    if form not in ('log', 'inverse'):
        raise ValueError(f"form must be 'log' or 'inverse', got {form!r}")
    P = characteristic_polynomial(tm, g)
    c = np.roots(P)
    m = -(c.real + sigma0)
    if np.any(m <= 0):
        return np.inf, np.full(3, np.nan)
    beta, _ = plant_polynomials(tm)
    kp, kv, ki = g
    dnum = [np.array([0.0, kv, ki]), np.array([1.0, kp, 0.0]), np.array([0.0, 1.0, kp])]
    dP = np.polyder(P)
    dc = np.array([-np.polyval(np.polymul(beta, dn), c) / np.polyval(dP, c) for dn in dnum])
    dm = -dc.real                                   # (3, n)
    if form == 'log':
        return float(-np.sum(np.log(zeta * m))), -np.sum(dm / m, axis=1)
    return float(np.sum(zeta / m)), -np.sum(zeta * dm / m ** 2, axis=1)


def combined_objective(cost, cost_gradient, barrier_value, barrier_gradient):
    """Eq 3.11: (J + B, grad J + grad B); grad J is the measured cost's (ESC estimate) and
    grad B the barrier's analytic gradient, computed apart (sec 3.4)."""
    gj = np.asarray(cost_gradient, dtype=float)
    gb = np.asarray(barrier_gradient, dtype=float)
    if gj.shape != gb.shape:
        raise ValueError(f'cost and barrier gradients differ in shape: {gj.shape} vs {gb.shape}')
    return float(cost) + float(barrier_value), gj + gb


def choose_barrier_parameters(tm, gains, cost: float, ratio: float = 0.1,
                              sigma0: Optional[float] = None, gamma: Optional[float] = None,
                              sigma_fraction: float = 0.5) -> tuple[float, float]:
    """(sigma_0, gamma) for one joint (sec 3.7: the initial barrier an order of magnitude below
    J).  Given values are taken (checked); otherwise sigma_0 = ``sigma_fraction`` times the
    distance of the slowest closed-loop pole from the imaginary axis, and gamma such that
    B(x_1) = ``ratio`` * ``cost`` (pass the joint's share of J(x_1) when several joints share
    one cost).  ValueError if the initial gains put a pole right of -sigma_0."""
    g = _gains(gains)
    cost = _positive(cost, 'cost')
    ratio = _positive(ratio, 'ratio')
    frac = _positive(sigma_fraction, 'sigma_fraction')
    if frac >= 1:
        raise ValueError(f'sigma_fraction must be < 1, got {frac}')
    worst = float(np.max(closed_loop_poles(tm, g).real))
    if worst >= 0:
        raise ValueError(f'initial gains {g} are unstable on the model (pole real part {worst})')
    s0 = frac * -worst if sigma0 is None else _positive(sigma0, 'sigma0')
    if s0 >= -worst:
        raise ValueError(f'sigma0 = {s0} must be below the slowest pole distance {-worst}')
    if gamma is not None:
        return s0, _positive(gamma, 'gamma')
    unit = barrier_313(tm, g, s0, 1.0).value
    return s0, ratio * cost / unit


class Barrier:
    """Eq 3.13 summed over joints for the parameter vector of :mod:`flexbot_tuning.esc`
    ([Kp_1, Kv_1, Ki_1, ...]), with the checks the stepsize rule needs.

    ``models``: one two-mass model per tuned joint; ``sigma0``, ``gamma``: per joint (scalars
    broadcast); ``dt``: the servo's sample time for :meth:`sampled_ok`."""

    def __init__(self, models: Sequence, sigma0, gamma, dt: float = SERVO_DT,
                 points: int = 4000):
        self.models = [as_two_mass(m) for m in models]
        if int(points) != points or points < 10:
            raise ValueError(f'points must be an integer >= 10, got {points!r}')
        self.points = int(points)
        self._cache: dict = {}          # gains bytes -> [BarrierResult], the last few points
        self._poles: dict = {}          # (joint, gains bytes) -> closed-loop poles
        J = len(self.models)
        if J == 0:
            raise ValueError('Barrier needs at least one joint model')
        self.sigma0 = np.broadcast_to(np.asarray(sigma0, float), (J,)).copy()
        self.gamma = np.broadcast_to(np.asarray(gamma, float), (J,)).copy()
        for name, v in (('sigma0', self.sigma0), ('gamma', self.gamma)):
            if not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise ValueError(f'{name} must be finite and > 0 per joint, got {v}')
        self.dt = _positive(dt, 'dt')

    def _split(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float).ravel()
        if x.size != 3 * len(self.models):
            raise ValueError(f'expected {3 * len(self.models)} gains (Kp, Kv, Ki per joint), '
                             f'got {x.size}')
        return x.reshape(-1, 3)

    def _closed_loop_poles(self, j, g) -> np.ndarray:
        """closed_loop_poles of joint j at its gains g (checked), cached: the tuner checks a
        point (continuous_ok) and then evaluates eq 3.13 there."""
        key = (j, g.tobytes())
        hit = self._poles.get(key)
        if hit is None:
            if len(self._poles) > 64:
                self._poles.clear()
            beta, alpha, _, _, alpha_s2 = _plant(self.models[j])
            hit = self._poles[key] = np.roots(
                _characteristic(beta, alpha, controller_numerator(g), alpha_s2))
        return hit

    def results(self, x) -> list[BarrierResult]:
        """Eq 3.13 per joint at x; the last few x are cached (value and gradient ask for the
        same point one after the other; the seeker evaluates its centre after an update and
        again at the next update, with the run's perturbed point in between)."""
        g = self._split(x)
        key = g.tobytes()
        hit = self._cache.get(key)
        if hit is None:
            hit = []
            for j, (m, gj, s, c) in enumerate(zip(self.models, g, self.sigma0, self.gamma)):
                gj = _gains(gj)                     # barrier_313's checks, in its order
                s, c = _positive(s, 'sigma0'), _positive(c, 'gamma')
                hit.append(_barrier_313(m, gj, s, c, self.points,
                                        self._closed_loop_poles(j, gj)))
            if len(self._cache) >= 4:
                del self._cache[next(iter(self._cache))]      # the oldest
            self._cache[key] = hit
        return list(hit)

    def value(self, x) -> float:
        """Sum of eq 3.13 over the joints (+inf outside the domain)."""
        return float(sum(r.value for r in self.results(x)))

    def gradient(self, x) -> np.ndarray:
        """Eq 3.15 per joint, concatenated (nan outside the domain)."""
        return np.concatenate([r.gradient for r in self.results(x)])

    def continuous_ok(self, x) -> tuple[bool, str]:
        """Every closed-loop pole of every joint left of -sigma_0 (continuous eq 2.7/2.12)."""
        try:
            gains = self._split(x)
            for j, (m, g, s) in enumerate(zip(self.models, gains, self.sigma0)):
                worst = float(np.max(self._closed_loop_poles(j, _gains(g)).real))
                if worst >= -s:
                    return False, (f'joint {j}: closed-loop pole real part {worst:.4g} 1/s is '
                                   f'not left of -sigma_0 = {-s:.4g}')
        except ValueError as exc:
            return False, str(exc)
        return True, 'every pole left of -sigma_0'

    def sampled_ok(self, x) -> tuple[bool, str]:
        """The servo's check: the sampled loop at dt (ZOH, trapezoidal PI, backward-difference
        velocity, no extra delay; linearize.stability_report) stable for every joint."""
        try:
            gains = self._split(x)
            for j, (m, g) in enumerate(zip(self.models, gains)):
                if np.all(g > 0) and sampled_pole_modulus(m, g, self.dt) < 1.0 - 1e-9:
                    continue            # the fast check passes; the full report only to refuse
                ok, _, reason = stability_report(m, *g, dt=self.dt, delay_samples=0,
                                                 velocity='difference')
                if not ok:
                    return False, f'joint {j}: {reason}'
        except ValueError as exc:
            return False, str(exc)
        return True, 'sampled loop stable'
