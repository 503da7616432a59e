"""Initial P-PI gains from target bandwidths (sec 3.6, eqs 3.17-3.26).

The joint as the damped inertia 1/(J s + D) of eq 3.17 (J = J_m + J_l/N^2, D = d_m), the inner
velocity loop r -> dtheta_m of eq 3.18, (Kv s + Ki)/(J s^2 + (Kv + D) s + Ki), and the outer
position loop closed by Kp around it.

* :func:`standard_gains` (eqs 3.17-3.19): Kv = J/delta, Ki = D/delta with delta = 1/omega_inner
  (the inner loop becomes 1/(delta s + 1) exactly: its zero cancels a pole), and Kp for the
  outer loop Kp/(delta s^2 + s + Kp) to have the -3 dB bandwidth omega_outer; in closed form
  (|.|^2 = 1/2 at omega): Kp = -delta omega^2 + sqrt(2 delta^2 omega^4 + omega^2).
* :func:`inner_bandwidth_313` (eq 3.23): the inner loop's bandwidth for given Kv, Ki.
* :func:`kv_for_bandwidth` (eq 3.25 with zeta = 1): the positive real root of the quartic in Kv
  (numpy.roots), Ki from eq 3.24.
* :func:`alternate_gains` (eqs 3.20-3.26): zeta = 1, Kv from eq 3.25, Ki from eq 3.24, Kp =
  omega_outer (eq 3.26), then Kv lowered (Ki following eq 3.24) while the outer loop's numeric
  bandwidth on the model stays within ``tolerance`` of the value before lowering (a higher
  bandwidth means a resonant peak, a lower one a slower loop: both count as not holding).
* The outer loop is Fig 3.5's, Kp T_inner/(s + Kp T_inner) (the reference through Kp only;
  the servo's eq 2.12 adds the velocity feed-forward of the reference, which raises the tracking
  bandwidth but not the loop's).
* :func:`initial_gains`: either method from J, D or a two-mass model, with the bandwidths the
  gains achieve (python-control's ``bandwidth``, -3 dB from the DC gain) on the damped inertia
  and, for a two-mass model, on eq 2.7 / eq 2.3 too, and the continuous and sampled stability.

Bandwidths in rad/s.  No rclpy here.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import control
import numpy as np
from scipy import optimize
from flexbot_description.linearize import TwoMass, stability_report, two_mass_tf

from .barrier import SERVO_DT, as_two_mass
from .barrier import _positive as _pos

METHODS = ('standard', 'alternate')


def _nonneg(x, name) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be a number, got {x!r}') from exc
    if not np.isfinite(v) or v < 0:
        raise ValueError(f'{name} must be finite and >= 0, got {x!r}')
    return v


def inner_loop_tf(J, D, Kv, Ki) -> control.TransferFunction:
    """Eq 3.18: r -> dtheta_m, (Kv s + Ki) / (J s^2 + (Kv + D) s + Ki)."""
    return control.tf([Kv, Ki], [J, Kv + D, Ki])


def outer_loop_tf(J, D, Kp, Kv, Ki, inner=None) -> control.TransferFunction:
    """The outer loop of Fig 3.5 (theta_md -> theta_m, no velocity feed-forward): Kp T/(s + Kp T)
    with T the inner loop (eq 3.18 on the damped inertia, or ``inner`` given); with T = 1 it is
    eq 3.26."""
    T = inner_loop_tf(J, D, Kv, Ki) if inner is None else inner
    return control.feedback(Kp * T * control.tf([1.0], [1.0, 0.0]), 1)


def bandwidth(sys) -> float:
    """-3 dB bandwidth [rad/s]: the first frequency where |T(j w)| = |T(0)|/sqrt(2).
    control.bandwidth locates it (to ~0.5 % here), scipy.optimize.brentq refines it."""
    w0 = float(np.asarray(control.bandwidth(sys)).ravel()[0])
    if not np.isfinite(w0) or w0 <= 0:
        return w0
    dc = abs(complex(sys(0j)))

    def f(w):
        return abs(complex(sys(1j * w))) - dc / np.sqrt(2.0)

    lo, hi = 0.8 * w0, 1.25 * w0
    if f(lo) > 0 > f(hi):
        return float(optimize.brentq(f, lo, hi, xtol=1e-12 * w0, rtol=1e-12))
    return w0


def inner_bandwidth_313(J, D, Kv, Ki) -> float:
    """Eq 3.23: the inner loop's bandwidth, omega^2 = (Kv^2 + J Ki - 2 J Ki zeta^2)/J^2 +
    sqrt(4 zeta^4 Ki^2 J^2 - 4 zeta^2 Ki^2 J^2 - 4 zeta^2 Kv^2 Ki J + 2 J Kv^2 Ki + Kv^4
    + 2 J^2 Ki^2)/J^2, zeta = (Kv + D)/(2 sqrt(Ki J))."""
    J, Kv, Ki = _pos(J, 'J'), _pos(Kv, 'Kv'), _pos(Ki, 'Ki')
    D = _nonneg(D, 'D')
    z2 = (Kv + D) ** 2 / (4.0 * Ki * J)
    lead = (Kv ** 2 + J * Ki - 2.0 * J * Ki * z2) / J ** 2
    root = np.sqrt(4 * z2 ** 2 * Ki ** 2 * J ** 2 - 4 * z2 * Ki ** 2 * J ** 2
                   - 4 * z2 * Kv ** 2 * Ki * J + 2 * J * Kv ** 2 * Ki + Kv ** 4
                   + 2 * J ** 2 * Ki ** 2) / J ** 2
    return float(np.sqrt(lead + root))


def kv_for_bandwidth(J, D, omega) -> tuple[float, float]:
    """(Kv, Ki) with zeta = 1 and inner bandwidth ``omega``: the positive real root of eq 3.25,
    Kv^4/16 + D Kv^3/4 + (3 D^2/8 + 3 J^2 w^2/2) Kv^2 + (D^3/4 - D J^2 w^2) Kv
    + (D^4/16 - J^4 w^4 - J^2 w^2 D^2/2) = 0, and Ki = (Kv + D)^2/(4 J) (eq 3.24)."""
    J, omega = _pos(J, 'J'), _pos(omega, 'omega')
    D = _nonneg(D, 'D')
    w2 = omega ** 2
    coeffs = [1.0 / 16, D / 4, 3 * D ** 2 / 8 + 1.5 * J ** 2 * w2, D ** 3 / 4 - D * J ** 2 * w2,
              D ** 4 / 16 - J ** 4 * w2 ** 2 - J ** 2 * w2 * D ** 2 / 2]
    r = np.roots(coeffs)
    real = r[(np.abs(r.imag) <= 1e-9 * np.abs(r)) & (r.real > 0)].real
    if real.size == 0:
        raise ValueError(f'eq 3.25 has no positive real root for J={J}, D={D}, omega={omega}')
    kv = float(np.min(real))
    return kv, (kv + D) ** 2 / (4.0 * J)


def standard_gains(J, D, omega_inner, omega_outer) -> tuple[float, float, float]:
    """(Kp, Kv, Ki) of the standard method (eqs 3.17-3.19, see module docstring)."""
    J, wi, wo = _pos(J, 'J'), _pos(omega_inner, 'omega_inner'), _pos(omega_outer, 'omega_outer')
    D = _nonneg(D, 'D')
    delta = 1.0 / wi
    kp = -delta * wo ** 2 + np.sqrt(2 * delta ** 2 * wo ** 4 + wo ** 2)
    return float(kp), J / delta, D / delta


def _lower_kv(J, D, kp, kv, tolerance, factor=0.98, kv_floor=1e-3):
    """Lower Kv (Ki = (Kv + D)^2/(4 J), eq 3.24) while the outer bandwidth stays within
    ``tolerance`` of its value at the starting Kv (module docstring)."""
    ref = bandwidth(outer_loop_tf(J, D, kp, kv, (kv + D) ** 2 / (4 * J)))
    best = kv
    k = kv
    while k * factor > kv_floor * kv:
        k *= factor
        bw = bandwidth(outer_loop_tf(J, D, kp, k, (k + D) ** 2 / (4 * J)))
        if not abs(bw - ref) <= tolerance * ref:
            break
        best = k
    return best


@dataclass(frozen=True)
class InitialGains:
    """Gains and what they achieve: bandwidths [rad/s] of the inner loop (eq 3.18) and outer
    loop on the damped inertia, and (two-mass model given) on eq 2.7 / eq 2.3, with the
    continuous and sampled (servo dt) stability verdicts."""
    method: str
    Kp: float
    Kv: float
    Ki: float
    inner_bandwidth: float
    outer_bandwidth: float
    inner_bandwidth_two_mass: Optional[float] = None
    outer_bandwidth_two_mass: Optional[float] = None
    stable_continuous: Optional[bool] = None
    stable_sampled: Optional[bool] = None


def initial_gains(model=None, omega_inner=None, omega_outer=None, method: str = 'alternate',
                  J=None, D=None, lower_kv: bool = True, tolerance: float = 0.05,
                  dt: float = SERVO_DT) -> InitialGains:
    """Initial gains by the standard or alternate method of sec 3.6 for one joint.

    Give ``model`` (a two-mass joint: J = J_m + J_l/N^2, D = d_m) or ``J`` and ``D``; target
    bandwidths ``omega_inner`` (velocity loop) and ``omega_outer`` (position loop) in rad/s."""
    if method not in METHODS:
        raise ValueError(f'method must be one of {list(METHODS)}, got {method!r}')
    tm = None
    if model is not None:
        if J is not None or D is not None:
            raise ValueError('give either a two-mass model or J and D, not both')
        tm = as_two_mass(model)
        J, D = tm.reduced_inertia, tm.dm
    elif J is None or D is None:
        raise ValueError('initial_gains needs a two-mass model or both J and D')
    J, D = _pos(J, 'J'), _nonneg(D, 'D')
    wi, wo = _pos(omega_inner, 'omega_inner'), _pos(omega_outer, 'omega_outer')
    if wo >= wi:
        raise ValueError(f'the outer bandwidth {wo} must be below the inner one {wi} (sec 3.6)')
    tolerance = _pos(tolerance, 'tolerance')
    if method == 'standard':
        kp, kv, ki = standard_gains(J, D, wi, wo)
    else:
        kv, ki = kv_for_bandwidth(J, D, wi)
        kp = wo                                              # eq 3.26
        if lower_kv:
            kv = _lower_kv(J, D, kp, kv, tolerance)
            ki = (kv + D) ** 2 / (4 * J)
    extra = {}
    if tm is not None:
        g_dmu = two_mass_tf(tm, 'dtheta_m/u')
        pi = control.tf([kv, ki], [1.0, 0.0])
        inner = control.feedback(pi * g_dmu, 1)
        extra = dict(
            inner_bandwidth_two_mass=bandwidth(inner),
            outer_bandwidth_two_mass=bandwidth(outer_loop_tf(J, D, kp, kv, ki, inner)),
            stable_continuous=bool(stability_report(tm, kp, kv, ki)[0]),
            stable_sampled=bool(stability_report(tm, kp, kv, ki, dt=dt)[0]))
    return InitialGains(method, float(kp), float(kv), float(ki),
                        bandwidth(inner_loop_tf(J, D, kv, ki)),
                        bandwidth(outer_loop_tf(J, D, kp, kv, ki)), **extra)
