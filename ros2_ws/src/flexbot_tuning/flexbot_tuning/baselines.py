"""Black-box baselines for the ESC tuner (issue 12 item 6), driving the same servo services.

The same problem as the tuner's: the gains of the tuned joints, the cost of eq 3.27 over those
joints (:func:`flexbot_tuning.tuning_run.performance_cost`), one task iteration per evaluation,
the same budget and starting gains.  The search space is a box around the initial gains x_1,
[x_1 / box, x_1 * box] per gain, searched in u = log(x / x_1) / log(box) in [-1, 1] (the gains
differ by two orders; the log makes the box symmetric).  An iteration that is refused by the
servo's set_gains or comes back not ok is a failure with the penalty cost ``penalty`` times
J(x_1).  The first evaluation of every method is x_1 itself.

* :func:`run_optuna_tpe`: optuna's TPESampler (seeded), x_1 enqueued as the first trial.
* :func:`run_cmaes`: the ``cmaes`` package's CMA (mean x_1, sigma 0.3 in u, bounds, default
  population 7 for 3 gains), ask/tell per generation.
* :func:`run_nelder_mead`: scipy.optimize.minimize Nelder-Mead with bounds, an initial simplex
  of x_1 and x_1 moved by 0.15 in u (10 % in the gains for box 2, like the ESC amplitude).
* :func:`run_spsa`: simultaneous-perturbation stochastic approximation (Spall's gains
  a_k = a/(k+1+A)^0.602, c_k = c/(k+1)^0.101), two evaluations per step; hand-written (scipy has
  none), 20 lines.

No rclpy here: ``servo`` is a :class:`flexbot_tuning.tuning_run.ServoPort`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .tuning_run import OK, REFUSED, gains_dict, iterations_to_fraction, performance_cost


@dataclass
class Evaluation:
    gains: np.ndarray
    status: str
    performance: float     # nan when not ok
    cost: float            # performance, or the penalty


@dataclass
class BaselineResult:
    method: str
    evaluations: list = field(default_factory=list)
    recommended: np.ndarray = None

    @property
    def performance(self):
        return [e.performance for e in self.evaluations]

    def summary(self) -> dict:
        perf = np.array(self.performance, dtype=float)
        ok = np.isfinite(perf)
        rec = self.recommended
        final = math.nan
        for e in self.evaluations:                  # the recommendation's measured cost
            if rec is not None and np.allclose(e.gains, rec, rtol=1e-12) and e.status == OK:
                final = e.performance
        return {'method': self.method, 'iterations': len(self.evaluations),
                'first': float(perf[0]) if perf.size else math.nan,
                'final': final, 'best': float(np.min(perf[ok])) if ok.any() else math.nan,
                'to_90': iterations_to_fraction(perf),
                'non_ok': int(sum(e.status not in (OK, REFUSED) for e in self.evaluations)),
                'refused': int(sum(e.status == REFUSED for e in self.evaluations)),
                'recommended': None if rec is None else rec.tolist()}


class GainObjective:
    """f(u) = cost of one servo iteration at x = x_1 box^u (see the module docstring)."""

    def __init__(self, servo, joints, x1, box=2.0, penalty=2.0, cost_side='motor', w1=1.0,
                 w2=0.3, gear_ratios=None, budget=65):
        self.servo, self.joints = servo, list(joints)
        self.x1 = np.asarray(x1, dtype=float)
        self.logbox = math.log(float(box))
        self.penalty = float(penalty)
        self.cost_side, self.w1, self.w2 = cost_side, float(w1), float(w2)
        self.gear = gear_ratios
        self.budget = int(budget)
        self.result = None
        self.j1 = None

    def gains(self, u) -> np.ndarray:
        return self.x1 * np.exp(self.logbox * np.clip(np.asarray(u, dtype=float), -1.0, 1.0))

    @property
    def left(self) -> int:
        return self.budget - len(self.result.evaluations)

    def __call__(self, u) -> float:
        x = self.gains(u)
        ok, msg = self.servo.set_gains(gains_dict(self.joints, x))
        status, perf = REFUSED, math.nan
        if ok:
            data = self.servo.run_iteration(False)
            status = data.status
            if status == OK:
                perf = performance_cost(data, self.joints, self.cost_side, self.w1, self.w2,
                                        self.gear)
        if self.j1 is None:
            if not math.isfinite(perf):
                raise RuntimeError(f'the initial gains did not run ok ({status}: {msg})')
            self.j1 = perf
        cost = perf if math.isfinite(perf) else self.penalty * self.j1
        self.result.evaluations.append(Evaluation(x, status, perf, cost))
        return cost

    def best_gains(self) -> np.ndarray:
        ev = [e for e in self.result.evaluations if e.status == OK]
        return min(ev, key=lambda e: e.performance).gains.copy()


def _start(obj, method):
    obj.result = BaselineResult(method)
    obj.j1 = None
    return obj.result


def run_optuna_tpe(obj: GainObjective, seed=0) -> BaselineResult:
    import optuna
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    res = _start(obj, 'optuna TPE')
    names = [f'u{i}' for i in range(obj.x1.size)]
    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=seed))
    study.enqueue_trial({n: 0.0 for n in names})
    study.optimize(lambda t: obj([t.suggest_float(n, -1.0, 1.0) for n in names]),
                   n_trials=obj.budget)
    res.recommended = obj.best_gains()
    return res


def run_cmaes(obj: GainObjective, seed=0, sigma=0.3) -> BaselineResult:
    from cmaes import CMA
    res = _start(obj, 'CMA-ES (cmaes)')
    n = obj.x1.size
    obj(np.zeros(n))                                     # x_1 first, as every method
    opt = CMA(mean=np.zeros(n), sigma=sigma, bounds=np.tile([-1.0, 1.0], (n, 1)), seed=seed)
    while obj.left > 0:
        sols = []
        for _ in range(opt.population_size):
            if obj.left <= 0:
                break
            u = opt.ask()
            sols.append((u, obj(u)))
        if len(sols) < opt.population_size:
            break                                         # budget ends inside a generation
        opt.tell(sols)
    res.recommended = obj.best_gains()
    return res


def run_nelder_mead(obj: GainObjective, step=0.15) -> BaselineResult:
    from scipy.optimize import minimize
    res = _start(obj, 'Nelder-Mead (scipy)')
    n = obj.x1.size
    simplex = np.vstack([np.zeros(n), step * np.eye(n)])
    # Nelder-Mead may stop before the budget (simplex collapsed): no padding iterations
    minimize(obj, np.zeros(n), method='Nelder-Mead', bounds=[(-1.0, 1.0)] * n,
             options={'maxfev': obj.budget, 'initial_simplex': simplex, 'xatol': 1e-4,
                      'fatol': 1e-9})
    res.recommended = obj.best_gains()
    return res


def run_spsa(obj: GainObjective, a=0.05, c=0.1, A=5.0, seed=0) -> BaselineResult:
    """SPSA on f(u), J normalised by J(x_1): u <- u - a_k (f(u + c_k d) - f(u - c_k d)) /
    (2 c_k) d, d a Rademacher vector."""
    res = _start(obj, 'SPSA')
    rng = np.random.default_rng(seed)
    n = obj.x1.size
    u = np.zeros(n)
    obj(u)
    k = 0
    while obj.left >= 2:
        ak, ck = a / (k + 1 + A) ** 0.602, c / (k + 1) ** 0.101
        d = rng.choice([-1.0, 1.0], size=n)
        fp, fm = obj(u + ck * d), obj(u - ck * d)
        u = np.clip(u - ak * (fp - fm) / (2 * ck * obj.j1) * d, -1.0, 1.0)
        k += 1
    if obj.left >= 1:
        obj(u)
    res.recommended = obj.best_gains()
    return res
