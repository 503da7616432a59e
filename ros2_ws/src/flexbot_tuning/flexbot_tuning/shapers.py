"""Classical input shapers, the baselines for the trajectory modification of sec 5.3 (sec 5.2:
"impulses can be injected into the system ... to effectively cancel out the vibratory response").

A shaper is a train of impulses A_i at times t_i (t_1 = 0, sum A_i = 1) convolved with the
reference; for a mode omega_n, zeta its residual vibration relative to one unit impulse is
(Singer and Seering, "Preshaping command inputs to reduce system vibration", ASME J. Dyn. Syst.
Meas. Control 112, 1990)

    V(omega) = e^{-zeta omega t_n} |sum_i A_i e^{(zeta omega + j omega sqrt(1 - zeta^2)) t_i}|.

* ZV (Singer and Seering): K = exp(-zeta pi / sqrt(1 - zeta^2)), A = [1, K] / (1 + K),
  t = [0, T_d / 2], T_d = 2 pi / omega_d: V(omega_n) = 0.
* ZVD (Singer and Seering): A = [1, 2K, K^2] / (1 + K)^2, t = [0, T_d / 2, T_d]: V and dV/domega
  vanish at omega_n (robust to frequency error).
* EI, extra-insensitive (Singhose, Seering and Singer, ASME J. Mech. Design 116, 1994): three
  impulses with V(omega_n) = V_tol (a local maximum, dV/domega = 0) and V = 0 at one frequency
  below and one above omega_n, the widest band with V <= V_tol for three impulses.  Undamped it
  is A = [(1 + V_tol)/4, (1 - V_tol)/2, (1 + V_tol)/4], t = [0, T/2, T]; for zeta > 0 the five
  shaper unknowns and the two zero frequencies are solved from these seven equations
  (``scipy.optimize.fsolve``, started at the undamped shaper; no closed form exists, the
  published curve fits are approximations of this solution).

The delay a shaper adds to a motion is its length t_n (ZV: T_d/2, ZVD and EI: ~T_d); its
centroid sum A_i t_i is the mean lag of the shaped reference.

Applying to a sampled reference (:func:`apply_shaper`): an impulse between two samples is split
between them by linear interpolation (fractional delay: weights 1 - f and f), the default, or
rounded to the nearest sample (``fractional=False``; the rounding moves an impulse by up to dt/2,
which leaves V = |sin(omega_n dt / 4)| for an undamped ZV, 0.6 % at 8.3 Hz and 2 kHz; the
interpolation's error is second order in omega_n dt).  The convolution is ``scipy.signal.lfilter`` with the
sampled impulse train as FIR taps; the output is longer by the shaper's length (the reference
holds its last value meanwhile).  No rclpy here.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import fsolve
from scipy.signal import lfilter

__all__ = ['Shaper', 'zv', 'zvd', 'ei', 'residual_vibration', 'apply_shaper', 'shaper_taps',
           'from_log_decrement']


def _mode(omega_n, zeta):
    try:
        w, z = float(omega_n), float(zeta)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'omega_n and zeta must be numbers, got {omega_n!r}, {zeta!r}') from exc
    if not np.isfinite(w) or w <= 0:
        raise ValueError(f'omega_n must be finite and > 0 rad/s, got {omega_n!r}')
    if not np.isfinite(z) or not 0 <= z < 1:
        raise ValueError(f'zeta must be in [0, 1) (an underdamped mode), got {zeta!r}')
    return w, z


@dataclass(frozen=True)
class Shaper:
    """Impulse amplitudes and times [s] of an input shaper designed for omega_n [rad/s], zeta."""
    kind: str
    amplitudes: np.ndarray
    times: np.ndarray
    omega_n: float
    zeta: float

    @property
    def duration(self) -> float:
        """The delay the shaper adds to the end of a motion [s] (its last impulse time)."""
        return float(self.times[-1])

    @property
    def centroid(self) -> float:
        """The mean delay sum A_i t_i [s]."""
        return float(np.dot(self.amplitudes, self.times))


def from_log_decrement(omega_d, delta):
    """(omega_n, zeta) of a mode from its measured damped frequency [rad/s] (eq 5.4) and log
    decrement delta = ln(x1/x2) (eq 5.3)."""
    wd = float(omega_d)
    dl = float(delta)
    if not (np.isfinite(wd) and wd > 0 and np.isfinite(dl) and dl >= 0):
        raise ValueError(f'omega_d must be > 0 and delta >= 0, got {omega_d!r}, {delta!r}')
    zeta = dl / np.hypot(2 * np.pi, dl)                          # eq 5.3
    return wd / np.sqrt(1 - zeta ** 2), zeta


def _k(zeta):
    return np.exp(-zeta * np.pi / np.sqrt(1 - zeta ** 2))


def zv(omega_n, zeta) -> Shaper:
    """Zero-vibration shaper (Singer and Seering 1990)."""
    w, z = _mode(omega_n, zeta)
    K = _k(z)
    td = 2 * np.pi / (w * np.sqrt(1 - z * z))
    return Shaper('ZV', np.array([1.0, K]) / (1 + K), np.array([0.0, td / 2]), w, z)


def zvd(omega_n, zeta) -> Shaper:
    """Zero-vibration-and-derivative shaper (Singer and Seering 1990)."""
    w, z = _mode(omega_n, zeta)
    K = _k(z)
    td = 2 * np.pi / (w * np.sqrt(1 - z * z))
    return Shaper('ZVD', np.array([1.0, 2 * K, K * K]) / (1 + K) ** 2,
                  np.array([0.0, td / 2, td]), w, z)


def _vib_sum(a, t, omega, zeta):
    """sum_i A_i e^{(zeta w + j w_d) t_i} e^{-zeta w t_n} (complex; |.| is V of the docstring)."""
    omega = np.asarray(omega, dtype=float)[..., None]
    s = zeta * omega + 1j * omega * np.sqrt(1 - zeta ** 2)
    return np.sum(a * np.exp(s * t - zeta * omega * t[-1]), axis=-1)


def residual_vibration(shaper: Shaper, omega, zeta=None) -> np.ndarray:
    """V(omega) of the module docstring for a mode at ``omega`` [rad/s] with damping ``zeta``
    (default: the design damping)."""
    z = shaper.zeta if zeta is None else _mode(1.0, zeta)[1]
    w = np.asarray(omega, dtype=float)
    if np.any(~np.isfinite(w)) or np.any(w <= 0):
        raise ValueError('omega must be finite and > 0')
    return np.abs(_vib_sum(shaper.amplitudes, shaper.times, w, z))


def ei(omega_n, zeta, v_tol: float = 0.05) -> Shaper:
    """Extra-insensitive shaper (Singhose, Seering and Singer 1994) with vibration ``v_tol`` at
    omega_n (module docstring)."""
    w, z = _mode(omega_n, zeta)
    v = float(v_tol)
    if not np.isfinite(v) or not 0 < v < 0.3:
        raise ValueError(f'v_tol must be in (0, 0.3), got {v_tol!r}')
    T = 2 * np.pi / w
    # undamped solution: zeros where cos(w T / 2) = -(1 - V)/(1 + V)
    c = np.arccos(-(1 - v) / (1 + v))
    x0 = np.array([(1 + v) / 4, (1 - v) / 2, 0.5, 1.0, c / np.pi, 2 - c / np.pi])

    def eqs(x):
        a = np.array([x[0], x[1], 1 - x[0] - x[1]])
        t = np.array([0.0, x[2] * T, x[3] * T])
        lo, hi = _vib_sum(a, t, x[4] * w, z), _vib_sum(a, t, x[5] * w, z)
        h = 1e-6 * w
        vm = np.abs(_vib_sum(a, t, np.array([w - h, w, w + h]), z))
        return [lo.real, lo.imag, hi.real, hi.imag, vm[1] - v, (vm[2] - vm[0]) / (2 * h) * w]

    # a, t and the two zero frequencies (relative to omega_n) are the 6 unknowns; sum A = 1 is
    # built in (7 conditions of the docstring)
    x, info, ok, msg = fsolve(eqs, x0, full_output=True, xtol=1e-12)
    a = np.array([x[0], x[1], 1 - x[0] - x[1]])
    t = np.array([0.0, x[2] * T, x[3] * T])
    if ok != 1 or np.max(np.abs(info['fvec'])) > 1e-8 or np.any(a <= 0) or np.any(np.diff(t) <= 0):
        raise ValueError(f'no EI shaper found for zeta={z}, v_tol={v}: {msg}')
    return Shaper('EI', a, t, w, z)


def shaper_taps(shaper: Shaper, dt, fractional: bool = True) -> np.ndarray:
    """The impulse train sampled every ``dt`` as FIR taps (sum = 1): linear interpolation
    between the two samples around each impulse, or the nearest sample."""
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f'dt must be finite and > 0, got {dt!r}')
    pos = shaper.times / dt
    n = int(np.floor(pos[-1])) + 2
    taps = np.zeros(n)
    if fractional:
        k = np.floor(pos).astype(int)
        f = pos - k
        np.add.at(taps, k, shaper.amplitudes * (1 - f))
        np.add.at(taps, k + 1, shaper.amplitudes * f)
    else:
        np.add.at(taps, np.rint(pos).astype(int), shaper.amplitudes)
    return np.trim_zeros(taps, 'b')


def apply_shaper(shaper: Shaper, x, dt, fractional: bool = True) -> np.ndarray:
    """Convolve a sampled reference ``x`` (1-D, at rest at x[0] before the first sample) with the
    shaper; the result is longer by the shaper's length in samples (x holds its last value)."""
    arr = np.asarray(x, dtype=float)
    if arr.ndim != 1 or arr.size < 1:
        raise ValueError(f'x must be a 1-D reference, got shape {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'x has a non-finite value at sample '
                         f'{int(np.flatnonzero(~np.isfinite(arr))[0])}')
    taps = shaper_taps(shaper, dt, fractional)
    ext = np.concatenate([arr, np.full(taps.size - 1, arr[-1])])
    return lfilter(taps, [1.0], ext - arr[0]) + arr[0]
