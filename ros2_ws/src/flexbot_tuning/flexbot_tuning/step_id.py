"""Joint stiffness and damping from a load-side step response (dissertation sec 5.3, eqs 5.1-5.6).

With the motor held tightly by its servo, a joint is the single mass J_l on the reducer spring
k_j and damper d_j (Fig 5.2): after a motor-side step the load oscillates as eq 5.1, a damped
sinusoid about its final value with

    omega_n = sqrt(k_j / J_l),  zeta = d_j / (2 sqrt(k_j J_l)),  omega_d = omega_n sqrt(1 - zeta^2).

Two consecutive overshoots x1, x2 (same sign, one damped period apart) at t1, t2 give

    delta = ln(x1 / x2)                   (eq 5.2: x1/x2 = exp(2 pi zeta / sqrt(1 - zeta^2)))
    zeta = delta / sqrt((2 pi)^2 + delta^2)           (eq 5.3)
    omega_d = 2 pi / (t2 - t1)                        (eq 5.4)
    k_j = J_l omega_n^2 = J_l omega_d^2 ((2 pi)^2 + delta^2) / (2 pi)^2
    d_j = 2 delta sqrt(k_j J_l) / sqrt((2 pi)^2 + delta^2)  (eq 5.6)

Note on eq 5.5: as printed, k_j = omega_d^2 J_l sqrt((2 pi)^2 + delta^2) / (2 pi) equals
J_l omega_d omega_n, low by the factor sqrt(1 - zeta^2) (0.05 % at zeta = 0.03); the definitions
it rests on (omega_n^2 = k_j / J_l, omega_d = omega_n sqrt(1 - zeta^2)) give the square of that
ratio, which is used here (:func:`joint_parameters`).  J_l is the nominal model's.

Two sources, one treatment:

* ``'position'``: the load position (the ground truth, the CompuGauge's stand-in); the overshoots
  are measured from the final value.
* ``'acceleration'``: the load-side acceleration (the IMU's tangential specific force, or
  ddtheta_l; any scale and any constant offset such as gravity or bias).  For the free decay
  x(t) = Re{c exp(lambda t)}, lambda = -zeta omega_n + j omega_d, the acceleration is
  Re{c lambda^2 exp(lambda t)}: the same decay rate and damped frequency, amplitude times
  omega_n^2 and phase shifted by 2 arg(lambda).  Any two samples one period T_d apart keep the
  ratio exp(zeta omega_n T_d) = exp(delta), so consecutive acceleration peaks (spaced T_d
  exactly) give the same delta and omega_d as the position's, and no final value is needed.

Two methods (``method``):

* ``'fit'`` (default): a damped sinusoid y = c + exp(-sigma tau) (a cos(omega_d tau) - b sin(omega_d
  tau)), tau = t - t_start, fitted to every sample after t_start by scipy.optimize.least_squares
  over (sigma, omega_d) with (c, a, b) solved linearly inside (variable projection).  Chosen as
  the default because it uses every sample: encoder quantisation and IMU noise average out
  instead of landing on two peak samples, the final value (position) or offset (acceleration) is
  a fitted parameter rather than an assumption, and no band-pass filter (whose transients and
  phase a peak search would then have to skirt) is needed.  delta = 2 pi sigma / omega_d; x1,
  x2, t1, t2 are the fitted curve's first two same-sign extrema.
* ``'peaks'``: the dissertation's reading of the record: the first extremum after t_start and
  the next one of the same sign (scipy.signal.find_peaks with a prominence threshold, refined by
  a parabola through three samples), for clean data.
* ``'fit_coulomb'``: the damped sinusoid with a Coulomb friction F_c beside the viscous
  damping (eq 2.9's f_nl,j: the reducer's friction, which eqs 5.1-5.6 leave out).  For
  x = A cos(omega t + phi) the friction's loss of 4 F_c A per cycle gives, averaged over a cycle,
  dA/dt = -sigma A - beta, beta = 2 F_c / (pi J_l omega): the envelope (A_0 + beta/sigma)
  exp(-sigma tau) - beta/sigma, a straight-line part that the exponential alone reads as extra
  viscous damping (J1 on the stack, a 0.2 rad step with ILC: 14 mrad ringing, the half-cycle
  peaks fall by 0.20 mrad more than exponentially, F_c 13 N m against the truth's 15; the
  plain fit's d_1 +64 %, this one's +27 %).  The model is y = c + (exp(-sigma tau) - rho)
  (a cos(omega_d tau) - b sin(omega_d tau)) while the envelope is positive, 0 after (the
  oscillation has stopped), rho = beta / (sigma A_0') >= 0 fitted with sigma and omega_d
  (variable projection again).  zeta, delta, k_j and d_j come from the viscous sigma; F_c
  (position source only) = pi J_l omega_n beta / 2.

No rclpy here.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import optimize, signal

__all__ = ['StepIdResult', 'log_decrement', 'joint_parameters', 'overshoot_peaks',
           'fit_damped_sinusoid', 'identify_from_step', 'SOURCES', 'METHODS']

SOURCES = ('position', 'acceleration')
METHODS = ('fit', 'peaks', 'fit_coulomb')
TWO_PI = 2.0 * np.pi


def _pos(name, v):
    try:
        v = float(v)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be a number, got {v!r}') from exc
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f'{name} must be finite and > 0, got {v!r}')
    return v


def log_decrement(x1: float, x2: float, t1: float, t2: float) -> dict:
    """Eqs 5.2-5.4: delta = ln(x1/x2), zeta = delta / sqrt(4 pi^2 + delta^2),
    omega_d = 2 pi / (t2 - t1), omega_n = omega_d / sqrt(1 - zeta^2).  x1, x2: consecutive
    same-sign overshoots (deviations from the final value, or acceleration peaks), |x1| > |x2|."""
    vals = np.array([x1, x2, t1, t2], dtype=float)
    if not np.all(np.isfinite(vals)):
        raise ValueError(f'x1, x2, t1, t2 must be finite, got {vals.tolist()}')
    if x1 == 0 or x2 == 0 or np.sign(x1) != np.sign(x2):
        raise ValueError(f'x1 and x2 must be non-zero overshoots of the same sign, got {x1}, '
                         f'{x2}')
    if not abs(x1) > abs(x2):
        raise ValueError(f'|x1| must exceed |x2| (a decaying response), got {x1}, {x2}')
    if not t2 > t1:
        raise ValueError(f't2 must be after t1, got t1={t1}, t2={t2}')
    delta = float(np.log(x1 / x2))
    zeta = delta / np.hypot(TWO_PI, delta)
    omega_d = TWO_PI / (t2 - t1)
    return {'delta': delta, 'zeta': float(zeta), 'omega_d': float(omega_d),
            'omega_n': float(omega_d / np.sqrt(1.0 - zeta ** 2))}


def joint_parameters(delta: float, omega_d: float, Jl: float) -> tuple[float, float]:
    """(k_j, d_j) from eqs 5.5-5.6 given the load inertia J_l [kg m^2]:
    k_j = J_l omega_d^2 (4 pi^2 + delta^2) / (4 pi^2) (= J_l omega_n^2; see the module note on
    eq 5.5), d_j = 2 delta sqrt(k_j J_l) / sqrt(4 pi^2 + delta^2) (= 2 zeta sqrt(k_j J_l))."""
    Jl = _pos('Jl', Jl)
    omega_d = _pos('omega_d', omega_d)
    delta = _pos('delta', delta)
    r = np.hypot(TWO_PI, delta)
    kj = Jl * omega_d ** 2 * r ** 2 / TWO_PI ** 2
    dj = 2.0 * delta * np.sqrt(kj * Jl) / r
    return float(kj), float(dj)


def _series(t, y, t_start, t_end):
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.ndim != 1 or y.shape != t.shape:
        raise ValueError(f't and y must be 1-D of the same length, got {t.shape}, {y.shape}')
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise ValueError('t and y must be finite')
    dt = np.diff(t)
    if t.size < 3 or np.any(dt <= 0) or np.ptp(dt) > 1e-6 * dt.mean():
        raise ValueError('t must hold at least 3 uniformly spaced, increasing samples')
    t_start = t[0] if t_start is None else float(t_start)
    t_end = t[-1] if t_end is None else float(t_end)
    if not (np.isfinite(t_start) and np.isfinite(t_end) and t_start < t_end):
        raise ValueError(f'need t_start < t_end, got {t_start}, {t_end}')
    m = (t >= t_start) & (t <= t_end)
    return t[m], y[m], t_start


def overshoot_peaks(t, y, final_value: float = 0.0, t_start=None, t_end=None,
                    prominence: float = 0.1):
    """The first extremum of y - final_value after t_start and the next one of the same sign:
    (x1, x2, t1, t2), each refined by the parabola through the peak sample and its two
    neighbours.  Extrema count when their prominence exceeds ``prominence`` times the largest
    |y - final_value| (scipy.signal.find_peaks), which keeps quantisation steps out."""
    t, y, _ = _series(t, y, t_start, t_end)
    if not np.isfinite(final_value):
        raise ValueError(f'final_value must be finite, got {final_value!r}')
    d = y - float(final_value)
    scale = np.max(np.abs(d))
    if scale == 0:
        raise ValueError('the response does not move')
    h = t[1] - t[0]
    found = []
    for sgn in (1.0, -1.0):
        idx, _ = signal.find_peaks(sgn * d, prominence=prominence * scale)
        found += [(int(k), sgn) for k in idx]
    found.sort()
    if not found:
        raise ValueError('no overshoot found after t_start')
    k1, s1 = found[0]
    same = [k for k, s in found[1:] if s == s1]
    if not same:
        raise ValueError('no second overshoot of the same sign: record too short or too damped')
    out = []
    for k in (k1, same[0]):
        ym, y0, yp = d[k - 1], d[k], d[k + 1]
        den = ym - 2 * y0 + yp
        off = 0.5 * (ym - yp) / den if den != 0 else 0.0
        out.append((y0 - 0.25 * (ym - yp) * off, t[k] + off * h))
    (x1, t1), (x2, t2) = out
    return float(x1), float(x2), float(t1), float(t2)


def _vp_solve(tau, y, sigma, wd, rho=0.0):
    """(c, a, b) by linear least squares for fixed (sigma, omega_d) (and the Coulomb envelope's
    rho, module docstring), and the residual."""
    e = np.exp(-sigma * tau)
    if rho:
        e = np.maximum(e - rho, 0.0)
    A = np.stack([np.ones_like(tau), e * np.cos(wd * tau), -e * np.sin(wd * tau)], axis=1)
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    return coef, y - A @ coef


def fit_damped_sinusoid(t, y, t_start=None, t_end=None, coulomb: bool = False,
                        f_range=None) -> dict:
    """Fit y = c + exp(-sigma tau) (a cos(omega_d tau) - b sin(omega_d tau)), tau = t - t_start,
    to the samples in [t_start, t_end] (variable projection: scipy.optimize.least_squares over
    log sigma and omega_d, the linear c, a, b inside).  Start: omega_d at the peak of the
    zero-padded Hann spectrum, sigma the best of a grid of damping ratios.  Returns c, amplitude
    A = |a + j b|, phase phi (y - c = A exp(-sigma tau) cos(omega_d tau + phi)), sigma, omega_d,
    the RMS residual and the fitted window.  ``coulomb``: the envelope with a Coulomb friction
    (module docstring, 'fit_coulomb'), started from the plain fit; adds 'rho' and 'beta' (the
    envelope's straight-line decrement rate [units of y per s]).  ``f_range`` (f_lo, f_hi) [Hz]:
    where the start's spectral peak is looked for (default: everywhere; an IMU record holds
    other modes and noise above the joint's)."""
    t, y, t0 = _series(t, y, t_start, t_end)
    if t.size < 16:
        raise ValueError(f'the fit needs at least 16 samples after t_start, got {t.size}')
    tau = t - t0
    h = t[1] - t[0]
    yd = y - y.mean()
    nfft = 16 * int(2 ** np.ceil(np.log2(t.size)))
    spec = np.abs(np.fft.rfft(yd * np.hanning(t.size), nfft))
    freqs = np.fft.rfftfreq(nfft, h)
    spec[freqs < 1.5 / (t[-1] - t[0])] = 0.0           # below 1.5 cycles in the window
    if f_range is not None:
        spec[(freqs < float(f_range[0])) | (freqs > float(f_range[1]))] = 0.0
    wd0 = TWO_PI * freqs[int(np.argmax(spec))]
    if wd0 <= 0:
        raise ValueError('no oscillation found in the record')
    zetas = np.geomspace(1e-3, 0.5, 40)
    costs = [np.sum(_vp_solve(tau, y, z * wd0 / np.sqrt(1 - z * z), wd0)[1] ** 2)
             for z in zetas]
    z0 = zetas[int(np.argmin(costs))]
    x0 = np.array([np.log(z0 * wd0 / np.sqrt(1 - z0 * z0)), wd0])

    def resid(x):
        return _vp_solve(tau, y, np.exp(x[0]), x[1])[1]

    sol = optimize.least_squares(resid, x0, x_scale=np.array([1.0, 0.01 * wd0]),
                                 xtol=1e-12, ftol=1e-12, gtol=1e-12)
    sigma, wd = float(np.exp(sol.x[0])), float(sol.x[1])
    rho = 0.0
    if coulomb:
        def resid_c(x):
            return _vp_solve(tau, y, np.exp(x[0]), x[1], x[2])[1]
        lo = np.array([-np.inf, 0.5 * wd, 0.0])
        hi = np.array([np.inf, 2.0 * wd, 0.99])
        best = None
        for r0 in (1e-3, 0.05, 0.2):                  # a few starts: the cost is not convex
            s = optimize.least_squares(resid_c, np.array([np.log(sigma), wd, r0]), bounds=(lo, hi),
                                       x_scale=np.array([1.0, 0.01 * wd, 0.01]),
                                       xtol=1e-12, ftol=1e-12, gtol=1e-12)
            if best is None or s.cost < best.cost:
                best = s
        if best.cost < sol.cost:
            sigma, wd, rho = float(np.exp(best.x[0])), float(best.x[1]), float(best.x[2])
    (c, a, b), r = _vp_solve(tau, y, sigma, wd, rho)
    amp = float(np.hypot(a, b))
    out = {'offset': float(c), 'amplitude': amp,
           'phase': float(np.arctan2(b, a)), 'sigma': sigma, 'omega_d': wd,
           'rms_residual': float(np.sqrt(np.mean(r ** 2))), 't_start': float(t0),
           't_end': float(t[-1]), 'n_samples': int(t.size)}
    if coulomb:
        out['rho'] = rho
        out['beta'] = rho * amp * sigma
    return out


@dataclass
class StepIdResult:
    """Eqs 5.1-5.6 applied to one record: log decrement ``delta``, ``zeta``, ``omega_d``,
    ``omega_n`` [rad/s], the joint's ``kj`` [N m/rad] and ``dj`` [N m s/rad] for the given
    ``Jl``; the overshoots x1, x2 at t1, t2 (from the final value, or the acceleration's
    offset); the source and method; for the fit, its offset (final value / acceleration
    offset) and RMS residual."""
    delta: float
    zeta: float
    omega_d: float
    omega_n: float
    kj: float
    dj: float
    Jl: float
    x1: float
    x2: float
    t1: float
    t2: float
    source: str
    method: str
    offset: float
    rms_residual: float = float('nan')
    coulomb: float = float('nan')       # 'fit_coulomb', position source: F_c [N m], load side

    @property
    def f_d(self) -> float:
        """Damped frequency [Hz]."""
        return self.omega_d / TWO_PI


def identify_from_step(t, y, Jl: float, source: str = 'position', method: str = 'fit',
                       t_start=None, t_end=None, final_value=None, f_range=None) -> StepIdResult:
    """k_j and d_j of one joint from its load-side response y(t) to a motor-side step (sec 5.3).
    ``source`` 'position' (load angle) or 'acceleration' (load-side acceleration, any scale and
    offset); ``method`` 'fit', 'peaks' or 'fit_coulomb' (module docstring); ``t_start``: where
    the free decay begins (the end of the motor's move; default the first sample), ``t_end`` the
    end of the window. For the peaks method ``final_value`` is the level the overshoots are
    measured from (default: the mean of the last fifth of the window for a position, 0 for an
    acceleration: pass the offset if the signal has one). ``f_range``: the fit's search band for
    the damped frequency [Hz] (:func:`fit_damped_sinusoid`)."""
    if source not in SOURCES:
        raise ValueError(f'source must be one of {list(SOURCES)}, got {source!r}')
    if method not in METHODS:
        raise ValueError(f'method must be one of {list(METHODS)}, got {method!r}')
    Jl = _pos('Jl', Jl)
    if method in ('fit', 'fit_coulomb'):
        fit = fit_damped_sinusoid(t, y, t_start, t_end, coulomb=method == 'fit_coulomb',
                                  f_range=f_range)
        sigma, wd, phi, amp = fit['sigma'], fit['omega_d'], fit['phase'], fit['amplitude']
        # extrema of exp(-sigma tau) cos(wd tau + phi): tan(wd tau + phi) = -sigma / wd
        k = np.ceil((phi + np.arctan2(sigma, wd)) / np.pi)
        tau1 = (k * np.pi - np.arctan2(sigma, wd) - phi) / wd
        td = TWO_PI / wd
        x1 = amp * np.exp(-sigma * tau1) * np.cos(wd * tau1 + phi)
        x2 = x1 * np.exp(-sigma * td)
        t1 = fit['t_start'] + tau1
        delta = sigma * td
        zeta = delta / np.hypot(TWO_PI, delta)
        ld = {'delta': float(delta), 'zeta': float(zeta), 'omega_d': wd,
              'omega_n': float(wd / np.sqrt(1 - zeta ** 2))}
        x1, x2, t1, t2 = float(x1), float(x2), float(t1), float(t1 + td)
        offset, rms = fit['offset'], fit['rms_residual']
        fc = float(np.pi * Jl * ld['omega_n'] * fit['beta'] / 2) \
            if method == 'fit_coulomb' and source == 'position' else float('nan')
    else:
        fc = float('nan')
        if final_value is None:
            if source == 'acceleration':
                final_value = 0.0
            else:
                _, yy, _ = _series(t, y, t_start, t_end)
                final_value = float(np.mean(yy[-max(1, yy.size // 5):]))
        x1, x2, t1, t2 = overshoot_peaks(t, y, float(final_value), t_start, t_end)
        ld = log_decrement(x1, x2, t1, t2)
        offset, rms = float(final_value), float('nan')
    kj, dj = joint_parameters(ld['delta'], ld['omega_d'], Jl)
    return StepIdResult(ld['delta'], ld['zeta'], ld['omega_d'], ld['omega_n'], kj, dj, Jl,
                        x1, x2, t1, t2, source, method, offset, rms, fc)
