"""Frequency-response estimates from identification records (dissertation sec 2.5, Fig 2.7).

Two experiments, as in sec 2.5 (the signals come from flexbot_control.excitation):

* **sine sweep** -> :func:`h1_frf`: the H1 estimate H = S_uy / S_uu from Welch-averaged cross
  and auto spectra (``scipy.signal.csd`` / ``welch``, Hann window, 50 % overlap, linear detrend
  per segment by default), with the ordinary coherence gamma^2 = |S_uy|^2 / (S_uu S_yy) and the
  standard error of H1 (Bendat & Piersol, *Random Data*, the |H| sqrt((1 - gamma^2) /
  (2 n gamma^2)) rule for n averages).  H1 is unbiased for noise on the output only; the input
  here is the injected torque u_ref, which the servo knows exactly, so that is the right choice
  (with the applied torque as input the closed loop would feed the output noise back into it).
  The estimate is reported at the Welch grid f_k = k / (nperseg dt) inside the requested band:
  no interpolation between bins.
* **sine by sine** -> :func:`sine_by_sine_frf`: per excitation frequency, over the analysed
  dwell (a whole number of periods after the settle time: the ``segments`` table of
  flexbot_control.excitation.sine_by_sine), a linear least-squares fit of
  a cos(w t) + b sin(w t) + a low-order polynomial (offset and drift) to input and outputs: the
  single-bin correlation (lock-in) written as a regression, so that it stays exact when the dwell
  is not an exact number of periods to the sample and when the position drifts (a joint with
  Kp = 0 in Table 2.1).  The phasor is a - j b; H = Y / U.  Quality: the ratio of the
  fundamental's energy to the residual's energy (``snr_db``) and the standard error of H from
  the regression's covariance (``std``, white-residual assumption).

Helpers express one FRF as another: position <-> velocity <-> acceleration of the same output
(powers of j w, :func:`convert_frf`), the encoders' backward-difference velocity of a sampled
position (``'velocity_bd'``, factor (1 - exp(-j w dt)) / dt), the zero-order hold of a sampled
record (:func:`sampled_to_continuous`), and the motor-velocity -> load-acceleration factor of the
two-mass model (eq 2.8 / eq 2.7, :func:`transmissibility`) that relates u -> dtheta_m (the
encoders) to u -> ddtheta_l (the IMU's tangential acceleration divided by its lever arm).

No rclpy here.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

__all__ = ['FRF', 'h1_frf', 'sine_by_sine_frf', 'convert_frf', 'sampled_to_continuous',
           'zoh_factor', 'backward_difference_factor', 'transmissibility', 'KINDS']

KINDS = ('position', 'velocity', 'acceleration', 'velocity_bd')
_ORDER = {'position': 0, 'velocity': 1, 'acceleration': 2}


@dataclass
class FRF:
    """A measured frequency response: f [Hz] (n,), H (n,) or (n, m) for m outputs, and its
    quality.  For the H1 estimate: ``coherence`` (0..1) and ``n_averages``; for sine by sine:
    ``snr_db`` (fundamental / residual energy).  ``std``: standard error of H (same shape)."""
    f: np.ndarray
    H: np.ndarray
    method: str
    coherence: np.ndarray | None = None
    snr_db: np.ndarray | None = None
    std: np.ndarray | None = None
    n_averages: int | None = None

    def select(self, f_lo: float, f_hi: float) -> 'FRF':
        """The points with f_lo <= f <= f_hi."""
        m = (self.f >= f_lo) & (self.f <= f_hi)
        pick = (lambda a: None if a is None else a[m])
        return FRF(self.f[m], self.H[m], self.method, pick(self.coherence), pick(self.snr_db),
                   pick(self.std), self.n_averages)


# ---------------------------------------------------------------------------------- validation
def _dt(dt) -> float:
    try:
        dt = float(dt)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'dt must be a number of seconds, got {dt!r}') from exc
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f'dt must be finite and > 0, got {dt!r}')
    return dt


def _signals(u, y):
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.ndim != 1:
        raise ValueError(f'u must be 1-D (samples,), got shape {u.shape}')
    if y.ndim not in (1, 2) or y.shape[0] != u.shape[0]:
        raise ValueError(f'y must be (samples,) or (samples, outputs) with as many samples as u '
                         f'({u.shape[0]}), got shape {y.shape}')
    if not np.all(np.isfinite(u)):
        raise ValueError(f'u has {np.count_nonzero(~np.isfinite(u))} non-finite samples')
    if not np.all(np.isfinite(y)):
        raise ValueError(f'y has {np.count_nonzero(~np.isfinite(y))} non-finite samples')
    return u, y


def _freqs(f):
    f = np.asarray(f, dtype=float)
    if f.ndim != 1 or f.size == 0:
        raise ValueError(f'f must be a non-empty 1-D array of frequencies [Hz], got shape '
                         f'{f.shape}')
    if not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise ValueError('f must be finite and > 0 [Hz]')
    return f


def _frf_pair(f, H):
    f = _freqs(f)
    H = np.asarray(H, dtype=complex)
    if H.shape[:1] != f.shape:
        raise ValueError(f'H must have one row per frequency ({f.size}), got shape {H.shape}')
    if not np.all(np.isfinite(H)):
        raise ValueError('H has non-finite values')
    return f, H


def _col(f, H):
    """f shaped to broadcast against H (n,) or (n, m)."""
    return f.reshape((-1,) + (1,) * (H.ndim - 1))


# ---------------------------------------------------------------------------------- H1 (sweep)
def h1_frf(u, y, dt, nperseg: int | None = None, resolution_hz: float = 0.5,
           window='hann', overlap: float = 0.5, detrend='linear', band=None) -> FRF:
    """H1 estimate S_uy / S_uu of u -> y with coherence, from a sweep (sec 2.5).

    u (T,): the input (the injected torque u_ref); y (T,) or (T, m): outputs.  ``nperseg``
    samples per Welch segment (default 1 / (resolution_hz dt): 0.5 Hz bins, 2 s segments at
    2 kHz); ``window`` any scipy.signal.get_window spec; ``overlap`` fraction in [0, 1);
    ``detrend`` per segment ('linear' by default: the motor position of a joint identified with
    Kp = 0 drifts; 'constant' or False also accepted).  ``band`` (f_lo, f_hi) [Hz] keeps the bins
    inside it (default: every bin above 0 Hz).  Returns an :class:`FRF` with coherence, the
    number of segments averaged and the standard (RMS complex) error
    std = |H| sqrt((1 - gamma^2) / (n_eff gamma^2)), n_eff the number of segments reduced for
    their overlap (Welch's correlation, see the code).  The coherence itself is estimated, so
    std is approximate where gamma^2 is low or few segments are averaged.

    Keep the band inside the sweep's (f0, f1): the bins at its ends see its start and stop.
    A bin with few cycles per segment (f nperseg dt < ~5) is biased by the window's slope
    wherever a differencing filter acts on the output (the velocity, the cascade C of eq 2.12
    on theta_m: of order 1 / (2 pi f nperseg dt)); use a finer resolution there."""
    dt = _dt(dt)
    u, y = _signals(u, y)
    if nperseg is None:
        try:
            resolution_hz = float(resolution_hz)
        except (TypeError, ValueError) as exc:
            raise ValueError(f'resolution_hz must be a number, got {resolution_hz!r}') from exc
        if not np.isfinite(resolution_hz) or resolution_hz <= 0:
            raise ValueError(f'resolution_hz must be finite and > 0, got {resolution_hz!r}')
        nperseg = int(round(1.0 / (resolution_hz * dt)))
    if isinstance(nperseg, (bool, np.bool_)) or not isinstance(nperseg, (int, np.integer)):
        raise ValueError(f'nperseg must be an integer, got {nperseg!r}')
    if not 8 <= nperseg <= u.size:
        raise ValueError(f'nperseg must be in [8, samples={u.size}], got {nperseg}')
    overlap = float(overlap)
    if not 0.0 <= overlap < 1.0:
        raise ValueError(f'overlap must be in [0, 1), got {overlap}')
    noverlap = int(round(overlap * nperseg))
    fs = 1.0 / dt
    yy = y if y.ndim == 2 else y[:, None]
    kw = dict(fs=fs, window=window, nperseg=int(nperseg), noverlap=noverlap, detrend=detrend,
              axis=0)
    f, s_uu = signal.welch(u, **kw)
    _, s_uy = signal.csd(u[:, None], yy, **kw)
    _, s_yy = signal.welch(yy, **kw)
    lo, hi = (0.0, np.inf) if band is None else _band(band)
    keep = (f > 0) & (f >= lo) & (f <= hi)
    if not np.any(keep):
        raise ValueError(f'no frequency bin of {fs / nperseg:g} Hz spacing inside the band '
                         f'{band}')
    f, s_uu, s_uy, s_yy = f[keep], s_uu[keep], s_uy[keep], s_yy[keep]
    with np.errstate(divide='ignore', invalid='ignore'):
        H = s_uy / s_uu[:, None]
        coh = np.abs(s_uy) ** 2 / (s_uu[:, None] * s_yy)
    coh = np.clip(np.nan_to_num(coh, nan=0.0), 0.0, 1.0)
    n_seg = 1 + (u.size - nperseg) // (nperseg - noverlap)
    # overlapping segments are correlated: Welch's (1967) correlation of two periodograms
    # shifted by D samples is c = (sum w_n w_{n+D})^2 / (sum w_n^2)^2 (1/36 for Hann at 50 %);
    # the variance of the average then grows by (1 + 2 c) for many segments
    w = signal.get_window(window, int(nperseg))
    step = int(nperseg) - noverlap
    c = (np.dot(w[:-step], w[step:]) / np.dot(w, w)) ** 2 if noverlap else 0.0
    n_eff = n_seg / (1.0 + 2.0 * c)
    with np.errstate(divide='ignore', invalid='ignore'):
        std = np.abs(H) * np.sqrt((1.0 - coh) / (n_eff * coh))
    if y.ndim == 1:
        H, coh, std = H[:, 0], coh[:, 0], std[:, 0]
    return FRF(f, H, 'h1', coherence=coh, std=std, n_averages=int(n_seg))


def _band(band):
    try:
        lo, hi = (float(b) for b in band)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'band must be (f_lo, f_hi) in Hz, got {band!r}') from exc
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo < hi):
        raise ValueError(f'band must satisfy 0 <= f_lo < f_hi (finite), got {band!r}')
    return lo, hi


# ------------------------------------------------------------------------ sine by sine (lock-in)
def _segment_table(segments, T, dt):
    try:
        freqs = np.asarray(segments['freq_hz'], dtype=float).reshape(-1)
        start = np.asarray(segments['start']).reshape(-1)
        stop = np.asarray(segments['stop']).reshape(-1)
    except (KeyError, ValueError, TypeError, IndexError) as exc:
        raise ValueError('segments must have fields freq_hz, start, stop (the table of '
                         'flexbot_control.excitation.sine_by_sine)') from exc
    if not (freqs.size == start.size == stop.size) or freqs.size == 0:
        raise ValueError('segments must hold at least one row with freq_hz, start, stop')
    if not np.all(np.isfinite(freqs)) or np.any(freqs <= 0) or np.any(freqs >= 0.5 / dt):
        raise ValueError(f'segment frequencies must be in (0, Nyquist={0.5 / dt:g} Hz), got '
                         f'{freqs.tolist()}')
    if not (np.issubdtype(start.dtype, np.integer) and np.issubdtype(stop.dtype, np.integer)):
        raise ValueError('segment start/stop must be integer sample indices')
    if np.any(start < 0) or np.any(stop > T) or np.any(stop <= start):
        raise ValueError(f'segments must satisfy 0 <= start < stop <= samples ({T})')
    return freqs, start.astype(np.int64), stop.astype(np.int64)


def sine_by_sine_frf(u, y, dt, segments, detrend_order: int = 1) -> FRF:
    """Sine-by-sine estimate (sec 2.5): one H per row of ``segments`` (fields freq_hz, start,
    stop: the analysed dwell [start, stop) of whole periods after the settle time).

    In each dwell, u and every column of y are fitted by linear least squares with
    cos(w t), sin(w t) and Legendre polynomials of orders 0..``detrend_order`` in the dwell's
    normalised time (offset, drift), w = 2 pi freq_hz, t from the dwell's first sample; the
    phasor of a cos + b sin is a - j b and H = Y / U.  For a stable LTI system in steady state
    and no noise this is exact whatever the dwell's length.  Every dwell is fitted at once
    (np.add.reduceat over the concatenated dwells, batched 2 + p normal equations).

    Returns an :class:`FRF` at the segment frequencies with ``snr_db`` = 10 log10(energy of the
    fitted sinusoid / residual energy) of each output and ``std``, the standard error of H from
    the regression (residual variance RSS / (n - p) times the covariance of (a, b), for the
    outputs and, to first order, the input)."""
    dt = _dt(dt)
    u, y = _signals(u, y)
    if isinstance(detrend_order, (bool, np.bool_)) or not isinstance(detrend_order,
                                                                       (int, np.integer)):
        raise ValueError(f'detrend_order must be an integer >= 0, got {detrend_order!r}')
    if detrend_order < 0 or detrend_order > 3:
        raise ValueError(f'detrend_order must be in 0..3, got {detrend_order}')
    freqs, start, stop = _segment_table(segments, u.size, dt)
    n_par = 3 + int(detrend_order)
    lengths = stop - start
    if np.any(lengths <= n_par):
        raise ValueError(f'each dwell needs more than {n_par} samples')
    data = np.column_stack([u, y if y.ndim == 2 else y[:, None]])        # (T, 1 + m)
    # the concatenated dwells: segment id and sample offset of every analysed sample
    bounds = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    seg = np.repeat(np.arange(freqs.size), lengths)
    offset = np.arange(lengths.sum()) - bounds[seg]
    d = data[start[seg] + offset]                                        # (M, 1 + m)
    phase = 2.0 * np.pi * freqs[seg] * (offset * dt)
    tau = 2.0 * offset / (lengths[seg] - 1) - 1.0                       # [-1, 1] in each dwell
    reg = [np.cos(phase), np.sin(phase)]
    reg += [np.polynomial.legendre.legval(tau, np.eye(detrend_order + 1)[k])
            for k in range(detrend_order + 1)]
    phi = np.stack(reg, axis=1)                                          # (M, p)
    gram = np.add.reduceat(phi[:, :, None] * phi[:, None, :], bounds, axis=0)   # (S, p, p)
    rhs = np.add.reduceat(phi[:, :, None] * d[:, None, :], bounds, axis=0)      # (S, p, 1+m)
    coef = np.linalg.solve(gram, rhs)                                    # (S, p, 1+m)
    fit_all = np.einsum('np,npc->nc', phi, coef[seg])
    fit_sin = np.einsum('np,npc->nc', phi[:, :2], coef[seg, :2])
    rss = np.add.reduceat((d - fit_all) ** 2, bounds, axis=0)            # (S, 1+m)
    e_sin = np.add.reduceat(fit_sin ** 2, bounds, axis=0)
    phasor = coef[:, 0, :] - 1j * coef[:, 1, :]                          # (S, 1+m)
    U = phasor[:, :1]
    if np.any(np.abs(U) == 0):
        raise ValueError('the input has no component at a segment frequency')
    H = phasor[:, 1:] / U
    # covariance of (a, b): sigma^2 [(Phi^T Phi)^-1]_{ab}; variance of the phasor = var a + var b
    inv = np.linalg.inv(gram)
    var_scale = inv[:, 0, 0] + inv[:, 1, 1]                              # (S,)
    sigma2 = rss / (lengths[:, None] - n_par)
    var_ph = sigma2 * var_scale[:, None]
    with np.errstate(divide='ignore', invalid='ignore'):
        rel = var_ph[:, 1:] / np.abs(phasor[:, 1:]) ** 2 + var_ph[:, :1] / np.abs(U) ** 2
        std = np.abs(H) * np.sqrt(rel)
        snr = 10.0 * np.log10(e_sin[:, 1:] / rss[:, 1:])
    snr = np.where(np.isnan(snr), np.inf, snr)
    if y.ndim == 1:
        H, std, snr = H[:, 0], std[:, 0], snr[:, 0]
    return FRF(freqs.copy(), H, 'sine_by_sine', snr_db=snr, std=std)


# ---------------------------------------------------------------------------------- conversions
def zoh_factor(f, dt) -> np.ndarray:
    """The zero-order hold seen at the samples: Z(w) = (1 - exp(-j w dt)) / (j w dt)
    = exp(-j w dt/2) sinc(w dt / 2).  A sampled record of a continuous plant G driven through a
    ZOH has H(e^{j w dt}) = G(j w) Z(w) up to aliasing (|error| ~ (w dt)^4 for a plant falling
    like 1/s^2: 1e-4 at 100 Hz, 2 kHz)."""
    f = _freqs(f)
    x = 2.0 * np.pi * f * _dt(dt)
    return np.exp(-0.5j * x) * np.sinc(x / (2.0 * np.pi))


def backward_difference_factor(f, dt) -> np.ndarray:
    """(1 - exp(-j w dt)) / dt: the encoders' velocity (theta_k - theta_{k-1}) / dt of a sampled
    position, as flexbot_sim.sensors.MotorEncoders gives it."""
    f = _freqs(f)
    dt = _dt(dt)
    return (1.0 - np.exp(-2j * np.pi * f * dt)) / dt


def convert_frf(f, H, source: str, target: str, dt: float | None = None) -> np.ndarray:
    """Express an FRF u -> (one output) as u -> another derivative of the same output.

    Kinds: 'position', 'velocity', 'acceleration' (continuous time derivatives: factors of
    j w), and 'velocity_bd' (the backward-difference velocity of the sampled position, factor
    (1 - exp(-j w dt)) / dt relative to 'position'; needs ``dt``).  E.g. a measured
    u -> theta_m becomes u -> dtheta_m ('position' -> 'velocity'), the encoders' velocity record
    becomes a position response ('velocity_bd' -> 'position'), a load acceleration becomes a
    load position response ('acceleration' -> 'position')."""
    f, H = _frf_pair(f, H)
    for name, kind in (('source', source), ('target', target)):
        if kind not in KINDS:
            raise ValueError(f'{name} kind must be one of {list(KINDS)}, got {kind!r}')
    jw = _col(f, H) * 2j * np.pi
    out = H
    if source == 'velocity_bd':
        if dt is None:
            raise ValueError("'velocity_bd' needs the sample time dt")
        out = out / backward_difference_factor(f, dt).reshape(jw.shape)
    else:
        out = out / jw ** _ORDER[source]
    # out is now u -> position
    if target == 'velocity_bd':
        if dt is None:
            raise ValueError("'velocity_bd' needs the sample time dt")
        return out * backward_difference_factor(f, dt).reshape(jw.shape)
    return out * jw ** _ORDER[target]


def sampled_to_continuous(f, H, dt, output: str = 'position') -> np.ndarray:
    """The continuous-time plant G(j w) behind a sampled FRF H of a ZOH-driven record.

    ``output`` 'position': H is u_k -> theta(k dt) (the encoder position), G = H / Z(w);
    'velocity_bd': H is u_k -> the backward-difference velocity, returned as the continuous
    velocity response j w G = H / (Z(w) (1 - exp(-j w dt)) / (j w dt)) = H exp(j w dt) /
    sinc^2(w dt / 2); 'velocity' (the true velocity sampled) or 'acceleration': G = H / Z(w)
    of that output.  Z is :func:`zoh_factor`; aliasing is neglected (see there)."""
    f, H = _frf_pair(f, H)
    z = zoh_factor(f, dt).reshape(_col(f, H).shape)
    if output in ('position', 'velocity', 'acceleration'):
        return H / z
    if output == 'velocity_bd':
        jw = 2j * np.pi * _col(f, H)
        return H / (z * backward_difference_factor(f, dt).reshape(jw.shape) / jw)
    raise ValueError(f"output must be 'position', 'velocity', 'acceleration' or 'velocity_bd', "
                     f'got {output!r}')


def transmissibility(f, N: float, Jl: float, kj: float, dj: float) -> np.ndarray:
    """ddtheta_l / dtheta_m of the two-mass joint, eq 2.8 divided by eq 2.7:
    s (d_j s + k_j) / (N (J_l s^2 + d_j s + k_j)) at s = j 2 pi f.  Multiplies a measured
    u -> dtheta_m into the u -> ddtheta_l the IMU should see (and divides back)."""
    f = _freqs(f)
    vals = {'N': N, 'Jl': Jl, 'kj': kj, 'dj': dj}
    for name, v in vals.items():
        if not np.isfinite(v) or v < 0 or (v == 0 and name != 'dj'):
            raise ValueError(f'{name} must be finite and > 0 (dj >= 0), got {v!r}')
    s = 2j * np.pi * f
    return s * (dj * s + kj) / (N * (Jl * s ** 2 + dj * s + kj))
