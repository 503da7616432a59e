"""Stepsize selection for the ESC gain update (sec 3.5, eq 3.16).

alpha_k = alpha_0 alpha_r^n_k (eq 3.16).  The text's logic tree for n_k (Fig 3.4) is not in
the text; this is the tree used here.  Candidate x(n) = x_k - alpha_0 alpha_r^n d (d: the scaled
descent direction of eq 3.2 from :class:`flexbot_tuning.esc.ExtremumSeeker`)::

    n = 0
    +-> x(n) = x_k - alpha_0 alpha_r^n d
    |   [1] every gain finite and > 0 ? ------------------------- no --+
    |   [2] max_i |x_i(n) - x_k,i| / x_k,i <= max_relative_step ? - no --+   (if set)
    |   [3] every continuous closed-loop pole of every joint          |
    |       (eq 2.7 under eq 2.12) left of -sigma_0 ? --------------- no --+
    |   [4] the servo's sampled check (dt = 0.5 ms, backward-         |
    |       difference velocity, no extra delay) passes ? ---------- no --+
    |       ([3] and [4] also at the corners x(n) +- margin, if set)     |
    |   [5] (require_decrease) predicted combined objective           |
    |       J_lin(x(n)) + B(x(n)) <= J + B at x_k ? ----------------- no --+
    |   all yes: ACCEPT x(n), alpha_k = alpha_0 alpha_r^n              |
    |                                                                  |
    +-- n <- n + 1  <---------------------------------------------------+
        n > n_max: REFUSE, stay at x_k (alpha_k = 0)

In DOB mode (``barrier`` a :class:`flexbot_tuning.dob_barrier.DobBarrier`) checks [3] and [4]
are the framework's: C_t^-1 stable and eq 4.7's small-gain margin < 1 on the continuous blocks
[3], on the sampled blocks plus the servo's refusal rule (C_ue* of eq 4.3 stable) [4]; the
closed-loop poles of C_t alone on the plant do not matter there (ch. 4).  Each decision lists
the check that cut every reduced candidate (``StepDecision.cuts``), so a run can say whether
the barrier or the step cap [2] made it shorten a step.

[1] keeps the cascade's structure (eq 2.12 with positive gains); [2] keeps eq 3.9's "small
stepsize" assumption measurable (off by default); [3] is the barrier's domain (sec 3.4: the
poles must never cross -sigma_0); with ``margin`` (the tuner: the perturbation amplitudes
a_i x_1,i of eq 3.4) [3] and [4] hold at the 2^3 corners of the box x(n) +- margin too (the same
sign pattern for every joint's (Kp, Kv, Ki): the joints' checks are independent, so the 8
patterns cover every joint's 8 corners), since the iterations after the step run x(n) + eps_n
and one outside the domain is not run (the tuner refuses it and restarts the estimator; seen on
J1 with the faster D_k of flexbot_tuning.esc.AdaptiveScale: the slow pole ~ -Ki/Kv reached
-sigma_0 at the perturbation's corner while the centre was inside); [4] is the servo's own refusal rule (a step it would refuse is
never proposed); [5] uses what can be computed before the experiment: the measured cost's
first-order model plus the barrier evaluated exactly (sec 3.5).  The cheap checks come first.
No rclpy here.
"""
from __future__ import annotations

import itertools
from typing import Callable, Optional

import numpy as np

from .barrier import Barrier
from .esc import StepDecision


def step_size(alpha0: float, alpha_r: float, n: int) -> float:
    """Eq 3.16: alpha_0 alpha_r^n."""
    for v, name in ((alpha0, 'alpha0'), (alpha_r, 'alpha_r')):
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f'{name} must be finite and > 0, got {v!r}')
    if alpha_r >= 1:
        raise ValueError(f'alpha_r must be < 1 (a reduction ratio), got {alpha_r}')
    if int(n) != n or n < 0:
        raise ValueError(f'n must be an integer >= 0, got {n!r}')
    return float(alpha0 * alpha_r ** int(n))


class StepSizeRule:
    """The tree of the module docstring, callable as a step rule of
    :class:`flexbot_tuning.esc.ExtremumSeeker`: ``rule(x, direction, alpha0, alpha_r, predict)``
    -> :class:`~flexbot_tuning.esc.StepDecision`.

    ``barrier``: a :class:`~flexbot_tuning.barrier.Barrier` (models, sigma_0, sampled dt);
    ``n_max``: the largest reduction exponent tried; ``require_decrease``: check [5] (needs
    ``predict``); ``max_relative_step``: check [2] (None: off); ``margin``: absolute half-widths
    (one per gain, or a scalar) of the box whose corners must pass [3] and [4] too (None: the
    candidate only)."""

    def __init__(self, barrier: Barrier, n_max: int = 12, require_decrease: bool = False,
                 max_relative_step: Optional[float] = None, margin=None):
        if not (isinstance(barrier, Barrier) or all(
                callable(getattr(barrier, m, None)) for m in ('continuous_ok', 'sampled_ok',
                                                               'value'))):
            raise ValueError(f'barrier must be a flexbot_tuning.barrier.Barrier or have its '
                             f'continuous_ok, sampled_ok and value (e.g. flexbot_tuning.'
                             f'dob_barrier.DobBarrier), got {type(barrier).__name__}')
        if int(n_max) != n_max or n_max < 0:
            raise ValueError(f'n_max must be an integer >= 0, got {n_max!r}')
        if max_relative_step is not None and not (np.isfinite(max_relative_step)
                                                  and max_relative_step > 0):
            raise ValueError(f'max_relative_step must be > 0 or None, got {max_relative_step!r}')
        self.barrier = barrier
        self.n_max = int(n_max)
        self.require_decrease = bool(require_decrease)
        self.max_relative_step = max_relative_step
        self.margin = None
        if margin is not None:
            m = np.array(margin, dtype=float).ravel()
            if m.size == 0 or not np.all(np.isfinite(m)) or np.any(m < 0) or (
                    m.size != 1 and m.size % 3):
                raise ValueError(f'margin must be finite and >= 0, a scalar or 3 per joint, '
                                 f'got {margin!r}')
            self.margin = m

    def _corners(self, x_new):
        """x_new + the margin box's 8 sign patterns (Kp, Kv, Ki the same for every joint)."""
        m = np.broadcast_to(self.margin, x_new.shape) if self.margin.size == 1 else self.margin
        if m.shape != x_new.shape:
            raise ValueError(f'margin has {m.size} entries, the gains {x_new.size}')
        for signs in itertools.product((-1.0, 1.0), repeat=3):
            yield x_new + np.tile(signs, x_new.size // 3) * m

    def check(self, x_k, x_new, predict: Optional[Callable] = None,
              current: Optional[float] = None) -> tuple[bool, str]:
        """Checks [1]-[5] of the tree for one candidate; (ok, reason of the first failure)."""
        if not np.all(np.isfinite(x_new)) or np.any(x_new <= 0):
            return False, '[1] a gain is not finite and positive'
        if self.max_relative_step is not None:
            rel = float(np.max(np.abs(x_new - x_k) / x_k))
            if rel > self.max_relative_step:
                return False, f'[2] relative change {rel:.3g} > {self.max_relative_step:g}'
        ok, why = self.barrier.continuous_ok(x_new)
        if not ok:
            return False, f'[3] {why}'
        ok, why = self.barrier.sampled_ok(x_new)
        if not ok:
            return False, f'[4] {why}'
        if self.margin is not None:
            for corner in self._corners(x_new):
                ok, why = self.barrier.continuous_ok(corner)
                if not ok:
                    return False, f'[3] at a perturbation corner: {why}'
            for corner in self._corners(x_new):
                ok, why = self.barrier.sampled_ok(corner)
                if not ok:
                    return False, f'[4] at a perturbation corner: {why}'
        if self.require_decrease and predict is not None:
            new = float(predict(x_new))
            if not new <= current:
                return False, f'[5] predicted objective {new:.6g} > {current:.6g}'
        return True, 'accepted'

    def __call__(self, x, direction, alpha0: float, alpha_r: float,
                 predict: Optional[Callable] = None) -> StepDecision:
        x = np.asarray(x, dtype=float).ravel()
        d = np.asarray(direction, dtype=float).ravel()
        if x.shape != d.shape:
            raise ValueError(f'x and direction differ in size: {x.size} vs {d.size}')
        if not np.all(np.isfinite(x)) or np.any(x <= 0):
            raise ValueError(f'current gains must be finite and > 0, got {x}')
        if not np.all(np.isfinite(d)):
            raise ValueError(f'direction must be finite, got {d}')
        if self.require_decrease and predict is None:
            raise ValueError('require_decrease needs a predict(x) callable')
        current = float(predict(x)) if (self.require_decrease and predict) else None
        reason = ''
        cuts = []                   # the check that cut each reduced candidate: '[2]', ...
        for n in range(self.n_max + 1):
            alpha = step_size(alpha0, alpha_r, n)
            cand = x - alpha * d
            ok, reason = self.check(x, cand, predict, current)
            if ok:
                why = (f' (cut by {", ".join(sorted(set(cuts)))})' if cuts else '')
                return StepDecision(cand, n, alpha, True, f'n = {n}: accepted{why}',
                                    tuple(cuts))
            cuts.append(reason[:3])
        return StepDecision(x.copy(), self.n_max, 0.0, False,
                            f'refused after n = {self.n_max} (last: {reason}); stay', tuple(cuts))
