"""Extremum-seeking gradient estimation and gain descent in the iteration domain (ch. 3, sec 3.2-3.3).

One task iteration = one sample n.  The gains run at iteration n are x_k + eps_n with the
perturbation of eq 3.4, eps_n,i = a_i sin(omega_i n); the servo returns the cost J of eq 3.27.
The cost sequence is band-passed per parameter (eq 3.5), demodulated with the perturbation of
the matching iteration (eq 3.7), low-passed to the gradient element (Fig 3.1), and the gains are
moved by the descent step of eq 3.2 once the first window of eq 3.8 is full, then once per
iteration (the sliding window of eq 3.9).  No rclpy here.

Use (the tuner node's view)::

    seeker = ExtremumSeeker(x1)             # x1 = [Kp_1, Kv_1, Ki_1, Kp_2, ...] (eq 3.4's 3J)
    while not done:
        x = seeker.next_parameters()        # gains to run this iteration (absolute units)
        J, ok = run_iteration(x)            # servo: cost of eq 3.27, status
        rec = seeker.tell(J) if ok else seeker.tell_unstable()
        # rec.gradient, rec.barrier, rec.step_size, rec.updated ...; seeker.history, seeker.best

* :meth:`ExtremumSeeker.next_parameters` may be called any number of times; it returns the
  gains of the pending iteration n.  :meth:`~ExtremumSeeker.tell` consumes that iteration.
* Iteration n = 0 runs the unperturbed initial gains (eps_0 = 0); its cost J(x_1) normalises
  every later cost and is the reference subtracted before the band-passes (so the filters do not
  ring on the cost's DC step).
* :meth:`~ExtremumSeeker.tell_unstable` (an iteration that came back unstable, or was refused):
  the centre gains go back to the last centre whose iteration came back stable, the initial
  step alpha_0 is multiplied by alpha_r (for the rest of the run), and the estimator restarts
  (filters cleared, a new unperturbed reference iteration, the window refills).

Scaling (D_k of eq 3.2).  The text uses D_k = I, but Kp (~10), Kv (~0.2) and Ki (~0.1) differ by
two orders.  Costs are normalised by J(x_1) and gains measured in units u_i: the step is eq 3.2
with D = c_k I in (x/u, J/J(x_1)), i.e. in the gains themselves D_k = c_k diag(u)^2 / J(x_1),
positive definite.  ``scaling='amplitude'``: u_i = a_i x_1,i, the gain's perturbation amplitude
(a_i = 0.1 relative: "10 % of their initial value", sec 3.7), c_k = 1; ``'relative'``:
u_i = x_1,i, c_k = 1; ``'adaptive'`` (default): the amplitude unit with the factor c_k of
:class:`AdaptiveScale` (1 at the start, doubled at most every 5 updates while the measured
cost keeps falling at a steady log-rate along a consistent direction; halved on a reversal, on
the measured rate falling (not below 1), on a falling log-slope, on a step the barrier or the
sampled check cut, and reset on an unstable iteration; 1/64 <= c_k <= 16).  Why the amplitude
unit: the centre moves once per iteration while the sliding-window estimate only
renews 1/N of its data per iteration, so the loop gain per iteration alpha lambda(Hessian in
units u) must stay well below 1/N; in amplitude units a Hessian of order 1 in relative gains
becomes a^2 = 0.01 and alpha_0 = 0.5 converges (test: a quadratic of relative Hessian ~3
converges in ~300 iterations), while in relative units alpha_0 = 0.5 moves gains by tens of
percent per iteration and the delayed loop oscillates.  Why c_k: with c_k = 1 one update moves
a gain by alpha a^2 g = 0.005 g of x_1 (g the relative gradient), so a cost that keeps falling
far beyond the initial gains (the sim's arc costs, README) is followed at 0.5-1 % per update;
c_k lets the step grow where the estimate shows the descent is far from a minimum, and only
there: see :class:`AdaptiveScale` for the rule and the bound set by the estimator's lag.
``gradient_relative`` is always d(J/J(x_1))/d(x/x_1).  The barrier (sec 3.4) enters the same
normalisation, B/J(x_1), with its analytic gradient (eq 3.15), computed apart from the measured
cost's gradient.

Gradient estimators (``method``):
* ``'demodulation'`` (default, the text's Fig 3.1): band-pass p_i (eq 3.5, scipy.signal.lfilter
  with its state, one sample per iteration), demodulation by a_i sin(omega_i n - phi_i)
  (eq 3.7) where phi_i = -arg p_i(e^{j omega_i}) is the band-pass's lag at omega_i: the text's
  "one step delay" (the filter is strictly proper: y_n sees J up to n-1, i.e. -omega_i) plus the
  residual phase +omega_i/2 of z p_i(z) (eq 3.5 as printed has phase -omega_i/2 at omega_i,
  measured; ``delay='one_step'`` uses the text's eps_{n-1} literally and scales the estimate by
  cos(omega_i/2)), then the low-pass: a moving average over the window's last ``window``
  samples with DC gain 2/a_i^2 (scipy.signal.lfilter, FIR with state).  Why a moving average:
  it is eq 3.8/3.9 literally (the estimate uses the last N iterations, one drops out as one comes
  in), its DC gain is exact, its -3 dB cutoff 0.886 pi/N is far below 2 omega_min for N >= 2,
  and it forgets a gain update's transient after N iterations (an IIR low-pass never does).
  Known limit of the text's numbers: with b = 0.1 the pass band's half-width is ~ b omega_i / 2,
  the band-pass at 0.293 pi passes 0.313 pi with gain 0.61, so the Kp and Ki estimates leak into
  each other with a beat of period 100 iterations; and the band-pass settles with a time constant
  2/(b omega_i) ~ 22 iterations.
* ``'regression'`` (an extension, not in the text): the same band-passes applied to the cost and
  to every perturbation sequence, and channel i's gradient element from a least-squares fit
  (numpy.linalg.lstsq) of the band-passed costs in the window on all band-passed perturbations.
  Exact for a cost linear in eps (any window >= 3J samples): no leakage between close
  frequencies and no settling bias, since the regressors carry the same filter transients.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np
from scipy import signal

# Perturbation frequencies [rad/iteration] for Kp, Kv, Ki (sec 3.7).
PAPER_FREQUENCIES = (0.293 * np.pi, 0.467 * np.pi, 0.313 * np.pi)
DEFAULT_B = 0.1            # band-pass design variable b of eq 3.5 (sec 3.2)
DEFAULT_AMPLITUDE = 0.1    # relative perturbation amplitude (sec 3.7: 10 % of the initial value)
DEFAULT_WINDOW = 20        # N of eq 3.8: ~3 periods of the slowest default perturbation (6.8 it.)
METHODS = ('demodulation', 'regression')
SCALINGS = ('adaptive', 'amplitude', 'relative')
DELAYS = ('phase', 'one_step', 'none')


# ---------------------------------------------------------------------------------- validation
def _vector(x, name, n=None, positive=False, allow_zero=False) -> np.ndarray:
    try:
        arr = np.array(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be numbers, got {x!r}') from exc
    if arr.ndim == 0:
        arr = arr[None]
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f'{name} must be a non-empty 1-D vector, got shape {arr.shape}')
    if n is not None and arr.size != n:
        raise ValueError(f'{name} must have {n} elements, got {arr.size}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} must be finite, got {arr}')
    if positive and np.any(arr < 0 if allow_zero else arr <= 0):
        raise ValueError(f'{name} must be {">= 0" if allow_zero else "> 0"}, got {arr}')
    return arr


def _scalar(x, name, lo=None, hi=None, lo_open=True, hi_open=True) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be a number, got {x!r}') from exc
    if not np.isfinite(v):
        raise ValueError(f'{name} must be finite, got {x!r}')
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ValueError(f'{name} must be {">" if lo_open else ">="} {lo}, got {v}')
    if hi is not None and (v >= hi if hi_open else v > hi):
        raise ValueError(f'{name} must be {"<" if hi_open else "<="} {hi}, got {v}')
    return v


def pack_gains(kp, kv, ki) -> np.ndarray:
    """The parameter vector of eq 3.4 for J joints: [Kp_1, Kv_1, Ki_1, Kp_2, Kv_2, Ki_2, ...]."""
    kp, kv, ki = (_vector(g, name) for g, name in ((kp, 'kp'), (kv, 'kv'), (ki, 'ki')))
    if not kp.size == kv.size == ki.size:
        raise ValueError(f'kp, kv, ki must have one value per joint, got sizes '
                         f'{kp.size}, {kv.size}, {ki.size}')
    return np.stack([kp, kv, ki], axis=1).ravel()


def unpack_gains(x) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(kp, kv, ki) per joint from a parameter vector of :func:`pack_gains` (length 3J)."""
    x = _vector(x, 'x')
    if x.size % 3:
        raise ValueError(f'a gain vector has 3 entries (Kp, Kv, Ki) per joint, got {x.size}')
    g = x.reshape(-1, 3)
    return g[:, 0].copy(), g[:, 1].copy(), g[:, 2].copy()


# --------------------------------------------------------------------------- eq 3.4: perturbation
def perturbation(n, amplitudes, frequencies) -> np.ndarray:
    """eps_n = [a_1 sin(omega_1 n), ..., a_P sin(omega_P n)] of eq 3.4 in the iteration domain.

    ``n`` an integer or array of iteration indices; returns shape (P,) or (len(n), P)."""
    a = _vector(amplitudes, 'amplitudes', positive=True, allow_zero=True)
    w = _vector(frequencies, 'frequencies', n=a.size)
    nn = np.asarray(n, dtype=float)
    if not np.all(np.isfinite(nn)):
        raise ValueError(f'iteration index n must be finite, got {n!r}')
    return a * np.sin(np.multiply.outer(nn, w))


# ------------------------------------------------------------------ independence (below eq 3.4)
@dataclass(frozen=True)
class FrequencyRelation:
    """omega_e ~ b omega_i + c omega_j (folded into [0, pi]), or omega_e near 0 or pi."""
    e: int
    b: int
    i: int
    c: int
    j: int
    value: float        # |folded combination - omega_e| or the distance to 0 / pi [rad]
    tolerance: float
    text: str


def _fold(w):
    """Alias a frequency [rad/sample] into [0, pi] (sin(w n) = -sin((2 pi - w) n))."""
    return np.abs((np.asarray(w) + np.pi) % (2.0 * np.pi) - np.pi)


def bandpass_half_width(omega, b: float = DEFAULT_B) -> float:
    """Approximate -3 dB half-width [rad/iteration] of eq 3.5's band-pass: b omega / 2 (its
    poles have radius exp(-b omega/2))."""
    return 0.5 * float(b) * float(omega)


def _combinations(P: int, max_order: int):
    """All (i, j, b, c) with i <= j, total order |b| + |c| <= max_order, not both 0; for i == j
    only c = 0 ((b + c) omega_i is enumerated once through b)."""
    rows = []
    orders = range(-int(max_order), int(max_order) + 1)
    for i, j in itertools.combinations_with_replacement(range(P), 2):
        for bb, cc in itertools.product(orders, orders):
            if (bb == 0 and cc == 0) or (i == j and cc != 0) or abs(bb) + abs(cc) > max_order:
                continue
            rows.append((i, j, bb, cc))
    return np.array(rows, dtype=int).reshape(-1, 4)


def check_independence(frequencies, max_order: int = 2, b: float = DEFAULT_B,
                       tolerance: Optional[float] = None,
                       spacing: float = 1.0) -> Optional[FrequencyRelation]:
    """The condition below eq 3.4: no omega_e = b omega_i + c omega_j for integers b, c of total
    order |b| + |c| <= ``max_order`` (after aliasing into [0, pi]), and no omega_e near 0 or pi.

    "Near" is within ``tolerance`` [rad/iteration] if given, else ``spacing`` times the
    band-pass half-width b omega_e / 2 (what the filter of eq 3.5 cannot separate).  Relations
    that are identities (omega_e = omega_e) are skipped; those that reduce to omega_i = omega_j
    (e.g. omega_e = 2 omega_e - omega_j) flag two frequencies too close.  Returns None when the
    set is independent, else the first offending :class:`FrequencyRelation`.  Order 2 covers the
    Hessian's cross terms |omega_i +- omega_j| and 2 omega_i of eq 3.3; order 3 the cubic terms
    3 omega_i and 2 omega_i +- omega_j (the text's set passes both).  Vectorised over all
    combinations with numpy (no library enumerates integer relations of this kind)."""
    w = _vector(frequencies, 'frequencies')
    if int(max_order) != max_order or max_order < 1:
        raise ValueError(f'max_order must be an integer >= 1, got {max_order!r}')
    spacing = _scalar(spacing, 'spacing', lo=0.0)
    b = _scalar(b, 'b', lo=0.0, hi=2.0)
    P = w.size
    wf = _fold(w)
    if tolerance is not None:
        tol = np.full(P, _scalar(tolerance, 'tolerance', lo=0.0))
    else:
        tol = spacing * 0.5 * b * wf
    for e in range(P):
        for edge, name in ((0.0, '0'), (np.pi, 'pi')):
            if abs(wf[e] - edge) < tol[e]:
                return FrequencyRelation(e, 0, e, 0, e, float(abs(wf[e] - edge)), float(tol[e]),
                                         f'omega_{e} = {w[e] / np.pi:.4g} pi is within '
                                         f'{tol[e]:.3g} rad of {name}')
    C = _combinations(P, max_order)
    i, j, bb, cc = C.T
    comb = _fold(bb * w[i] + cc * w[j])
    for e in range(P):
        # +-omega_e itself (sin(-w n) has the frequency of sin(w n)) is no relation
        identity = (((i == e) & (np.abs(bb) == 1) & ((cc == 0) | (i == j)))
                    | ((j == e) & (i != j) & (np.abs(cc) == 1) & (bb == 0)))
        bad = np.flatnonzero((np.abs(comb - wf[e]) < tol[e]) & ~identity)
        if bad.size:
            k = bad[0]
            rhs = f'{bb[k]} omega_{i[k]}' + ('' if i[k] == j[k] else f' {cc[k]:+d} omega_{j[k]}')
            return FrequencyRelation(
                e, int(bb[k]), int(i[k]), int(cc[k]), int(j[k]), float(abs(comb[k] - wf[e])),
                float(tol[e]), f'omega_{e} = {w[e] / np.pi:.4g} pi ~ {rhs} = '
                f'{comb[k] / np.pi:.4g} pi (aliased into [0, pi]; within {tol[e]:.3g} rad)')
    return None


def propose_frequencies(n_joints: int, max_order: int = 2, b: float = DEFAULT_B,
                        spacing: float = 1.0, lo: float = 0.2 * np.pi, hi: float = 0.9 * np.pi,
                        grid: int = 801) -> np.ndarray:
    """Perturbation frequencies [rad/iteration] for ``n_joints`` joints tuned at once: 3 per joint
    (Kp, Kv, Ki), all distinct and independent in the sense of :func:`check_independence`.

    The first joint gets the text's set (0.293 pi, 0.467 pi, 0.313 pi); each further frequency is
    the candidate of a uniform grid on [lo, hi] that keeps the set independent and lies farthest
    (in band-pass half-widths) from the frequencies already taken (greedy).  Raises ValueError
    naming how many fit when the band cannot hold 3 n_joints of them (measured: order 2 fits 13
    in [0.1 pi, 0.9 pi], i.e. 4 joints; the lower bound 0.2 pi keeps the band-pass settling time
    2/(b omega) under 32 iterations)."""
    if isinstance(n_joints, bool) or int(n_joints) != n_joints or n_joints < 1:
        raise ValueError(f'n_joints must be an integer >= 1, got {n_joints!r}')
    lo = _scalar(lo, 'lo', lo=0.0, hi=np.pi)
    hi = _scalar(hi, 'hi', lo=lo, hi=np.pi)
    chosen = list(PAPER_FREQUENCIES)
    rel = check_independence(chosen, max_order, b, spacing=spacing)
    if rel is not None:
        raise ValueError(f"the text's frequency set fails this independence test: {rel.text}")
    cand = np.linspace(lo, hi, int(grid))
    while len(chosen) < 3 * int(n_joints):
        taken = np.array(chosen)
        dist = np.min(np.abs(cand[:, None] - taken[None, :]) / (0.5 * b * taken[None, :]),
                      axis=1)
        for k in np.argsort(-dist, kind='stable'):
            if dist[k] <= spacing:
                raise ValueError(f'only {len(chosen)} independent frequencies fit in '
                                 f'[{lo / np.pi:.3g} pi, {hi / np.pi:.3g} pi] at order '
                                 f'{max_order} with spacing {spacing} half-widths; '
                                 f'{3 * int(n_joints)} needed')
            if check_independence(chosen + [cand[k]], max_order, b, spacing=spacing) is None:
                chosen.append(float(cand[k]))
                break
    return np.array(chosen)


# -------------------------------------------------------------------------- eq 3.5: band-pass
def bandpass_coefficients(omega: float, b: float = DEFAULT_B) -> tuple[np.ndarray, np.ndarray]:
    """(num, den) in powers of z^-1 of p_i(z) = b_0 (z - 1) / (z^2 + a_1 z + a_0) (eq 3.5):
    a_0 = exp(-b omega), a_1 = -2 exp(-b omega/2) cos(sqrt(1 - (b/2)^2) omega),
    b_0 = |e^{2 j omega} + a_1 e^{j omega} + a_0| / |e^{j omega} - 1| (unit gain at omega)."""
    omega = _scalar(omega, 'omega', lo=0.0, hi=np.pi)
    b = _scalar(b, 'b', lo=0.0, hi=2.0)
    a0 = np.exp(-b * omega)
    a1 = -2.0 * np.exp(-0.5 * b * omega) * np.cos(np.sqrt(1.0 - (0.5 * b) ** 2) * omega)
    z = np.exp(1j * omega)
    b0 = abs(z * z + a1 * z + a0) / abs(z - 1.0)
    return np.array([0.0, b0, -b0]), np.array([1.0, a1, a0])


def bandpass_phase(omega: float, b: float = DEFAULT_B) -> float:
    """arg p_i(e^{j omega}) [rad] of eq 3.5 at its own centre frequency (scipy.signal.freqz)."""
    num, den = bandpass_coefficients(omega, b)
    return float(np.angle(signal.freqz(num, den, worN=[float(omega)])[1][0]))


# --------------------------------------------------------------------- the gradient estimator
class GradientEstimator:
    """Fig 3.1 for P parameters, fed one (centred, normalised) cost per iteration.

    ``update(n, y)`` takes the value y_n = J_n / J_ref - 1 of iteration n (n = 0, 1, ... since
    the last reset, consecutive) and returns the current gradient estimate (P,) in the units of
    ``amplitudes`` (or None until ``window`` samples after n = 0 have arrived).  See the module
    docstring for the two methods and the delay compensation."""

    def __init__(self, amplitudes, frequencies, b: float = DEFAULT_B,
                 window: int = DEFAULT_WINDOW, method: str = 'demodulation',
                 delay: str = 'phase'):
        self.a = _vector(amplitudes, 'amplitudes', positive=True)
        self.w = _vector(frequencies, 'frequencies', n=self.a.size)
        if np.any(self.w <= 0) or np.any(self.w >= np.pi):
            raise ValueError(f'frequencies must lie in (0, pi) rad/iteration, got {self.w}')
        self.b = _scalar(b, 'b', lo=0.0, hi=2.0)
        if int(window) != window or window < 2:
            raise ValueError(f'window must be an integer >= 2, got {window!r}')
        self.window = int(window)
        if method not in METHODS:
            raise ValueError(f'method must be one of {list(METHODS)}, got {method!r}')
        if delay not in DELAYS:
            raise ValueError(f'delay must be one of {list(DELAYS)}, got {delay!r}')
        if method == 'regression' and self.window < self.a.size:
            raise ValueError(f'regression needs window >= {self.a.size} (parameters), got '
                             f'{self.window}')
        self.method, self.delay = method, delay
        self._bp = [bandpass_coefficients(w, self.b) for w in self.w]
        if delay == 'phase':
            self.lag = np.array([-bandpass_phase(w, self.b) for w in self.w])
        elif delay == 'one_step':
            self.lag = self.w.copy()          # eps_{n-1}: a lag of omega_i
        else:
            self.lag = np.zeros_like(self.w)
        self.reset()

    def reset(self):
        """Clear the filter states and the window (a new start at n = 0)."""
        P = self.a.size
        self._zi_bp = [np.zeros(2) for _ in self._bp]
        self._lp_num = np.full(self.window, 1.0 / self.window)
        self._zi_lp = [np.zeros(self.window - 1) for _ in range(P)]
        # regression: band-passed perturbation of every parameter through every channel's filter
        self._zi_reg = [[np.zeros(2) for _ in range(P)] for _ in range(P)]
        self._y = []          # band-passed cost per channel, per sample (P,)
        self._r = []          # band-passed regressors per sample (P, P): [channel, parameter]
        self.count = 0
        self.estimate: Optional[np.ndarray] = None

    def update(self, n: int, y: float) -> Optional[np.ndarray]:
        """One iteration: cost sample y_n (centred and normalised).  Returns the estimate or
        None while the window is not yet full."""
        if int(n) != n:
            raise ValueError(f'iteration index must be an integer, got {n!r}')
        y = _scalar(y, 'cost sample')
        P = self.a.size
        out = np.empty(P)
        yb = np.empty(P)
        for i, (num, den) in enumerate(self._bp):
            yi, self._zi_bp[i] = signal.lfilter(num, den, [y], zi=self._zi_bp[i])
            yb[i] = yi[0]
        self.count += 1
        if self.method == 'demodulation':
            ref = self.a * np.sin(self.w * n - self.lag)           # eq 3.7, delay compensated
            demod = yb * ref
            for i in range(P):
                g, self._zi_lp[i] = signal.lfilter(self._lp_num * 2.0 / self.a[i] ** 2, [1.0],
                                                   [demod[i]], zi=self._zi_lp[i])
                out[i] = g[0]
        else:
            eps = perturbation(n, self.a, self.w)
            r = np.empty((P, P))
            for i, (num, den) in enumerate(self._bp):
                for j in range(P):
                    rij, self._zi_reg[i][j] = signal.lfilter(num, den, [eps[j]],
                                                             zi=self._zi_reg[i][j])
                    r[i, j] = rij[0]
            self._y.append(yb)
            self._r.append(r)
            del self._y[:-self.window], self._r[:-self.window]
            Y = np.array(self._y)             # (N, P)
            R = np.array(self._r)             # (N, P, P)
            for i in range(P):
                coef, *_ = np.linalg.lstsq(R[:, i, :], Y[:, i], rcond=None)
                out[i] = coef[i]
        if self.count < self.window:
            return None
        self.estimate = out
        return out


# ------------------------------------------------------------ D_k: the adaptive scale factor
class AdaptiveScale:
    """The factor c_k of D_k = c_k diag(a x_1)^2 / J(x_1) (module docstring, ``'adaptive'``).

    The gradient estimate lags the centre: the band-pass of eq 3.5 settles with a time constant
    2/(b omega_i) ~ 22 iterations and the window of eq 3.8 averages the last N = 20, so an
    estimate describes where the centre was some 20-30 iterations ago.  A descent with that
    delay stays stable only while its loop gain per iteration (alpha c_k lambda of the Hessian
    in amplitude units) is small against 1/delay, so c_k may grow only where the curvature
    along the path is small against the slope, i.e. where the cost falls by a steady
    factor per step.  The measured costs show that with a much shorter lag than the gradient
    estimate, so the growth is decided on them.  The evidence used, per update k (after the
    window is full):

    * the unit descent direction d_k (the scaled combined gradient of eq 3.11, cost and
      barrier) and the log-slope s_k = ||dJ/d(x/x_1)|| / Jbar_k, where Jbar_k is the mean
      measured cost of the last ``level`` iterations (one period of the slowest perturbation:
      the perturbation's linear terms mostly cancel in it);
    * the measured descent rate r_k (computed by :class:`ExtremumSeeker`, argument ``rate`` of
      :meth:`update`): r_k = -(ln Lbar_k - ln Lbar_(k-M)) / ||mean ln x_c, last ``level``
      iterations - the same M iterations before|| with M = ``span``, Lbar the mean over
      ``level`` iterations of the measured cost with the perturbation's first-order part
      removed (J_n - J(x_1) g_rel . eps_n, g_rel the current estimate) and x_c the centre each
      iteration ran at.  It lags the centre by ~(level + M)/2 iterations, not 20-30.  On a cost
      that falls by a steady factor (J ~ prod x_i^-p_i) r_k stays at ~||p||; approaching a
      minimum it falls to 0 and turns negative past it;
    * **reversal**: d_k . d_(k-L) < 0 with L = ``reversal_lag`` (half the window): the path
      crossed a minimum along the direction it took L updates ago -> c halves;
    * **rate fell**: c > 1 and r_k <= 0 or r_k < ``rate_fall`` r_(k-M) -> c halves, not below
      1 (the measured cost stopped falling at the pace it did: the growth is undone update by
      update, the amplitude D_k is kept);
    * **falling slope**: s_k < ``fall`` s_(k-N) (N = ``period``, the estimator's window) since
      the last change -> c halves (approaching a minimum; the delayed loop would overshoot);
    * **consistent** (M = ``span``, default min(5, N)): M updates since the last change,
      d_k . d_(k-M) > ``consistent``, r_k > 0, r_(k-M) > 0, r_k >= ``rate_keep`` r_(k-M) and
      (once N updates are in) s_k >= ``keep`` s_(k-N) -> c doubles (up to ``c_max``): one
      doubling per M = 5 updates at most, while the measured cost keeps falling at a steady
      rate along a steady direction.  Before (one doubling per N = 20 updates on s_k alone;
      doubling every 10 on s_k overshot the bowl below, 476 after 65 iterations, and diverged
      over 300) c reached 4 on J1's 65 iterations;
    * :meth:`cut` (the step-size tree had to shorten the step for the barrier's domain [3] or
      the servo's sampled check [4], or refused it) halves c; :meth:`reset` (an unstable or
      refused iteration: the estimator restarts) sets c back to min(c, 1) and forgets the
      history.
    Measured on the surrogates of ``test_esc.py`` (bare seeker; the same with steps capped at
    10 % as the tuner's check [2]): the steadily falling cost 65 iterations 270 -> 19.2 (before
    114, c = 1: 161); the bowl with its minimum at Table 3.1's final gains (J 501 -> 300) 311.8
    after 65 iterations (before 313.9, c = 1: 370.8) and 300.0 after 300 and 1000.  Known
    weakness: a bowl 5x as steep (J 1306 -> 300, the same minimum) overshoots, 787.8 after 65
    iterations (c = 1: 371.8, before: 377.0), 303.5 after 300 (c = 1: 300.2, before: 339.6).
    c stays within [``c_min``, ``c_max``]; each change is reported (``last_change``).
    The rule is ours: the text has D_k = I and does not adapt it (Fig 3.4 is not in the text)."""

    def __init__(self, period: int = DEFAULT_WINDOW, reversal_lag: Optional[int] = None,
                 level: int = 7, grow: float = 2.0, c_max: float = 16.0,
                 c_min: float = 1.0 / 64.0, consistent: float = 0.9, keep: float = 0.8,
                 fall: float = 0.5, span: Optional[int] = None, rate_keep: float = 0.9,
                 rate_fall: float = 0.7):
        if int(period) != period or period < 2:
            raise ValueError(f'period must be an integer >= 2, got {period!r}')
        self.period = int(period)
        lag = self.period // 2 if reversal_lag is None else reversal_lag
        if int(lag) != lag or not 1 <= lag <= self.period:
            raise ValueError(f'reversal_lag must be an integer in 1..period, got {lag!r}')
        self.reversal_lag = int(lag)
        if int(level) != level or level < 1:
            raise ValueError(f'level must be an integer >= 1, got {level!r}')
        self.level = int(level)
        self.grow = _scalar(grow, 'grow', lo=1.0)
        self.c_max = _scalar(c_max, 'c_max', lo=0.0)
        self.c_min = _scalar(c_min, 'c_min', lo=0.0, hi=self.c_max, hi_open=False)
        self.consistent = _scalar(consistent, 'consistent', lo=-1.0, hi=1.0, lo_open=False,
                                  hi_open=False)
        self.keep = _scalar(keep, 'keep', lo=0.0, lo_open=False)
        self.fall = _scalar(fall, 'fall', lo=0.0, lo_open=False)
        span = min(5, self.period) if span is None else span
        if int(span) != span or not 1 <= span <= self.period:
            raise ValueError(f'span must be an integer in 1..period, got {span!r}')
        self.span = int(span)
        self.rate_keep = _scalar(rate_keep, 'rate_keep', lo=0.0, lo_open=False)
        self.rate_fall = _scalar(rate_fall, 'rate_fall', lo=0.0, lo_open=False)
        if not 1.0 >= self.c_min:
            raise ValueError(f'c_min must be <= 1 (c starts at 1), got {self.c_min}')
        self.c = 1.0
        self.last_change = ''
        self._dirs: list = []
        self._slopes: list = []
        self._rates: list = []
        self._since = 0            # updates since the last change of c

    def reset(self):
        """An estimator restart: c <- min(c, 1), the history forgotten."""
        self.c = min(self.c, 1.0)
        self._dirs, self._slopes, self._rates, self._since = [], [], [], 0
        self.last_change = 'reset'

    def cut(self):
        """The step-size tree shortened or refused the step: c halves."""
        self._set(self.c / self.grow, 'cut by the step-size tree')

    def _set(self, c, why):
        c = float(min(max(c, self.c_min), self.c_max))
        if c != self.c:
            self.c = c
            self.last_change = why
        self._since = 0

    def update(self, direction, slope: float, rate: float = float('nan')) -> float:
        """One update's evidence: ``direction`` the scaled descent direction (any length),
        ``slope`` the log-slope s_k, ``rate`` the measured descent rate r_k (nan when not
        known: then c does not grow, and the rate does not cut it).  Returns c_k for this
        update."""
        d = np.asarray(direction, dtype=float).ravel()
        nrm = float(np.linalg.norm(d))
        self.last_change = ''
        if not (np.isfinite(nrm) and nrm > 0 and np.isfinite(slope)):
            return self.c
        try:
            rate = float(rate)
        except (TypeError, ValueError):
            rate = float('nan')
        self._dirs.append(d / nrm)
        self._slopes.append(float(slope))
        self._rates.append(rate if np.isfinite(rate) else float('nan'))
        keep = self.period + 1
        del self._dirs[:-keep], self._slopes[:-keep], self._rates[:-keep]
        self._since += 1
        k = len(self._dirs) - 1
        L, N, M = self.reversal_lag, self.period, self.span
        r_k = self._rates[k]
        r_m = self._rates[k - M] if k >= M else float('nan')
        rates = np.isfinite(r_k) and np.isfinite(r_m)
        if k >= L and self._dirs[k] @ self._dirs[k - L] < 0:
            self._set(self.c / self.grow, f'reversal (d_k . d_(k-{L}) < 0)')
        elif self.c > 1.0 and rates and (r_k <= 0 or r_k < self.rate_fall * r_m):
            self._set(max(self.c / self.grow, 1.0),
                      f'measured descent rate {r_k:.3g} fell below {self.rate_fall:g} of '
                      f'{M} updates ago ({r_m:.3g})')
        elif (self._since >= N and k >= N
              and self._slopes[k] < self.fall * self._slopes[k - N]):
            self._set(self.c / self.grow, f'log-slope fell below {self.fall:g} of N updates ago')
        elif (self._since >= M and k >= M and rates and r_k > 0 and r_m > 0
              and self._dirs[k] @ self._dirs[k - M] > self.consistent
              and r_k >= self.rate_keep * r_m
              and (k < N or self._slopes[k] >= self.keep * self._slopes[k - N])):
            self._set(self.c * self.grow, f'consistent over {M} updates (measured descent '
                      f'rate {r_k:.3g}, {M} updates ago {r_m:.3g})')
        return self.c


# ------------------------------------------------------------------------------ the seeker
@dataclass
class StepDecision:
    """What a step rule returns: the accepted gains (= x when refused), the reduction exponent n
    of eq 3.16, the step size alpha (0 when refused), whether it was accepted, and why."""
    x: np.ndarray
    n: int
    alpha: float
    accepted: bool
    reason: str = ''
    cuts: tuple = ()            # the check that refused each smaller n (e.g. '[2]', '[3]')


StepRule = Callable[[np.ndarray, np.ndarray, float, float, Optional[Callable]], StepDecision]


def fixed_step(x, direction, alpha0, alpha_r, predict=None) -> StepDecision:
    """The plain step of eq 3.2 with alpha = alpha_0 (no barrier, no reduction)."""
    return StepDecision(np.asarray(x, float) - alpha0 * np.asarray(direction, float), 0,
                        float(alpha0), True, 'fixed step')


@dataclass
class IterationRecord:
    """One iteration as the tuner reports it (all gains in absolute units)."""
    n: int                      # iteration index since the start (0 = the first run)
    gains: np.ndarray           # gains that were run: centre + eps_n
    centre: np.ndarray          # x_k
    cost: Optional[float]       # measured J (None when unstable)
    stable: bool
    gradient: Optional[np.ndarray] = None        # estimated grad J, absolute units
    gradient_relative: Optional[np.ndarray] = None   # grad of J/J(x_1) w.r.t. x/x_1
    barrier: Optional[float] = None               # B(x_k) (eq 3.13 summed), absolute
    barrier_gradient: Optional[np.ndarray] = None
    step_size: Optional[float] = None             # alpha_k of the update made after it
    step_exponent: Optional[int] = None           # n_k of eq 3.16
    updated: bool = False
    note: str = ''
    step_cuts: tuple = ()                         # StepDecision.cuts of the update
    scale: Optional[float] = None                 # c_k of D_k used by the update (adaptive)


class ExtremumSeeker:
    """Stateful ESC tuner: perturbation (eq 3.4), gradient estimation (Fig 3.1), barrier
    (eq 3.11, gradient apart) and the descent step (eq 3.2, stepsize eq 3.16 by ``step_rule``).

    Parameters: ``x1`` initial gains (3J, :func:`pack_gains` order); ``amplitudes`` relative to
    x1 (scalar or per parameter, default 0.1); ``frequencies`` [rad/iteration] (default: the
    text's three per joint for one joint, :func:`propose_frequencies` for several); ``b``,
    ``window``, ``method``, ``delay`` of :class:`GradientEstimator`; ``alpha0``, ``alpha_r`` of
    eq 3.16; ``barrier``: None or an object with ``value(x)`` and ``gradient(x)`` in absolute
    units (e.g. :class:`flexbot_tuning.barrier.Barrier`); ``step_rule``: a callable
    (x, direction, alpha0, alpha_r, predict) -> :class:`StepDecision`, where the candidate is
    x - alpha direction and predict(x_new) is the predicted combined objective (default
    :func:`fixed_step`; :class:`flexbot_tuning.stepsize.StepSizeRule` applies Fig 3.4's tree);
    ``scaling``: D_k of eq 3.2, ``'adaptive'`` (default), ``'amplitude'`` or ``'relative'``
    (module docstring); ``adaptive``: an :class:`AdaptiveScale` with other constants.

    Attributes for the node: ``x`` (centre x_k), ``gradient`` / ``gradient_relative`` (last
    estimate), ``barrier_value``, ``step_size``, ``history`` (list of :class:`IterationRecord`),
    ``best`` / ``best_cost`` (the gains actually run, and stable, with the lowest measured cost:
    the state a cancelled run leaves), ``last_good`` (the last centre whose iteration came back
    stable), ``n`` (pending iteration index), ``J1`` (J(x_1), the normalisation).  The record
    of iteration n says whether the centre moved after it (``updated``), with alpha_k and n_k."""

    def __init__(self, x1, amplitudes=DEFAULT_AMPLITUDE, frequencies=None, b: float = DEFAULT_B,
                 window: int = DEFAULT_WINDOW, method: str = 'demodulation',
                 delay: str = 'phase', alpha0: float = 0.5, alpha_r: float = 0.5,
                 barrier=None, step_rule: Optional[StepRule] = None,
                 scaling: str = 'adaptive', adaptive: Optional[AdaptiveScale] = None):
        self.x1 = _vector(x1, 'x1', positive=True)
        P = self.x1.size
        if P % 3:
            raise ValueError(f'x1 must hold (Kp, Kv, Ki) per joint: a multiple of 3 entries, '
                             f'got {P}')
        a = np.broadcast_to(_vector(amplitudes, 'amplitudes', positive=True), (P,)) \
            if np.ndim(amplitudes) == 0 else _vector(amplitudes, 'amplitudes', n=P, positive=True)
        self.amplitudes = np.array(a, dtype=float)
        if np.any(self.amplitudes >= 1.0):
            raise ValueError(f'relative amplitudes must be < 1 (gains stay positive), got '
                             f'{self.amplitudes}')
        if frequencies is None:
            frequencies = propose_frequencies(P // 3)
        self.frequencies = _vector(frequencies, 'frequencies', n=P)
        self.alpha0 = _scalar(alpha0, 'alpha0', lo=0.0)
        self.alpha_r = _scalar(alpha_r, 'alpha_r', lo=0.0, hi=1.0)
        if barrier is not None and not (callable(getattr(barrier, 'value', None))
                                        and callable(getattr(barrier, 'gradient', None))):
            raise ValueError('barrier must have value(x) and gradient(x) methods')
        self.barrier = barrier
        self.step_rule = step_rule if step_rule is not None else fixed_step
        self.estimator = GradientEstimator(self.amplitudes, self.frequencies, b, window,
                                           method, delay)
        if scaling not in SCALINGS:
            raise ValueError(f'scaling must be one of {list(SCALINGS)}, got {scaling!r}')
        self.scaling = scaling
        # the unit of parameter i: x1_i ('relative') or a_i x1_i ('amplitude')
        self.unit = self.x1 * (self.amplitudes if scaling != 'relative' else 1.0)
        if adaptive is not None and not isinstance(adaptive, AdaptiveScale):
            raise ValueError(f'adaptive must be an AdaptiveScale, got {type(adaptive).__name__}')
        self.scale = None
        if scaling == 'adaptive':
            self.scale = adaptive if adaptive is not None else AdaptiveScale(window)
        self._costs: list = []               # measured costs since the last restart (level)
        self._runs: list = []                # (cost, eps_n, ln centre) since the restart (rate)
        self.x = self.x1.copy()
        self.last_good = self.x1.copy()
        self.J1: Optional[float] = None      # J(x_1): the normalisation
        self._jref: Optional[float] = None   # reference subtracted before the band-passes
        self.n = 0                           # pending iteration (global count)
        self._m = 0                          # index since the last estimator restart
        self._eps_cache = None               # (key, eps) of _eps
        self.gradient = None
        self.gradient_relative = None
        self.barrier_value = None if barrier is None else float(barrier.value(self.x))
        self.step_size = None
        self.history: list[IterationRecord] = []
        self.best = self.x1.copy()
        self.best_cost = np.inf

    # -- what to run
    def _eps(self) -> np.ndarray:
        """eps_n of the pending iteration (a copy; computed once per iteration: the tuner asks
        for it three times, the gains to run, the ones told, the rate's record)."""
        key = (self._m, self.amplitudes.tobytes(), self.frequencies.tobytes())
        if self._eps_cache is None or self._eps_cache[0] != key:
            self._eps_cache = (key, perturbation(self._m, self.amplitudes, self.frequencies))
        return self._eps_cache[1].copy()

    def next_parameters(self) -> np.ndarray:
        """Gains [absolute] to run at the pending iteration: x_k + x_1 eps_n (eps relative to the
        initial gains, eq 3.4 in the units of the module docstring)."""
        return self.x + self.x1 * self._eps()

    # -- what came back
    def tell(self, cost) -> IterationRecord:
        """The measured cost of the pending iteration (it came back stable).  Feeds the
        estimator and, once the window is full, moves the centre (one update per iteration)."""
        cost = _scalar(cost, 'cost', lo=0.0, lo_open=False)
        gains = self.next_parameters()
        rec = IterationRecord(self.n, gains, self.x.copy(), cost, True)
        self.last_good = self.x.copy()
        if self.J1 is None:
            if cost <= 0.0:
                raise ValueError('the first cost J(x_1) must be > 0 (it normalises the rest)')
            self.J1 = cost
        if self._jref is None:
            self._jref = cost
        if cost < self.best_cost:
            self.best, self.best_cost = gains.copy(), cost
        self._costs.append(cost)
        del self._costs[:-64]
        if self.scale is not None:                           # the rate of AdaptiveScale
            self._runs.append((cost, self._eps(), np.log(self.x)))
            del self._runs[:-(self.scale.level + self.scale.span)]
        g_rel = self.estimator.update(self._m, (cost - self._jref) / self.J1)
        if g_rel is not None:
            g_rel = g_rel.copy()                                  # d(J/J1) / d(x/x1)
            self.gradient = g_rel * self.J1 / self.x1           # d J / d x
            self.gradient_relative = g_rel
            rec.gradient, rec.gradient_relative = self.gradient.copy(), g_rel.copy()
            self._update(rec)
        self.n += 1
        self._m += 1
        self.history.append(rec)
        return rec

    def _descent_rate(self) -> float:
        """r_k of :class:`AdaptiveScale`: the measured cost's log-decrease per unit of
        ln-gain distance between the last ``level`` iterations and the ``level`` iterations
        ``span`` before, the perturbation's first-order part removed with the current estimate
        (J_n - J(x_1) g_rel . eps_n).  nan until level + span iterations since the restart."""
        P, M = self.scale.level, self.scale.span
        if len(self._runs) < P + M:
            return float('nan')
        runs = self._runs[-(P + M):]
        cost = np.array([j - self.J1 * (self.gradient_relative @ e) for j, e, _ in runs])
        lnx = np.array([lx for _, _, lx in runs])
        now, before = cost[-P:].mean(), cost[:P].mean()
        dist = float(np.linalg.norm(lnx[-P:].mean(axis=0) - lnx[:P].mean(axis=0)))
        if not (now > 0 and before > 0 and dist > 0):
            return float('nan')
        return float(-(np.log(now) - np.log(before)) / dist)

    def _update(self, rec: IterationRecord):
        """Eq 3.2 in the scaled units u = x / unit: u <- u - alpha (grad_u Jt + grad_u Bt)."""
        d_rel = self.gradient * self.unit / self.J1
        b_now = 0.0
        if self.barrier is not None:
            b_now = float(self.barrier.value(self.x))
            gb = np.asarray(self.barrier.gradient(self.x), dtype=float)
            rec.barrier, rec.barrier_gradient = b_now, gb.copy()
            d_rel = d_rel + gb * self.unit / self.J1
        c = 1.0
        if self.scale is not None:
            level = float(np.mean(self._costs[-self.scale.level:]))
            slope = float(np.linalg.norm(self.gradient * self.x1)) / max(level, 1e-300)
            c = self.scale.update(d_rel, slope, self._descent_rate())
            rec.scale = c
        direction = c * d_rel * self.unit  # absolute: x_new = x - alpha * direction
        J_now = self._jref          # any constant: the rule compares predict(x_new) with predict(x)
        g_abs = self.gradient

        def predict(x_new, _x=self.x.copy()):
            """Combined objective (J + B) / J(x_1) predicted for x_new: the measured cost's
            first-order model plus the barrier evaluated exactly."""
            j = (J_now + g_abs @ (np.asarray(x_new) - _x)) / self.J1
            return j + (0.0 if self.barrier is None
                        else float(self.barrier.value(x_new)) / self.J1)

        dec = self.step_rule(self.x.copy(), direction, self.alpha0, self.alpha_r, predict)
        rec.step_size, rec.step_exponent, rec.note = dec.alpha, dec.n, dec.reason
        rec.step_cuts = tuple(getattr(dec, 'cuts', ()))
        if self.scale is not None:
            why = self.scale.last_change
            if not dec.accepted or any(c in ('[3]', '[4]') for c in rec.step_cuts):
                self.scale.cut()
                why = self.scale.last_change
            if why:
                rec.note = (f'{rec.note}; ' if rec.note else '') + f'D_k scale c {why}'
        self.step_size = dec.alpha
        if dec.accepted:
            self.x = np.asarray(dec.x, dtype=float).copy()
            rec.updated = True
        if self.barrier is not None:
            self.barrier_value = float(self.barrier.value(self.x))

    def tell_unstable(self, reason: str = 'unstable') -> IterationRecord:
        """The pending iteration came back unstable (or was refused): restore the last good
        centre, shrink alpha_0 by alpha_r, restart the estimator with a fresh reference."""
        rec = IterationRecord(self.n, self.next_parameters(), self.x.copy(), None, False,
                              note=f'{reason}: restored the last good gains, alpha_0 '
                                   f'{self.alpha0:g} -> {self.alpha0 * self.alpha_r:g}')
        self.x = self.last_good.copy()
        self.alpha0 *= self.alpha_r
        self.estimator.reset()
        if self.scale is not None:
            self.scale.reset()
        self._costs = []
        self._runs = []
        self._m = 0
        self._jref = None
        self.n += 1
        self.history.append(rec)
        return rec
