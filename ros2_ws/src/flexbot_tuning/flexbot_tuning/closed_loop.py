"""Open-loop plant from a closed-loop identification record (dissertation eqs 2.13-2.20).

The loop during identification (Fig 2.7, flexbot_control.servo_core identification mode), per
sample k of the servo (period dt), in deviations from the held posture:

    u_k = u_ref,k - C(q) theta_m,k          (negative feedback; u_ff only holds gravity)

u_ref is the injected excitation, theta_m,k the encoder position the servo used at sample k and
C(z) the sampled P-PI cascade of eq 2.12 as flexbot_control.cascade.PPICascade runs it with the
encoders' backward-difference velocity (flexbot_description.linearize.discrete_pid_tf):

    C(z) = (K_v + K_i dt/2 (z + 1)/(z - 1)) (K_p + (1 - z^-1)/dt),   Table 2.1: K_i = 0.

The torque u_k is held over [t_k, t_k+1] (ZOH), so the plant seen at the samples is the
ZOH-equivalent P(z) of eq 2.3 (theta_m/u), and the measured closed loop is (eq 2.13, sampled)

    G_cl(z) = theta_m / u_ref = P / (1 + P C)   =>   P = G_cl / (1 - G_cl C).

**Which G_cl**: from the injected u_ref to the encoder POSITION theta_m.  The encoders' velocity
record is v = D(z) theta_m with D(z) = (1 - z^-1)/dt, so a closed loop measured to the velocity,
G_cl,v = D G_cl, is divided by D first, and the open-loop velocity response u -> v is D P
(:func:`open_loop` with ``output='velocity_bd'``).  frf.sampled_to_continuous then turns P or
D P into the continuous G(j w) of eq 2.3 / eq 2.7 by removing the hold (and the difference).

**Delays**: a torque applied ``delay_samples`` samples after the servo computed it delays
u_ref and the feedback alike, so the formula returns z^-d P; :func:`open_loop` multiplies it back
by z^d.  The lockstep simulator has d = 0 (the ZOH is already in P).

**Sign ambiguity of eqs 2.17-2.18**: the dissertation converts the toolbox's magnitude and
phase to the real and imaginary parts alpha, beta of G_cl through tan(angle G_cl) and
alpha = sqrt(|G_cl|^2 / (1 + tan^2)).  tan has period 180 deg, so a phase phi and phi +- 180 deg
give the same tan, and the square root always returns alpha >= 0: for a phase beyond +-90 deg
(the closed loop theta_m/u_ref starts near -180 deg, a double integrator, and passes through
every quadrant at the resonances) both signs come out wrong unless they are reassigned by hand
("one needs to be careful when assigning the signs").  Here G_cl is complex from the start
(the estimators of flexbot_tuning.frf return complex phasors; from a magnitude and phase it is
|G_cl| exp(j phi), whose cos and sin carry the quadrant), and eqs 2.19-2.20's two real
equations are the complex division G_cl / (1 - G_cl C) itself: no quadrant is ever lost.
:func:`open_loop_real_imag` writes those two real equations out, as eqs 2.14-2.20 do.

A cross-check that needs no controller model: with the applied torque u recorded too, the
two-stage (joint input-output) estimate P = (theta_m/u_ref) / (u/u_ref)
(:func:`open_loop_indirect`).

No rclpy here.
"""
from __future__ import annotations

import numpy as np

from flexbot_control.cascade import identification_gains
from flexbot_description.linearize import discrete_pid_tf, joint_index

__all__ = ['controller_frf', 'identification_controller_frf', 'open_loop', 'closed_loop',
           'open_loop_real_imag', 'open_loop_indirect', 'OUTPUTS']

OUTPUTS = ('position', 'velocity_bd')


def _freqs(f, dt):
    f = np.asarray(f, dtype=float)
    if f.ndim != 1 or f.size == 0:
        raise ValueError(f'f must be a non-empty 1-D array of frequencies [Hz], got shape '
                         f'{f.shape}')
    if not np.all(np.isfinite(f)) or np.any(f <= 0) or np.any(f >= 0.5 / dt):
        raise ValueError(f'f must be finite, > 0 and below the Nyquist frequency '
                         f'{0.5 / dt:g} Hz')
    return f


def _dt(dt):
    try:
        dt = float(dt)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'dt must be a number of seconds, got {dt!r}') from exc
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f'dt must be finite and > 0, got {dt!r}')
    return dt


def _complex(name, x, n=None):
    x = np.asarray(x, dtype=complex)
    if x.ndim != 1 or (n is not None and x.size != n):
        raise ValueError(f'{name} must be a 1-D array' + (f' of {n} values' if n else '') +
                         f', got shape {x.shape}')
    if not np.all(np.isfinite(x)):
        raise ValueError(f'{name} has non-finite values')
    return x


def controller_frf(f, Kp: float, Kv: float, Ki: float, dt: float) -> np.ndarray:
    """C(e^{j w dt}) of the sampled cascade (eq 2.12 as the servo runs it, backward-difference
    velocity, trapezoidal integrator): flexbot_description.linearize.discrete_pid_tf evaluated
    on the unit circle at the frequencies f [Hz].  Motor position error -> feedback torque."""
    dt = _dt(dt)
    f = _freqs(f, dt)
    c = discrete_pid_tf(Kp, Kv, Ki, dt)          # validates the gains (ValueError)
    return np.asarray(c(np.exp(2j * np.pi * f * dt)), dtype=complex).reshape(-1)


def identification_controller_frf(f, joint, dt: float) -> np.ndarray:
    """C(e^{j w dt}) with the Table 2.1 gains of the joint under identification (its own
    K_p, K_v on the diagonal of Table 2.1, K_i = 0): flexbot_control.cascade.
    identification_gains.  ``joint``: 0..5 or 'joint_1'..'joint_6'."""
    j = joint_index(joint)
    g = identification_gains(j)
    return controller_frf(f, g['kp'][j], g['kv'][j], g['ki'][j], dt)


def _bd(f, dt):
    return (1.0 - np.exp(-2j * np.pi * f * dt)) / dt


def open_loop(f, G_cl, C, dt: float, output: str = 'position',
              delay_samples: int = 0) -> np.ndarray:
    """Sampled open-loop plant from the measured closed loop (eq 2.13 solved for G, complex).

    ``G_cl``: the measured u_ref -> theta_m (``output='position'``) or u_ref -> backward-
    difference velocity (``'velocity_bd'``) at f [Hz]; ``C``: the controller's response on the
    unit circle (:func:`controller_frf`), acting on theta_m with u = u_ref - C theta_m.
    Returns the plant u -> the same output: P = G_cl / (1 - G_cl C) for the position; for the
    velocity D P with P from G_cl / D, D = (1 - e^{-j w dt}) / dt.  ``delay_samples`` d >= 0:
    the whole-sample delay of the torque, removed (times e^{j w d dt})."""
    dt = _dt(dt)
    f = _freqs(f, dt)
    G_cl = _complex('G_cl', G_cl, f.size)
    C = _complex('C', C, f.size)
    if output not in OUTPUTS:
        raise ValueError(f'output must be one of {list(OUTPUTS)}, got {output!r}')
    if isinstance(delay_samples, (bool, np.bool_)) or not isinstance(delay_samples,
                                                                     (int, np.integer)) \
            or delay_samples < 0:
        raise ValueError(f'delay_samples must be an integer >= 0, got {delay_samples!r}')
    g = G_cl / _bd(f, dt) if output == 'velocity_bd' else G_cl
    den = 1.0 - g * C
    if np.any(np.abs(den) < 1e-12):
        k = int(np.argmin(np.abs(den)))
        raise ValueError(f'1 - G_cl C vanishes at {f[k]:g} Hz: the closed-loop data are '
                         'inconsistent with the controller (G_cl C = 1 means an infinite plant)')
    P = g / den * np.exp(2j * np.pi * f * dt * int(delay_samples))
    return P * _bd(f, dt) if output == 'velocity_bd' else P


def closed_loop(G, C) -> np.ndarray:
    """Eq 2.13: G_cl = G / (1 + G C) for plant and controller responses at the same
    frequencies (the inverse of :func:`open_loop` for the position output, no delay)."""
    G = _complex('G', G)
    C = _complex('C', C, G.size)
    return G / (1.0 + G * C)


def open_loop_real_imag(alpha, beta, sigma, gamma):
    """Eqs 2.14-2.20 as the dissertation writes them: G_cl = alpha + j beta (2.14),
    C = sigma + j gamma (2.19), G = x + j y (2.20); eq 2.13 rearranged, G (1 - G_cl C) = G_cl,
    split into real and imaginary parts is the 2 x 2 real system

        [p  -q] [x]   [alpha]
        [q   p] [y] = [beta ],   p = 1 - (alpha sigma - beta gamma),
                                  q = -(alpha gamma + beta sigma),

    solved here (Cramer's rule, vectorised).  Returns (x, y).  The result equals the complex
    division of :func:`open_loop`; alpha and beta must come with their signs (see the module
    note on eqs 2.17-2.18)."""
    a, b, s, g = (np.asarray(v, dtype=float) for v in (alpha, beta, sigma, gamma))
    try:
        a, b, s, g = np.broadcast_arrays(a, b, s, g)
    except ValueError as exc:
        raise ValueError('alpha, beta, sigma, gamma must have matching shapes') from exc
    if not all(np.all(np.isfinite(v)) for v in (a, b, s, g)):
        raise ValueError('alpha, beta, sigma, gamma must be finite')
    p = 1.0 - (a * s - b * g)
    q = -(a * g + b * s)
    det = p * p + q * q
    if np.any(det == 0):
        raise ValueError('the real system of eqs 2.19-2.20 is singular (1 - G_cl C = 0)')
    return (p * a + q * b) / det, (p * b - q * a) / det


def open_loop_indirect(H_ref_y, H_ref_u) -> np.ndarray:
    """Two-stage (joint input-output) open loop: P = (u_ref -> y) / (u_ref -> u), both measured
    from the same excitation, u the torque actually applied.  Needs no controller model, so it
    cross-checks :func:`open_loop` (and stays right when the model of C is wrong)."""
    H_ref_y = _complex('H_ref_y', H_ref_y)
    H_ref_u = _complex('H_ref_u', H_ref_u, H_ref_y.size)
    if np.any(H_ref_u == 0):
        raise ValueError('u_ref -> u is zero at some frequency: no torque reached the plant')
    return H_ref_y / H_ref_u
