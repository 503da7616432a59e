"""Iterative learning control on the feedforward torque of one joint (sec 5.3-5.4: "ILC can be
used to tune the feedforward torques such that the motor side actuator can produce the best
possible step input"; 20 iterations in sec 5.4).  The dissertation gives no law; this is the
Q-filtered, phase-lead P-type law (DESIGN.md sec 8):

    u_{j+1} = Q (u_j + L e_j),      L e[k] = gamma (F e)[k + lambda],

u_j the torque added to the servo's feedforward of the stepping joint in iteration j [N m, per
sample], e_j = theta_m,ref - theta_m the motor position error it produced [rad], Q a zero-phase
low-pass (a Butterworth run forward and backward, ``scipy.signal.filtfilt``, frequency response
|H_Q|^2), gamma a gain [N m/rad], lambda >= 0 samples of lead (non-causal in time, possible because
the whole error of the last iteration is known) and F an optional causal filter (e.g. a stable
model inverse).

Convergence argument.  Let P be the nominal closed loop from the added torque to the motor
position (P = G / (1 + C G) with G the plant theta_m/u and C the sampled P-PI cascade of eq 2.12:
:func:`nominal_plant`), so e_j = e_0 - P u_j with e_0 the error without learning.  Then
u_{j+1} - u_inf = Q (1 - L P) (u_j - u_inf), and for trials long against the loop's memory
(Parseval on the lifted system, the finite-trial edges aside)
||u_{j+1} - u_inf||_2 <= rho ||u_j - u_inf||_2 with

    rho = sup_{0 < w <= pi} |Q(e^{jw}) (1 - L(e^{jw}) P(e^{jw}))|     (w = omega dt)

(:func:`convergence_number`).  rho < 1 means monotone convergence of u (and of e to e_inf =
e_0 - P u_inf); rho > 1 means growth of the components near the worst frequency, which the
:class:`ILC` object detects from the measured error norms (it then stops and hands back the
original feedforward).  This is the standard frequency-domain condition of the ILC literature
(e.g. Bristow, Tharayil and Alleyne, IEEE Control Systems Magazine 26(3), 2006).

No rclpy here; everything is vectorised over the samples of an iteration.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.signal import butter, filtfilt, freqz, lfilter

from .checks import positive, signal

__all__ = ['QFilter', 'LearningOperator', 'InverseLearning', 'ConvergenceNumber', 'MeasuredFRF',
           'convergence_number', 'nominal_plant', 'ILC', 'IlcStep']


@dataclass(frozen=True)
class QFilter:
    """Zero-phase Butterworth low-pass: ``order`` poles, -6 dB (forward-backward) at about
    ``cutoff_hz`` (a -3 dB Butterworth at cutoff, squared by filtfilt)."""
    cutoff_hz: float
    dt: float
    order: int = 2

    def __post_init__(self):
        dt = positive('dt', self.dt)
        fc = positive('Q cutoff_hz', self.cutoff_hz)
        if fc >= 0.5 / dt:
            raise ValueError(f'Q cutoff_hz {fc} must be below the Nyquist frequency '
                             f'{0.5 / dt} Hz')
        if int(self.order) != self.order or not 1 <= self.order <= 8:
            raise ValueError(f'Q order must be an integer 1..8, got {self.order!r}')

    @property
    def ba(self):
        return butter(int(self.order), self.cutoff_hz, fs=1.0 / self.dt)

    def apply(self, x) -> np.ndarray:
        b, a = self.ba
        return filtfilt(b, a, x)

    def frf(self, w) -> np.ndarray:
        """Frequency response at w [rad/sample]: |H(e^{jw})|^2 (real, zero phase)."""
        b, a = self.ba
        return np.abs(freqz(b, a, worN=w)[1]) ** 2


@dataclass(frozen=True)
class LearningOperator:
    """L e[k] = gain (F e)[k + lead], F = b/a causal (identity by default); samples of e after the
    end of the iteration count as 0."""
    gain: float
    lead: int = 0
    b: tuple = (1.0,)
    a: tuple = (1.0,)

    def __post_init__(self):
        g = float(self.gain)
        if not np.isfinite(g) or g == 0:
            raise ValueError(f'learning gain must be finite and non-zero, got {self.gain!r}')
        if int(self.lead) != self.lead or self.lead < 0:
            raise ValueError(f'lead must be an integer number of samples >= 0, got {self.lead!r}')
        b, a = np.atleast_1d(np.asarray(self.b, float)), np.atleast_1d(np.asarray(self.a, float))
        if not (np.all(np.isfinite(b)) and np.all(np.isfinite(a))) or a[0] == 0:
            raise ValueError('learning filter b/a must be finite with a[0] != 0')
        if a.size > 1 and np.any(np.abs(np.roots(a)) >= 1):
            raise ValueError('learning filter b/a must be stable (poles inside the unit circle)')

    def apply(self, e) -> np.ndarray:
        f = lfilter(np.asarray(self.b, float), np.asarray(self.a, float), e)
        lam = int(self.lead)
        out = np.zeros_like(f)
        out[:f.size - lam] = f[lam:]
        return float(self.gain) * out

    def frf(self, w) -> np.ndarray:
        h = freqz(np.asarray(self.b, float), np.asarray(self.a, float), worN=w)[1]
        return float(self.gain) * np.exp(1j * w * int(self.lead)) * h


class InverseLearning:
    """Model-inverse learning operator: L = gain P^* / (|P|^2 + beta), beta = ``regularization``
    max_w |P|^2, applied over the whole trial in the frequency domain (zero-padded FFT to at
    least twice the trial: the non-causal part reads samples after the end as 0, like
    :class:`LearningOperator`'s lead; the causal tail never wraps into the trial for responses
    shorter than the trial).  ``plant``: the nominal P (a discrete python-control system or
    (b, a) in z^-1, :func:`nominal_plant`).

    Why: with P exact, Q (1 - L P) = Q (1 - gain |P|^2 / (|P|^2 + beta)): for gain 1, every
    frequency where |P|^2 >> beta is learned in about one iteration, instead of the P-type's
    slow modes where |L P| is small (rho 0.955 for J1 with the best P-type settings found).  Where
    the true plant differs, convergence needs |Q (1 - L P_true)| < 1, i.e. the phase of
    P_true / P_nominal within about +-90 deg inside Q's band: :func:`convergence_number` with a
    measured or other plant checks it.  The regularisation keeps L bounded where |P| -> 0 (at DC
    the cascade's integrator makes P(1) = 0: those components are left to the feedback)."""

    def __init__(self, plant, dt, gain=1.0, regularization=1e-3):
        self.dt = positive('dt', dt)
        g = float(gain)
        if not np.isfinite(g) or not 0 < g < 2:
            raise ValueError(f'inverse learning gain must be in (0, 2), got {gain!r}')
        self.gain = g
        self.regularization = positive('regularization', regularization)
        self.plant = plant
        w = np.linspace(0.0, np.pi, 4097)
        P = _plant_frf(plant, w, self.dt)
        if not np.all(np.isfinite(P)):
            raise ValueError('inverse learning needs a plant model defined up to Nyquist')
        self.beta = self.regularization * float(np.max(np.abs(P) ** 2))
        self._cache = {}

    def frf(self, w) -> np.ndarray:
        P = _plant_frf(self.plant, np.asarray(w, float), self.dt)
        return self.gain * np.conj(P) / (np.abs(P) ** 2 + self.beta)

    def apply(self, e) -> np.ndarray:
        e = np.asarray(e, float)
        n = e.size
        nfft = 1 << int(np.ceil(np.log2(max(2 * n, 16))))
        H = self._cache.get(nfft)
        if H is None:
            H = self.frf(2 * np.pi * np.arange(nfft // 2 + 1) / nfft)
            self._cache = {nfft: H}
        return np.fft.irfft(np.fft.rfft(e, nfft) * H, nfft)[:n]


@dataclass
class ConvergenceNumber:
    """rho = sup |Q (1 - L P)| and where it is reached [Hz]; ``converges`` = rho < 1."""
    rho: float
    f_worst_hz: float
    converges: bool


@dataclass(frozen=True)
class MeasuredFRF:
    """A measured frequency response of the plant: f_hz (strictly increasing) and complex H."""
    f_hz: np.ndarray
    H: np.ndarray

    def at(self, w, dt):
        f = np.asarray(self.f_hz, float)
        H = np.asarray(self.H, complex)
        if f.ndim != 1 or f.shape != H.shape or f.size < 2 or not (
                np.all(np.isfinite(f)) and np.all(np.isfinite(H))):
            raise ValueError('measured plant needs matching finite 1-D f_hz and H '
                             '(at least 2 points)')
        if np.any(np.diff(f) <= 0):
            raise ValueError('measured plant f_hz must be strictly increasing')
        fw = w / (2 * np.pi * dt)
        inside = (fw >= f[0]) & (fw <= f[-1])
        Hw = np.full(w.shape, np.nan + 0j)
        Hw[inside] = np.interp(fw[inside], f, H.real) + 1j * np.interp(fw[inside], f, H.imag)
        return Hw


def _plant_frf(plant, w, dt):
    """Plant frequency response at w [rad/sample]: a python-control discrete system (its dt must
    match), (b, a) polynomials in z^-1, or a :class:`MeasuredFRF` (NaN outside its band)."""
    if isinstance(plant, MeasuredFRF):
        return plant.at(w, dt)
    if hasattr(plant, 'dt') and hasattr(plant, 'frequency_response'):
        if plant.dt in (None, 0, True) or not np.isclose(float(plant.dt), dt):
            raise ValueError(f'plant must be a discrete system with dt={dt}, got dt={plant.dt}')
        return np.asarray(plant(np.exp(1j * w))).reshape(-1)
    try:
        b, a = plant
        b, a = np.asarray(b, float).ravel(), np.asarray(a, float).ravel()
    except (TypeError, ValueError) as exc:
        raise ValueError('plant must be a discrete python-control system, (b, a) or a '
                         'MeasuredFRF') from exc
    if not (np.all(np.isfinite(b)) and np.all(np.isfinite(a))) or a[0] == 0:
        raise ValueError('plant (b, a) must be finite with a[0] != 0')
    return freqz(b, a, worN=w)[1]


def convergence_number(plant, q: QFilter, learning: LearningOperator, dt=None,
                       n_freq: int = 4096) -> ConvergenceNumber:
    """rho = sup_w |Q(1 - L P)| on a grid of ``n_freq`` frequencies up to Nyquist (module
    docstring).  ``plant``: the discrete closed loop from added torque to motor position (a
    python-control system, (b, a), or a :class:`MeasuredFRF`, then only over its band)."""
    dt = q.dt if dt is None else positive('dt', dt)
    if not np.isclose(dt, q.dt):
        raise ValueError(f'Q filter dt {q.dt} differs from dt {dt}')
    if int(n_freq) != n_freq or n_freq < 16:
        raise ValueError(f'n_freq must be an integer >= 16, got {n_freq!r}')
    w = np.linspace(np.pi / n_freq, np.pi, int(n_freq))
    P = _plant_frf(plant, w, dt)
    val = np.abs(q.frf(w) * (1.0 - learning.frf(w) * P))
    ok = np.isfinite(val)
    if not np.any(ok):
        raise ValueError('the plant frequency response covers none of the frequency grid')
    k = int(np.argmax(np.where(ok, val, -np.inf)))
    rho = float(val[k])
    return ConvergenceNumber(rho, float(w[k] / (2 * np.pi * dt)), rho < 1.0)


def nominal_plant(tm, Kp, Kv, Ki, dt):
    """The nominal closed loop from the added feedforward torque to the motor position, as the
    servo runs it: ZOH of eq 2.3 (theta_m/u of the two-mass model ``tm``) in feedback with the
    sampled P-PI cascade of eq 2.12 (flexbot_description.linearize.discrete_pid_tf).  The motor
    error then changes by -P u."""
    import control
    # imported here so the learning law itself does not need the description package
    from flexbot_description.linearize import discrete_pid_tf, two_mass_tf
    dt = positive('dt', dt)
    g = control.c2d(control.ss(two_mass_tf(tm, 'theta_m/u')), dt, 'zoh')
    c = control.ss(discrete_pid_tf(Kp, Kv, Ki, dt))
    return control.feedback(g, c, sign=-1)


@dataclass
class IlcStep:
    """What one :meth:`ILC.update` did: the iteration whose error was given, its error 2-norm
    [rad] and RMS, the status after it and the feedforward to apply next."""
    iteration: int
    error_norm: float
    error_rms: float
    status: str
    message: str
    u_next: np.ndarray


@dataclass
class ILC:
    """The learning law of the module docstring, one iteration at a time (the shaper node calls
    :meth:`update` with each iteration's motor error and applies :attr:`u`).

    ``u0``: the feedforward of the first iteration (the added torque, default zeros of length
    ``n``).  Divergence: the error 2-norm grew by more than ``growth_tolerance`` (relative) in
    each of ``growth_iterations`` iterations in a row, or exceeded ``divergence_factor`` times the
    first one.  (The tolerance keeps a converging law from being stopped where the norm settles on
    its floor from below, which it may: monotone convergence is of u, not of ||e||.)  Then the
    status becomes ``diverged``, :attr:`u` is ``u0`` again and further updates raise
    RuntimeError.  :attr:`best_u` is the tested
    feedforward with the smallest error."""
    q: QFilter
    learning: LearningOperator
    n: int | None = None
    u0: np.ndarray | None = None
    growth_iterations: int = 3
    growth_tolerance: float = 0.02
    divergence_factor: float = 2.0
    u: np.ndarray = field(init=False)
    error_norms: list = field(init=False, default_factory=list)
    status: str = field(init=False, default='learning')
    message: str = field(init=False, default='')

    def __post_init__(self):
        if self.u0 is None:
            if self.n is None or int(self.n) != self.n or self.n < 2:
                raise ValueError('give u0 or the number of samples n >= 2')
            self.u0 = np.zeros(int(self.n))
        self.u0 = signal('u0', self.u0).copy()
        self.n = self.u0.size
        if int(self.growth_iterations) != self.growth_iterations or self.growth_iterations < 1:
            raise ValueError(f'growth_iterations must be an integer >= 1, got '
                             f'{self.growth_iterations!r}')
        if not (np.isfinite(self.growth_tolerance) and self.growth_tolerance >= 0):
            raise ValueError(f'growth_tolerance must be >= 0, got {self.growth_tolerance!r}')
        if not (np.isfinite(self.divergence_factor) and self.divergence_factor > 1):
            raise ValueError(f'divergence_factor must be > 1, got {self.divergence_factor!r}')
        padlen = 3 * max(len(self.q.ba[0]), len(self.q.ba[1]))
        if self.n <= padlen:
            raise ValueError(f'an iteration needs more than {padlen} samples for the Q filter, '
                             f'got {self.n}')
        self.u = self.u0.copy()
        # (norm, u) of the best tested iteration only: a list of every tested u (one copy of n
        # samples per iteration, 194 kB a joint per square iteration) was kept for best_u alone
        self._best = None

    @property
    def iteration(self) -> int:
        """Number of errors received so far (the next update is for iteration ``iteration``)."""
        return len(self.error_norms)

    @property
    def best_u(self) -> np.ndarray:
        if self._best is None:
            return self.u0.copy()
        return self._best[1].copy()

    def update(self, e) -> IlcStep:
        """Take the motor error ``e`` [rad] of the iteration run with :attr:`u`; learn the next."""
        if self.status == 'diverged':
            raise RuntimeError(f'ILC stopped: {self.message}')
        e = signal('motor error e', e, self.n)
        j = self.iteration
        norm = float(np.linalg.norm(e))
        self.error_norms.append(norm)
        if self._best is None or norm < self._best[0]:      # the first of equal norms wins
            self._best = (norm, self.u.copy())
        k = int(self.growth_iterations)
        grew = len(self.error_norms) > k and all(
            self.error_norms[-i] > (1.0 + self.growth_tolerance) * self.error_norms[-i - 1]
            for i in range(1, k + 1))
        if norm > self.divergence_factor * self.error_norms[0] or grew:
            why = (f'error 2-norm {norm:.4g} rad is {norm / self.error_norms[0]:.3g} x the first'
                   if not grew else f'error 2-norm grew {k} iterations in a row to {norm:.4g} rad')
            self.status = 'diverged'
            self.message = f'diverged at iteration {j}: {why}; original feedforward restored'
            self.u = self.u0.copy()
        else:
            self.u = self.q.apply(self.u + self.learning.apply(e))
            self.message = f'iteration {j}: error 2-norm {norm:.4g} rad'
        return IlcStep(j, norm, norm / np.sqrt(self.n), self.status, self.message, self.u.copy())
