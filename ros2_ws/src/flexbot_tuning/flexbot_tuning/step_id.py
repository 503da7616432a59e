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

Methods (``method``):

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
* ``'ode'``: the load side's ODE itself, J_l x'' = k_j (u - x) + d_j u' - (d_j + D_l) x' -
  F_c tanh(x' / v_s) (eq 2.9 with the simulator's and the nominal model's tanh-smoothed
  Coulomb friction, v_s ``coulomb_velocity``; u the motor's motion below, 0 when not given),
  integrated from a fitted state (x0, v0) at t_start (:func:`simulate_load`, classical
  Runge-Kutta at the samples) and fitted as an output error with (sigma, omega_d, F_c, x0, v0)
  (:func:`fit_load_ode`, started from 'fit_coulomb').  The envelope averages the friction over
  a cycle and holds while F_c is small against the spring torque k_j A; where it is not (J2 on
  the stack rings at 0.6 mrad, F_c / (k_j A) = 5 %, and as the amplitude falls the tanh's
  viscous slope F_c / v_s = 3000 N m s/rad takes over) the envelope read d_2 x2.2 even with
  the motor's motion in, the ODE +7 %.  F_c from both sources.

The motor as it moved, and the load side's own damping (``motor``, ``load_damping``)
------------------------------------------------------------------------------------
Eqs 5.1-5.6 take the motor as held still after the move and the reducer as the only damper.  On
the load side of eq 2.9 (J_l theta_l'' = k_j (theta_m/N - theta_l) + d_j (theta_m'/N -
theta_l') - D_l theta_l' - f_c) the decay after the move then has

    J_l s^2 + (d_j + D_l) s + k_j = 0,   sigma = (d_j + D_l) / (2 J_l),

so eq 5.6 reads d_j + D_l, the load side's viscous friction D_l included.  And the motor is not
held still: the ILC of sec 5.4 makes the motor follow its reference only up to a residual
(J1 on the stack: 0.4 % of the load's ringing, 83 deg ahead of it), and the load, resonant,
answers that residual at its own frequency.  Whatever the servo's gains, its feedback and the
learned feedforward only reach the load through the motor's angle, which the encoder measures;
so with ``motor`` (theta_m / N, load side, at the samples of ``t``) the fit models the record as
the free decay plus the load's response to the motor's measured motion after t_start,

    y = c + env(tau) (a cos(omega_d tau) - b sin(omega_d tau)) + g [G_y(s)] (theta_m/N - theta_m(t_start)/N),
    G(s) = (d_j s + k_j) / (J_l s^2 + (d_j + D_l) s + k_j)   (position; acceleration: s^2 G),

G's poles the fitted sigma +- j omega_d, k_j = J_l (sigma^2 + omega_d^2), d_j + D_l = 2 sigma J_l,
its zero with d_j = 2 sigma J_l - D_l (zero state at t_start: the free decay's amplitude and
phase take the state there), ``scale`` g the record's units per load radian (1 for the
position; the lever arm r for the IMU's tangential acceleration).  (sigma, omega_d) and rho
are still the nonlinear parameters of the variable projection, G's response being
recomputed for each (a first-order-hold discretisation at the record's sample time, the
acceleration from the ODE itself, not by differencing).  Then ``load_damping`` (D_l of the
nominal model) is subtracted: d_j = 2 sigma J_l - D_l (``StepIdResult.d_decay`` keeps
2 sigma J_l).  On J1 on the stack (seed 0) the measured motor residual took 2 sigma J_l from
189 to 174 N m s/rad and the residual RMS from 5.6e-5 to 1.9e-5 rad.  Unlike a model of the
closed loop from the gains (whose pole near 9.5 Hz the ILC's feedforward does not show: with the
motor following its reference the load decays at the zeros of theta_m / u, the antiresonance),
this needs neither the gains nor the motor side's parameters, and it holds for the plain step
(no ILC) too, where the motor moves a lot (a sampled two-mass loop under Table 3.1's gains in
the tests: eq 5.6 x8.6, the motor-driven fit exact).

No rclpy here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import optimize, signal

from .checks import positive as _pos

__all__ = ['StepIdResult', 'log_decrement', 'joint_parameters', 'overshoot_peaks',
           'fit_damped_sinusoid', 'identify_from_step', 'motor_drive', 'driven_response',
           'SOURCES', 'METHODS', 'OUTPUTS']

SOURCES = ('position', 'acceleration')
METHODS = ('fit', 'peaks', 'fit_coulomb', 'ode')
TWO_PI = 2.0 * np.pi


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


OUTPUTS = ('position', 'acceleration')


def motor_drive(motor, load_damping: float = 0.0, scale: float = 1.0,
                output: str = 'position') -> dict:
    """The ``drive`` of :func:`fit_damped_sinusoid` (module docstring, "The motor as it moved"):
    ``motor`` theta_m / N [rad, load side] at the record's samples, ``load_damping`` D_l [N m
    s/rad] (the nominal model's; it sets G's zero d_j = 2 sigma J_l - D_l), ``scale`` the
    record's units per load radian (per rad/s^2 for an acceleration), ``output`` 'position'
    or 'acceleration'.  ValueError on bad input."""
    u = np.asarray(motor, dtype=float)
    if u.ndim != 1 or u.size < 3 or not np.all(np.isfinite(u)):
        raise ValueError(f'motor must be a finite 1-D series of at least 3 samples, got shape '
                         f'{u.shape}')
    try:
        dl, g = float(load_damping), float(scale)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'load_damping and scale must be numbers, got {load_damping!r}, '
                         f'{scale!r}') from exc
    if not (np.isfinite(dl) and dl >= 0):
        raise ValueError(f'load_damping must be finite and >= 0, got {load_damping!r}')
    if not (np.isfinite(g) and g != 0):
        raise ValueError(f'scale must be finite and non-zero, got {scale!r}')
    if output not in OUTPUTS:
        raise ValueError(f'output must be one of {list(OUTPUTS)}, got {output!r}')
    return {'motor': u, 'load_damping': dl, 'scale': g, 'output': output}


def _foh_first_order(u, h, pole, residue):
    """r / (s - p) on u linear between the samples (h apart), zero state: exactly
    y[n+1] = e^(p h) y[n] + r ((I0 - I1/h) u[n] + I1/h u[n+1]), I0 = (e^(p h) - 1) / p,
    I1 = (e^(p h) - 1 - p h) / p^2 (complex p, r)."""
    E = np.exp(pole * h)
    i0 = (E - 1.0) / pole
    i1 = (E - 1.0 - pole * h) / pole ** 2
    return signal.lfilter([residue * i1 / h, residue * (i0 - i1 / h)], [1.0, -E],
                          u.astype(complex))


def driven_response(tau, u, Jl, sigma, wd, load_damping=0.0, output='position'):
    """The load's response to the motor's motion u = theta_m/N - theta_m(t_start)/N [rad] from a
    zero state at tau = 0 (module docstring): G(s) = (d s + k) / (J_l s^2 + c s + k), c =
    2 sigma J_l, k = J_l (sigma^2 + omega_d^2), d = max(c - D_l, 0), exact for u linear between
    the samples (first-order hold; G = 2 Re r / (s - p), p = -sigma + j omega_d, r = (d p + k) /
    (J_l (p - conj p))); ``output`` 'acceleration' gives s^2 G u from the ODE,
    (d u' + k u - c x' - k x) / J_l with x = G u, x' = s G u = (d / J_l) u + 2 Re p r / (s - p)
    u (u' by central differences)."""
    h = float(tau[1] - tau[0])
    c = 2.0 * sigma * Jl
    k = Jl * (sigma * sigma + wd * wd)
    d = max(c - float(load_damping), 0.0)
    p = complex(-sigma, wd)
    r = (d * p + k) / (Jl * 2j * wd)
    x = 2.0 * _foh_first_order(u, h, p, r).real
    if output == 'position':
        return x
    xv = d / Jl * u + 2.0 * _foh_first_order(u, h, p, p * r).real
    du = np.gradient(u, h)
    return (d * du + k * u - c * xv - k * x) / Jl


def _start(tau, y, f_range, h):
    """(log sigma, omega_d) to start from: omega_d at the peak of the zero-padded Hann spectrum
    (within ``f_range``), sigma the best of a grid of damping ratios."""
    yd = y - y.mean()
    nfft = 16 * int(2 ** np.ceil(np.log2(tau.size)))
    spec = np.abs(np.fft.rfft(yd * np.hanning(tau.size), nfft))
    freqs = np.fft.rfftfreq(nfft, h)
    spec[freqs < 1.5 / (tau[-1] - tau[0])] = 0.0           # below 1.5 cycles in the window
    if f_range is not None:
        spec[(freqs < float(f_range[0])) | (freqs > float(f_range[1]))] = 0.0
    wd0 = TWO_PI * freqs[int(np.argmax(spec))]
    if wd0 <= 0:
        raise ValueError('no oscillation found in the record')
    zetas = np.geomspace(1e-3, 0.5, 40)
    costs = [np.sum(_vp_solve(tau, y, z * wd0 / np.sqrt(1 - z * z), wd0)[1] ** 2)
             for z in zetas]
    z0 = zetas[int(np.argmin(costs))]
    return np.array([np.log(z0 * wd0 / np.sqrt(1 - z0 * z0)), wd0])


def fit_damped_sinusoid(t, y, t_start=None, t_end=None, coulomb: bool = False,
                        f_range=None, drive=None, Jl=None) -> dict:
    """Fit y = c + exp(-sigma tau) (a cos(omega_d tau) - b sin(omega_d tau)), tau = t - t_start,
    to the samples in [t_start, t_end] (variable projection: scipy.optimize.least_squares over
    log sigma and omega_d, the linear c, a, b inside).  Start: omega_d at the peak of the
    zero-padded Hann spectrum, sigma the best of a grid of damping ratios.  Returns c, amplitude
    A = |a + j b|, phase phi (y - c = A exp(-sigma tau) cos(omega_d tau + phi)), sigma, omega_d,
    the RMS residual and the fitted window.  ``coulomb``: the envelope with a Coulomb friction
    (module docstring, 'fit_coulomb'), started from the plain fit; adds 'rho' and 'beta' (the
    envelope's straight-line decrement rate [units of y per s]).  ``f_range`` (f_lo, f_hi) [Hz]:
    where the start's spectral peak is looked for (default: everywhere; an IMU record holds
    other modes and noise above the joint's).  ``drive`` (:func:`motor_drive`, with ``Jl``):
    the record also holds the load's response to the motor's measured motion (module
    docstring), subtracted for each (sigma, omega_d); 'driven' in the result is then True and
    'drive_rms' the RMS of that response over the window."""
    tt = np.asarray(t, dtype=float)
    if drive is not None:
        u_all = drive['motor']
        if u_all.shape != np.shape(tt):
            raise ValueError(f'motor must have the samples of t ({np.shape(tt)}), got '
                             f'{u_all.shape}')
        Jl = _pos('Jl', Jl)
    t, y, t0 = _series(t, y, t_start, t_end)
    if t.size < 16:
        raise ValueError(f'the fit needs at least 16 samples after t_start, got {t.size}')
    tau = t - t0
    h = t[1] - t[0]
    if drive is None:
        def forced(_x):
            return 0.0
    else:
        t_end_ = tt[-1] if t_end is None else float(t_end)
        u = u_all[(tt >= t0) & (tt <= t_end_)]
        u = u - u[0]

        def forced(x):
            return drive['scale'] * driven_response(tau, u, Jl, np.exp(x[0]), x[1],
                                                    drive['load_damping'], drive['output'])
    x0 = _start(tau, y, f_range, h)
    if drive is not None:
        # a few passes of "fit the record less the motor's share" for a start near the load's
        # own mode (the plain step's record is mostly the motor's share)
        for _ in range(4):
            x0 = optimize.least_squares(
                lambda x, yr=y - forced(x0): _vp_solve(tau, yr, np.exp(x[0]), x[1])[1],
                _start(tau, y - forced(x0), f_range, h), x_scale=np.array([1.0, 0.01 * x0[1]]),
                xtol=1e-10, ftol=1e-10, gtol=1e-10).x
    wd0 = x0[1]

    def resid(x):
        return _vp_solve(tau, y - forced(x), np.exp(x[0]), x[1])[1]

    sol = optimize.least_squares(resid, x0, x_scale=np.array([1.0, 0.01 * wd0]),
                                 xtol=1e-12, ftol=1e-12, gtol=1e-12)
    # cos is even: the fit may land on -omega_d (b's sign flips with it); the same curve
    sigma, wd = float(np.exp(sol.x[0])), abs(float(sol.x[1]))
    if not (np.isfinite(sigma) and wd > 0):
        raise ValueError(f'the fit found no oscillation (sigma {sigma:.3g}, omega_d {wd:.3g})')
    rho = 0.0
    if coulomb:
        def resid_c(x):
            return _vp_solve(tau, y - forced(x), np.exp(x[0]), x[1], x[2])[1]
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
    yf = forced(np.array([np.log(sigma), wd]))
    (c, a, b), r = _vp_solve(tau, y - yf, sigma, wd, rho)
    amp = float(np.hypot(a, b))
    out = {'offset': float(c), 'amplitude': amp,
           'phase': float(np.arctan2(b, a)), 'sigma': sigma, 'omega_d': wd,
           'rms_residual': float(np.sqrt(np.mean(r ** 2))), 't_start': float(t0),
           't_end': float(t[-1]), 'n_samples': int(t.size), 'driven': drive is not None,
           'drive_rms': float(np.sqrt(np.mean(np.square(yf)))) if drive is not None else 0.0}
    if coulomb:
        out['rho'] = rho
        out['beta'] = rho * amp * sigma
    return out


def simulate_load(tau, u, du, Jl, sigma, wd, coulomb, x0, v0, load_damping, coulomb_velocity,
                  output='position'):
    """Eq 2.9's load side of one joint driven by the motor (method 'ode', module docstring):
    J_l x'' = k_j (u - x) + d_j u' - (d_j + D_l) x' - F_c tanh(x' / v_s), x the load's
    deviation from its rest under the constant torques (gravity), u = theta_m/N - its value at
    tau = 0 with u' given, k_j = J_l (sigma^2 + omega_d^2), d_j + D_l = 2 sigma J_l, from
    (x0, v0) at tau = 0; classical Runge-Kutta at the samples (u, u' linear between them).
    Returns x (``output`` 'position') or x'' ('acceleration')."""
    h = float(tau[1] - tau[0])
    c = 2.0 * sigma * Jl
    k = Jl * (sigma * sigma + wd * wd)
    d = max(c - float(load_damping), 0.0)
    fc, ivs, ij = float(coulomb), 1.0 / float(coulomb_velocity), 1.0 / Jl
    n = len(tau)
    uu, dd = [float(v) for v in u], [float(v) for v in du]
    um = [0.5 * (a + b) for a, b in zip(uu[:-1], uu[1:])]
    dm = [0.5 * (a + b) for a, b in zip(dd[:-1], dd[1:])]
    tanh = math.tanh
    x, v = float(x0), float(v0)
    xs = [0.0] * n
    acc = [0.0] * n

    def f(ui, dui, x, v):
        return (k * (ui - x) + d * dui - c * v - fc * tanh(v * ivs)) * ij
    for i in range(n):
        a1 = f(uu[i], dd[i], x, v)
        xs[i], acc[i] = x, a1
        if i == n - 1:
            break
        x2, v2 = x + 0.5 * h * v, v + 0.5 * h * a1
        a2 = f(um[i], dm[i], x2, v2)
        x3, v3 = x + 0.5 * h * v2, v + 0.5 * h * a2
        a3 = f(um[i], dm[i], x3, v3)
        x4, v4 = x + h * v3, v + h * a3
        a4 = f(uu[i + 1], dd[i + 1], x4, v4)
        x, v = x + h / 6 * (v + 2 * v2 + 2 * v3 + v4), v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
    return np.asarray(xs if output == 'position' else acc)


def fit_load_ode(t, y, Jl, t_start=None, t_end=None, output='position', motor=None,
                 load_damping=0.0, scale=1.0, coulomb_velocity=None, f_range=None) -> dict:
    """Method 'ode' (module docstring): the record as c + g :func:`simulate_load` over the
    window (output error; c the offset, g = ``scale`` the record's units per load radian), its
    (sigma, omega_d, F_c, x0, v0) by scipy.optimize.least_squares (F_c >= 0), started from the
    'fit_coulomb' envelope (with the motor's motion when given): its sigma, omega_d, its
    Coulomb decrement as F_c and its amplitude and phase at t_start as the state.  ``motor``
    theta_m / N at the samples of ``t`` (None: held still); ``coulomb_velocity`` v_s [rad/s]
    of the tanh (the nominal model's).  Returns sigma, omega_d, coulomb (F_c [N m]), offset,
    rms_residual, the window and 'start' (the envelope fit)."""
    vs = _pos('coulomb_velocity', coulomb_velocity)
    Jl = _pos('Jl', Jl)
    tt = np.asarray(t, dtype=float)
    u_all = np.zeros(tt.shape) if motor is None else np.asarray(motor, dtype=float)
    drive = motor_drive(u_all, load_damping, scale, output)
    start = fit_damped_sinusoid(t, y, t_start, t_end, coulomb=True, f_range=f_range,
                                drive=drive if motor is not None else None, Jl=Jl)
    tw, yw, t0 = _series(t, y, t_start, t_end)
    tau = tw - t0
    u = u_all[(tt >= t0) & (tt <= tw[-1])]
    u = u - u[0]
    h = tau[1] - tau[0]
    du = np.gradient(u, h)
    sig0, wd0 = start['sigma'], start['omega_d']
    wn2 = sig0 * sig0 + wd0 * wd0
    g = float(scale)
    # the envelope's free part at t_start: (1 - rho) a, its rate -sigma a - (1 - rho) b omega_d
    amp, ph, rho = start['amplitude'], start['phase'], start.get('rho', 0.0)
    a, b = amp * np.cos(ph), amp * np.sin(ph)
    y0, dy0 = (1 - rho) * a, -sig0 * a - (1 - rho) * b * wd0
    if output == 'position':
        x0, v0 = y0 / g, dy0 / g
    else:
        x0, v0 = -y0 / (g * wn2), -dy0 / (g * wn2)
    # the envelope's Coulomb decrement beta as F_c (module docstring; for an acceleration
    # beta is omega_n^2 times the position's)
    fc0 = abs(np.pi * Jl * np.sqrt(wn2) * start.get('beta', 0.0) / (2 * g))
    if output == 'acceleration':
        fc0 /= wn2
    cs = max(abs(x0), 1e-9)

    def resid(p):
        r = yw - g * simulate_load(tau, u, du, Jl, np.exp(p[0]), p[1], p[2], p[3], p[4],
                                   load_damping, vs, output)
        return r - r.mean()
    x_init = np.array([np.log(sig0), wd0, fc0, x0, v0])
    lo = np.array([-np.inf, 0.5 * wd0, 0.0, -np.inf, -np.inf])
    hi = np.array([np.inf, 2.0 * wd0, np.inf, np.inf, np.inf])
    sol = optimize.least_squares(resid, np.clip(x_init, lo + 1e-12, hi - 1e-12),
                                 bounds=(lo, hi),
                                 x_scale=np.array([1.0, 0.01 * wd0, max(fc0, 1.0), cs,
                                                   cs * np.sqrt(wn2)]),
                                 xtol=1e-10, ftol=1e-10, gtol=1e-10)
    r = sol.fun
    sim = g * simulate_load(tau, u, du, Jl, np.exp(sol.x[0]), sol.x[1], sol.x[2], sol.x[3],
                            sol.x[4], load_damping, vs, output)
    return {'sigma': float(np.exp(sol.x[0])), 'omega_d': float(sol.x[1]),
            'coulomb': float(sol.x[2]), 'x0': float(sol.x[3]), 'v0': float(sol.x[4]),
            'offset': float(np.mean(yw - sim)), 'rms_residual': float(np.sqrt(np.mean(r ** 2))),
            't_start': float(t0), 't_end': float(tw[-1]), 'n_samples': int(tw.size),
            'start': start, 'nfev': int(sol.nfev)}


@dataclass
class StepIdResult:
    """Eqs 5.1-5.6 applied to one record: log decrement ``delta``, ``zeta``, ``omega_d``,
    ``omega_n`` [rad/s], the joint's ``kj`` [N m/rad] and ``dj`` [N m s/rad] for the given
    ``Jl``; the overshoots x1, x2 at t1, t2 (from the final value, or the acceleration's
    offset); the source and method; for the fit, its offset (final value / acceleration
    offset) and RMS residual.  ``dj`` is the reducer's damping: eq 5.6's ``d_decay`` (2 sigma
    J_l, the decay's whole damping) less ``load_damping`` (D_l, module docstring; 0 when none
    was given); ``driven``: the fit modelled the motor's measured motion (module docstring),
    ``drive_rms`` the RMS of the load's response to it over the window [units of y]."""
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
    d_decay: float = float('nan')       # eq 5.6: 2 sigma J_l = d_j + D_l
    load_damping: float = 0.0           # the D_l subtracted from d_decay
    driven: bool = False
    drive_rms: float = 0.0

    @property
    def f_d(self) -> float:
        """Damped frequency [Hz]."""
        return self.omega_d / TWO_PI


def identify_from_step(t, y, Jl: float, source: str = 'position', method: str = 'fit',
                       t_start=None, t_end=None, final_value=None, f_range=None, motor=None,
                       load_damping: float = 0.0, scale: float = 1.0,
                       coulomb_velocity=None) -> StepIdResult:
    """k_j and d_j of one joint from its load-side response y(t) to a motor-side step (sec 5.3).
    ``source`` 'position' (load angle) or 'acceleration' (load-side acceleration, any scale and
    offset); ``method`` 'fit', 'peaks' or 'fit_coulomb' (module docstring); ``t_start``: where
    the free decay begins (the end of the motor's move; default the first sample), ``t_end`` the
    end of the window. For the peaks method ``final_value`` is the level the overshoots are
    measured from (default: the mean of the last fifth of the window for a position, 0 for an
    acceleration: pass the offset if the signal has one). ``f_range``: the fit's search band for
    the damped frequency [Hz] (:func:`fit_damped_sinusoid`).  ``motor``: theta_m / N [rad, load
    side] at the samples of ``t``: the fit models the load's response to the motor's measured
    motion (module docstring, a fit method only; ``scale`` the record's units per load radian
    (rad/s^2 for an acceleration), e.g. the IMU's lever arm); ``load_damping`` D_l [N m s/rad]
    (the nominal model's) is subtracted from eq 5.6's damping (and sets G's zero).  Method
    'ode' needs ``coulomb_velocity`` (v_s of the friction's tanh, the nominal model's) and
    takes ``motor`` and ``scale`` the same way (:func:`fit_load_ode`); its F_c comes from both
    sources."""
    if source not in SOURCES:
        raise ValueError(f'source must be one of {list(SOURCES)}, got {source!r}')
    if method not in METHODS:
        raise ValueError(f'method must be one of {list(METHODS)}, got {method!r}')
    Jl = _pos('Jl', Jl)
    drive = None
    if motor is not None:
        if method == 'peaks':
            raise ValueError("the motor's motion is modelled by a fit method ('fit' or "
                             "'fit_coulomb'), not by 'peaks'")
        drive = motor_drive(motor, load_damping, scale, source)
    else:
        motor_drive(np.zeros(3), load_damping, scale)           # the same checks
    load_damping = float(load_damping)
    drive_rms = 0.0
    if method in ('fit', 'fit_coulomb', 'ode'):
        if method == 'ode':
            if coulomb_velocity is None:
                raise ValueError("method 'ode' needs coulomb_velocity (v_s of the friction's "
                                 "tanh, the nominal model's)")
            ode = fit_load_ode(t, y, Jl, t_start, t_end, source, motor, load_damping, scale,
                               coulomb_velocity, f_range)
            # the extrema below from the envelope that started it, at the ODE's sigma, omega_d
            fit = dict(ode['start'], sigma=ode['sigma'], omega_d=ode['omega_d'],
                       offset=ode['offset'], rms_residual=ode['rms_residual'])
        else:
            fit = fit_damped_sinusoid(t, y, t_start, t_end, coulomb=method == 'fit_coulomb',
                                      f_range=f_range, drive=drive, Jl=Jl)
        drive_rms = fit['drive_rms']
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
        if method == 'ode':
            fc = ode['coulomb']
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
    kj, d_decay = joint_parameters(ld['delta'], ld['omega_d'], Jl)
    return StepIdResult(ld['delta'], ld['zeta'], ld['omega_d'], ld['omega_n'], kj,
                        d_decay - load_damping, Jl, x1, x2, t1, t2, source, method, offset, rms,
                        fc, d_decay, load_damping, drive is not None, drive_rms)
