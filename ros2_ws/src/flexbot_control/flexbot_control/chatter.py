"""Chatter: sustained high-frequency oscillation of a joint's torque (or of the IMU), no rclpy.

Sec. 3.7: raising J4's or J6's velocity gain Kv "beyond a certain value would abruptly cause the
joint to chatter significantly".  A joint whose sampled velocity loop has lost its margin
oscillates near the frequency where the loop's phase lag reaches 180 deg (a few hundred Hz on
this arm), far above the task's motion (< 10 Hz) and above the reducer modes.  What tells that
apart from the motion and from the encoder's quantisation noise is the first difference of the
signal, d_k = x_k - x_{k-1} (gain 2 sin(w dt / 2): 0.03 at 10 Hz, 0.9 at 300 Hz for dt = 0.5 ms).

Definition (the threshold, per joint): the joint chatters when the RMS of d over consecutive
blocks of ``block`` seconds (10 ms) stays above ``level`` times the signal's scale (for the
motor torque: ``level = 0.01`` of the torque limit) for ``hold`` seconds (0.1 s) without a
break.  A sustained sine of amplitude A at frequency f has RMS(d) = sqrt(2) A sin(pi f dt), so
at 300 Hz the threshold is an oscillation of ~1.6 % of the torque limit (J4: 0.08 N m); the
quantisation noise of the encoder velocity (one count per sample = 0.012 rad/s at 2^20 counts
per turn) times Kv stays below 0.2 % of the limit for every Kv this arm tolerates, and a
motion below 10 Hz that used the whole torque range gives less than 0.1 %.  A decaying
oscillation (a stable loop ringing after a transient) drops below the level before ``hold``
unless its decay time is longer than ~0.1 s, i.e. unless the loop is practically marginal.

Two forms of the same test:

* :class:`ChatterDetector` -- per sample, for the servo's hot path: preallocated, O(1) per
  sample (4 ufuncs per sample, a few more once per block), no allocation;
  ``update(x)`` returns True at the sample the verdict is reached.
* :func:`detect` -- offline on recorded signals (T, n): the same blocks and run, vectorised;
  returns where each channel first met the definition.  :func:`tail_level` is the RMS of d
  over a window (e.g. after the motion) in units of the scale, with the dominant frequency.
"""
from __future__ import annotations

import math

import numpy as np

LEVEL = 0.01        # RMS of the first difference, in units of the scale (torque limit)
BLOCK = 0.01        # s, block over which the RMS is taken
HOLD = 0.1          # s, the level must hold this long (consecutive blocks)



def _blocks(dt, block, hold):
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f'dt must be finite and > 0, got {dt!r}')
    nb = max(1, int(round(block / dt)))
    nh = max(1, int(math.ceil(hold / (nb * dt) - 1e-9)))
    return nb, nh


def _scale(scale, n):
    s = np.array(scale, dtype=float)
    if s.ndim == 0:
        s = np.full(n, float(s))
    if s.shape != (n,) or not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise ValueError(f'scale must be {n} finite values > 0, got {scale!r}')
    return s


class ChatterDetector:
    """Per-sample chatter test of n channels (see the module docstring).

    ``ChatterDetector(scale, dt, level=LEVEL, block=BLOCK, hold=HOLD)``: ``scale`` (n,) the
    signal's scale (the torque limit for motor torques [N m]).  Call :meth:`reset` with the
    first sample of a run, then :meth:`update` with each sample (an array of n floats; it is
    only read).  After a True: ``channel`` (index of the chattering channel), ``time`` (s since
    the reset at which the verdict came), ``levels`` (n,) the RMS of d of the last block in
    units of the scale, and :meth:`message`.  ``peak`` (n,) the largest block level so far."""

    def __init__(self, scale, dt: float, level: float = LEVEL, block: float = BLOCK,
                 hold: float = HOLD):
        self.dt = float(dt)
        self.nb, self.nh = _blocks(self.dt, block, hold)
        if not (math.isfinite(level) and level > 0):
            raise ValueError(f'level must be > 0, got {level!r}')
        self.level = float(level)
        s = np.array(scale, dtype=float)
        self.n = 1 if s.ndim == 0 else s.shape[0]
        self.scale = _scale(scale, self.n)
        # block sum of d^2 above this means the block's RMS is above level * scale
        self._thr = (self.level * self.scale) ** 2 * self.nb
        self._prev = np.zeros(self.n)
        self._d = np.zeros(self.n)
        self._acc = np.zeros(self.n)
        # float64 throughout: a mixed-dtype ufunc with out= allocates a casting buffer
        self._tmp = np.zeros(self.n)
        self._above = np.zeros(self.n)
        self._run = np.zeros(self.n)
        self._zeros = np.zeros(self.n)
        self._ones = np.ones(self.n)
        self._held = np.full(self.n, self.nh - 0.5)        # run >= nh  <=>  run - held > 0
        self.levels = np.zeros(self.n)
        self.peak = np.zeros(self.n)
        self._k = 0
        self._samples = 0
        self.channel = -1
        self.time = math.nan
        self.chattering = False

    def reset(self, x0) -> None:
        """Start a run at sample x0 (the first difference starts from it)."""
        np.copyto(self._prev, x0)
        self._acc.fill(0.0)
        self._run.fill(0)
        self.levels.fill(0.0)
        self.peak.fill(0.0)
        self._k = 0
        self._samples = 0
        self.channel = -1
        self.time = math.nan
        self.chattering = False

    def update(self, x) -> bool:
        """One sample (hot path): True when a channel has just met the definition (and on
        every later sample until :meth:`reset`)."""
        d = self._d
        np.subtract(x, self._prev, out=d)
        np.copyto(self._prev, x)
        np.multiply(d, d, out=d)
        np.add(self._acc, d, out=self._acc)
        self._samples += 1
        k = self._k + 1
        if k < self.nb:
            self._k = k
            return self.chattering
        self._k = 0
        return self._end_block()

    def _end_block(self) -> bool:
        acc, run = self._acc, self._run
        tmp = self._tmp
        np.subtract(acc, self._thr, out=tmp)
        np.heaviside(tmp, self._zeros, out=self._above)    # 1.0 above the level, else 0.0
        np.add(run, self._ones, out=run)
        np.multiply(run, self._above, out=run)             # consecutive blocks above
        np.multiply(acc, 1.0 / self.nb, out=acc)        # mean square of the block
        np.sqrt(acc, out=self.levels)
        np.divide(self.levels, self.scale, out=self.levels)
        np.maximum(self.peak, self.levels, out=self.peak)
        acc.fill(0.0)
        # any run >= nh, without a reduction's buffer (np.maximum.reduce allocates ~1 kB)
        np.subtract(run, self._held, out=tmp)
        np.heaviside(tmp, self._zeros, out=tmp)
        if not self.chattering and np.dot(tmp, self._ones) > 0.0:
            self.chattering = True
            self.channel = int(np.argmax(run))
            self.time = self._samples * self.dt
        return self.chattering

    def message(self, names=None) -> str:
        """A sentence for a status: which channel chatters, since when, how strongly."""
        if not self.chattering:
            return 'no chatter'
        j = self.channel
        name = names[j] if names is not None else f'channel {j}'
        return (f'{name} chatters: first-difference RMS {self.levels[j]:.3g} of its scale '
                f'(> {self.level:g}) for {self.nh * self.nb * self.dt:g} s, verdict at '
                f'{self.time:.3f} s')


def detect(x, dt: float, scale, level: float = LEVEL, block: float = BLOCK,
           hold: float = HOLD):
    """Offline form of :class:`ChatterDetector` on recorded signals ``x`` (T, n) (or (T,)).

    Returns (chatters (n,) bool, first (n,) sample index at which each channel met the
    definition, -1 if never, levels (n_blocks, n) the block RMS of d in units of the scale).
    The same blocks as the detector run from sample 0 (its reset sample), so both give the same
    verdict at the same sample."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ValueError(f'x must have shape (T,) or (T, n), got {x.shape}')
    T, n = x.shape
    s = _scale(scale, n)
    nb, nh = _blocks(float(dt), block, hold)
    d2 = np.zeros((T, n))
    d2[1:] = np.diff(x, axis=0) ** 2
    nblk = (T - 1) // nb
    # the detector's blocks: samples 1..nb, nb+1..2nb, ... (sample 0 is the reset)
    sums = d2[1:1 + nblk * nb].reshape(nblk, nb, n).sum(axis=1)
    levels = np.sqrt(sums / nb) / s
    above = sums > (level * s) ** 2 * nb
    first = np.full(n, -1, dtype=np.int64)
    run = np.zeros(n, dtype=np.int64)
    for b in range(nblk):
        run = (run + 1) * above[b]
        hit = (run >= nh) & (first < 0)
        first[hit] = (b + 1) * nb
    return first >= 0, first, levels


def tail_level(x, dt: float, scale, start: int = 0, stop: int | None = None):
    """RMS of the first difference of ``x`` (T, n) over samples [start, stop) in units of
    ``scale``, and the frequency [Hz] of the largest spectral line of x there (Hann window,
    mean removed).  Returns (levels (n,), freq (n,))."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    seg = x[start:stop]
    if seg.shape[0] < 4:
        raise ValueError('the window needs at least 4 samples')
    n = seg.shape[1]
    s = _scale(scale, n)
    lv = np.sqrt(np.mean(np.diff(seg, axis=0) ** 2, axis=0)) / s
    w = np.hanning(seg.shape[0])[:, None]
    spec = np.abs(np.fft.rfft((seg - seg.mean(axis=0)) * w, axis=0))
    spec[0] = 0.0
    f = np.fft.rfftfreq(seg.shape[0], dt)[np.argmax(spec, axis=0)]
    return lv, f
