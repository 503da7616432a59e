"""The servo's own admission check of the DOB framework (sec 4.3), no rclpy.

``servo/set_mode dob`` and ``servo/set_gains`` in DOB mode refuse, with the reason, what makes
the framework of Fig 4.3 meaningless whatever C_t does later; everything else (eq 4.7, the
sufficient condition on C_t) is the tuner's business (flexbot_tuning.dob_analysis and the
``tuning/check_dob`` service): the framework's point is that C_t need not satisfy it.

1. **C_t^-1 stable (limitation 1: C_t minimum phase).**  C_t of eq 4.10 on the velocity error is
   C_t(s) = (Kv s + Ki)(s + Kp) / s^2, with the zeros s = -Kp and s = -Ki/Kv.  A zero in the
   closed right half plane, i.e. a pole of C_t^-1 there, needs Kp < 0, or Ki/Kv < 0 (one of Ki,
   Kv negative); Kv = 0 leaves C_t of relative degree one, so C_t^-1 is improper (unbounded gain
   at high frequency, not realisable).  Kp = 0 or Ki = 0 put a zero at s = 0 that cancels one of
   C_t's integrators exactly (minimal forms (Kv s + Ki)/s and Kv (s + Kp)/s): C_t^-1 stays
   stable.  As the servo samples it (position form, e_v = D e_p with D = (z - 1)/(dt z), the
   trapezoidal integral), with b = Kv Kp + Ki and c = Kp Ki the numerator over 2 dt z (z - 1) is
       N(z) = (2 Kv + 2 b dt + c dt^2) z^2 - (4 Kv + 2 b dt - c dt^2) z + 2 Kv,
   and Jury's test (N(1) = 2 c dt^2 > 0, N(-1) = 8 Kv + 4 b dt > 0, 2 Kv < 2 Kv + 2 b dt +
   c dt^2) puts both zeros inside the unit circle for Kv > 0, Kp, Ki > 0; with c = 0 the one zero
   is Kv / (Kv + b dt) in (0, 1) (b = 0 leaves the differentiator's zero z = 1 of the position
   form, whose velocity form C_t = Kv is minimum phase).  So for the servo's admissible gains
   (finite, >= 0) the one refusal is Kv = 0; the zeros are still computed (continuous, minimal
   form) so the sentence names them.
2. **Q of eq 4.11 with eq 4.6, ||Q / (1 + G C)||_inf < 1**, for C = the cascade's gains (eq 4.9)
   and the servo's nominal two-mass model G = u -> dtheta_m (eq 2.7) of every joint at the
   postures of the set_gains check (:meth:`ServoCore.stability_postures`), with C stabilising G.
   Both in continuous time and sampled the way the servo runs (the plant under a zero-order
   hold seen on the sampled motor position, P_d = ZOH[G/s], C as the servo's position-form PID
   Kv D + (Kv Kp + Ki) + Kp Ki dt/2 (z + 1)/(z - 1), Q by Tustin: Q(2/dt (z - 1)/(z + 1))); the
   sampled norm is the larger near the Nyquist frequency (J4 at 500 Hz: 0.887 continuous,
   1.03 sampled).  The bandwidth must lie in (0, 1/(4 dt)] (a quarter of the sample rate).

These are the same conditions as flexbot_tuning.dob_analysis (which the servo must not import:
the dependency points from tuning to control); its tests compare the two verdicts.  The H-inf
norm is a dense log grid up to 1e6 rad/s (continuous) or Nyquist (sampled) plus a bounded local
refinement, :func:`flexbot_control.dob.hinf_norm_grid`.  Units SI, motor side.
"""
from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np
from flexbot_description.linearize import motor_state_space, two_mass_parameters, two_mass_tf

from .cascade import validate_dt, validate_gains
from .dob import hinf_norm_grid

DEFAULT_Q_BANDWIDTH_HZ = 20.0     # sec 4.4 / eq 4.11: wn = 40 pi
JOINT_NAMES = tuple(f'joint_{i}' for i in range(1, 7))

__all__ = ['DEFAULT_Q_BANDWIDTH_HZ', 'DOBAdmission', 'check_dob_admissible',
           'ct_zeros', 'q_bandwidth_hz', 'q_condition']


def q_bandwidth_hz(q_bandwidth, dt) -> float:
    """The Q bandwidth f_Q [Hz] of a request (0 = the default 20 Hz): ValueError unless finite,
    > 0 and at most a quarter of the sample rate 1/dt."""
    dt = validate_dt(dt)
    try:
        f = float(q_bandwidth)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'q_bandwidth must be a number of Hz, got {q_bandwidth!r}') from exc
    if f == 0.0:
        return DEFAULT_Q_BANDWIDTH_HZ
    top = 0.25 / dt
    if not np.isfinite(f) or f <= 0.0 or f > top:
        raise ValueError(f'q_bandwidth must be in (0, {top:g}] Hz (a quarter of the '
                         f'{1.0 / dt:g} Hz sample rate; 0 = {DEFAULT_Q_BANDWIDTH_HZ:g} Hz), '
                         f'got {q_bandwidth!r}')
    return f


def ct_zeros(kp, kv, ki) -> np.ndarray:
    """Zeros of C_t(s) = (Kv s + Ki)(s + Kp)/s^2 in minimal form (a zero at s = 0 that cancels
    an integrator is not a zero of C_t): -Kp (if Kp != 0) and -Ki/Kv (if Ki != 0, Kv != 0)."""
    z = []
    if kp != 0.0:
        z.append(-kp)
    if ki != 0.0 and kv != 0.0:
        z.append(-ki / kv)
    return np.array(z, dtype=float)


def _ct_reason(joint, kp, kv, ki):
    """None when C_t^-1 is stable and proper, else the sentence."""
    if not kv > 0.0:
        return (f'{joint}: C_t^-1 is improper with Kv_t = {kv:g} (C_t = Ki (s + Kp)/s^2 has '
                'relative degree 1; the DOB needs Kv_t > 0, sec 4.3 limitation 1)')
    z = ct_zeros(kp, kv, ki)
    bad = z[z >= 0.0]
    if bad.size:
        return (f'{joint}: C_t is not minimum phase, zero at s = {bad.max():+.4g} 1/s '
                f'(C_t^-1 unstable, sec 4.3 limitation 1; zeros -Kp and -Ki/Kv)')
    return None


def _pid_d(kp, kv, ki, dt):
    """z -> the servo's position-form PID Kv D(z) + (Kv Kp + Ki) + Kp Ki dt/2 (z+1)/(z-1)."""
    b, c = kv * kp + ki, kp * ki
    return lambda z: kv * (z - 1.0) / (dt * z) + b + c * 0.5 * dt * (z + 1.0) / (z - 1.0)


def _q_s(w_n):
    return lambda s: w_n * w_n / (s * s + 2.0 * w_n * s + w_n * w_n)


def _plant_d(tm, dt):
    """A, B, C of P_d = ZOH[theta_m/u] (eq 2.3 sampled) and a z -> P_d(z) evaluator."""
    pd = control.c2d(motor_state_space(tm), dt, method='zoh')
    a, b, c = np.asarray(pd.A), np.asarray(pd.B), np.asarray(pd.C)[:1]
    n = a.shape[0]

    def fn(z):
        z = np.atleast_1d(z)
        m = z[:, None, None] * np.eye(n) - a
        sol = np.linalg.solve(m, np.broadcast_to(b, (z.size, n, 1)))
        return (c @ sol)[:, 0, 0]
    return a, b, c, fn


def _pd_ss(kp, kv, ki, dt):
    """The position-form PID as a discrete state-space block (for the loop's poles)."""
    b, c = kv * kp + ki, kp * ki
    if c == 0.0:
        tf = control.tf([kv + b * dt, -kv], [dt, 0.0], dt)
    else:
        num = (2 * kv * np.array([1.0, -2.0, 1.0]) + 2 * b * dt * np.array([1.0, -1.0, 0.0])
               + c * dt * dt * np.array([1.0, 1.0, 0.0]))
        tf = control.tf(num, [2 * dt, -2 * dt, 0.0], dt)
    return control.ss(tf)


@dataclass(frozen=True)
class QCondition:
    """Eq 4.6 for one joint at one posture: continuous and sampled norms, where they peak."""
    c_stabilises_g: bool
    norm_continuous: float
    peak_hz_continuous: float
    norm_sampled: float
    peak_hz_sampled: float

    @property
    def ok(self) -> bool:
        return bool(self.c_stabilises_g and self.norm_continuous < 1.0
                    and self.norm_sampled < 1.0)


def q_condition(tm, kp, kv, ki, bandwidth_hz, dt) -> QCondition:
    """Eq 4.6 on the two-mass joint ``tm`` (flexbot_description.linearize.TwoMass) with C =
    (kp, kv, ki) (all > 0) and Q of eq 4.11 at ``bandwidth_hz``: continuous on G = eq 2.7 and C
    of eq 4.9, sampled on P_d, the position-form C and Tustin Q (module docstring)."""
    dt = validate_dt(dt)
    w_n = 2.0 * np.pi * q_bandwidth_hz(bandwidth_hz, dt)
    q = _q_s(w_n)
    # continuous: G = (Jl s^2 + dj s + kj)/den3 (eq 2.7), C(s) = Nc/s^2 on e_v
    num, den = control.tfdata(two_mass_tf(tm, 'dtheta_m/u'))
    ng, dg = np.asarray(num[0][0], float).ravel(), np.asarray(den[0][0], float).ravel()
    nc = np.array([kv, kv * kp + ki, kp * ki])
    chi = np.polyadd(np.polymul(dg, [1.0, 0.0, 0.0]), np.polymul(ng, nc))
    c_ok = bool(np.all(np.roots(chi).real < 0.0))

    def cont(w):
        s = 1j * np.asarray(w)
        gc = np.polyval(ng, s) * np.polyval(nc, s) / (np.polyval(dg, s) * s * s)
        return q(s) / (1.0 + gc)
    nc_, wc = hinf_norm_grid(cont, 1e-3, 1e6, 3000)
    # sampled
    a, b, c, pfn = _plant_d(tm, dt)
    cd = _pid_d(kp, kv, ki, dt)

    def samp(w):
        z = np.exp(1j * np.asarray(w) * dt)
        return q(2.0 / dt * (z - 1.0) / (z + 1.0)) / (1.0 + pfn(z) * cd(z))
    ns, ws = hinf_norm_grid(samp, 1e-3, np.pi / dt, 3000)
    pd = control.ss(a, b, c, np.zeros((1, 1)), dt)
    loop = control.feedback(pd, _pd_ss(kp, kv, ki, dt))
    c_ok = c_ok and bool(np.max(np.abs(np.linalg.eigvals(loop.A))) < 1.0 - 1e-12)
    return QCondition(c_ok, float(nc_), float(wc / (2 * np.pi)), float(ns),
                      float(ws / (2 * np.pi)))


@dataclass(frozen=True)
class DOBAdmission:
    """:func:`check_dob_admissible`'s verdict: ``ok``, the reasons (one sentence per failing
    joint and condition) and the worst eq 4.6 norm per joint (continuous, sampled)."""
    ok: bool
    reasons: tuple
    q_norms: dict

    def message(self) -> str:
        return 'admissible' if self.ok else '; '.join(self.reasons)


def check_dob_admissible(params, model, c_gains, ct_gains, q_bandwidth, dt,
                         postures) -> DOBAdmission:
    """Would the servo's DOB framework be well posed (module docstring, conditions 1-2)?

    params, model: the servo's NOMINAL robot (flexbot_description) and its pinocchio model;
    c_gains, ct_gains: dicts of 6-arrays kp, kv, ki (C = the cascade, C_t the tuned);
    q_bandwidth [Hz] (0 = 20 Hz); postures (6,) or (k, 6): where J_l is taken (postures with
    the same J_l of a joint are evaluated once).  ValueError on malformed input (non-finite or
    negative gains, a bandwidth outside (0, 1/(4 dt)], bad postures)."""
    dt = validate_dt(dt)
    f_q = q_bandwidth_hz(q_bandwidth, dt)
    c = validate_gains(c_gains['kp'], c_gains['kv'], c_gains['ki'])
    t = validate_gains(ct_gains['kp'], ct_gains['kv'], ct_gains['ki'])
    qs = np.atleast_2d(np.asarray(postures, dtype=float))
    if qs.ndim != 2 or qs.shape[1] != 6 or qs.shape[0] == 0 or not np.all(np.isfinite(qs)):
        raise ValueError(f'postures must be finite, shape (6,) or (k, 6), got {np.shape(postures)}')
    reasons, norms = [], {}
    for j, name in enumerate(JOINT_NAMES):
        r = _ct_reason(name, t[0][j], t[1][j], t[2][j])
        if r:
            reasons.append(r)
        kp, kv, ki = c[0][j], c[1][j], c[2][j]
        if min(kp, kv, ki) <= 0.0:
            reasons.append(f'{name}: the fixed C (the cascade gains Kp={kp:g}, Kv={kv:g}, '
                           f'Ki={ki:g}) needs Kp, Kv, Ki > 0 (eq 4.9, sec 4.4)')
            continue
        seen = []
        worst = (0.0, 0.0)
        for q in qs:
            tm = two_mass_parameters(params, j, q, model=model)
            if any(abs(tm.Jl - jl) <= 1e-9 * jl for jl in seen):
                continue
            seen.append(tm.Jl)
            res = q_condition(tm, kp, kv, ki, f_q, dt)
            worst = (max(worst[0], res.norm_continuous), max(worst[1], res.norm_sampled))
            if not res.ok:
                where = np.array2string(q, precision=3, separator=', ')
                if not res.c_stabilises_g:
                    why = 'C (the cascade gains) does not stabilise the nominal joint'
                else:
                    why = (f'eq 4.6 ||Q/(1+GC)||_inf = {res.norm_continuous:.4g} at '
                           f'{res.peak_hz_continuous:.4g} Hz continuous, '
                           f'{res.norm_sampled:.4g} at {res.peak_hz_sampled:.4g} Hz sampled '
                           f'(must be < 1)')
                reasons.append(f'{name}: Q of {f_q:g} Hz refused, {why} (J_l = {tm.Jl:.4g} '
                               f'kg m^2 at q = {where})')
                break
        norms[name] = worst
    return DOBAdmission(not reasons, tuple(reasons), norms)
