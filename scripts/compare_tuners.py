#!/usr/bin/env python3
"""ESC beside black-box optimisers (issue 12 item 6): same task, budget, start, servo.

One stack process, one run of this script: the tuner node's ESC (Tune action, the paper's
parameters), then Optuna TPE, CMA-ES (cmaes), scipy Nelder-Mead and SPSA
(flexbot_tuning.baselines) over the same gains of the same joint, each driving the same servo
services (set_gains with its stability check, run_iteration), from Table 3.1's initial gains,
on arc:<joint>, with the same budget of iterations.  Box [x_1/2, 2 x_1] per gain (--box) for
the black-box methods; a refused or not-ok iteration costs 2 J(x_1).  The servo's iteration is
deterministic (fixed noise seed), which favours the direct-search methods.

Prints per method: final performance cost (ESC: its verified final gains; the others: their
best point), best cost over the run, iterations until 90 % of the run's improvement was
reached, non-ok and refused iterations, the gains recommended, wall time.

Usage: scripts/compare_tuners.py [--joint 1] [--iterations 65] [--methods esc tpe cmaes nm spsa]
       [--esc-alpha0 0.5 5] [--esc-scaling adaptive amplitude] [--esc-margin] [--box 2]
       [--domain N]
"""
import argparse
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from table_3_1 import T31_INITIAL  # noqa: E402
from tuning_graph import TuningGraph, load_average, progress  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--joint', type=int, default=1)
    ap.add_argument('--iterations', type=int, default=65)
    ap.add_argument('--methods', nargs='+', default=['esc', 'tpe', 'cmaes', 'nm', 'spsa'])
    ap.add_argument('--out', default='out/compare_tuners')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--box', type=float, default=2.0,
                    help='black-box search box [x_1/box, box x_1] per gain (default 2)')
    ap.add_argument('--esc-alpha0', type=float, nargs='+', default=[0.5],
                    help='alpha_0 of eq 3.16 for the ESC run(s): one ESC run per '
                    'value (default the paper\'s 0.5)')
    ap.add_argument('--esc-scaling', nargs='+', default=['adaptive'],
                    choices=['adaptive', 'amplitude', 'relative'],
                    help='D_k of eq 3.2 for the ESC run(s) (the tuner\'s scaling parameter; '
                    'one ESC run per value and alpha_0; default adaptive)')
    ap.add_argument('--esc-margin', action='store_true',
                    help='the tuner\'s perturbation_margin: ESC steps keep the perturbation '
                    'box inside the barrier domain (default off, as the tuner)')
    ap.add_argument('--domain', type=int, default=None,
                    help='ROS domain of the stack (default: a random one; scripts/reproduce '
                    'gives each job its own)')
    a = ap.parse_args()
    import numpy as np
    from flexbot_msgs.action import Tune
    from flexbot_msgs.msg import JointGains
    from flexbot_tuning import baselines as B
    from flexbot_tuning.tuning_report import format_table
    from flexbot_tuning.tuning_run import iterations_to_fraction
    name = f'joint_{a.joint}'
    x1 = np.array([T31_INITIAL[k][a.joint - 1] for k in ('kp', 'kv', 'ki')])
    os.makedirs(a.out, exist_ok=True)
    print(f'# {name}: ESC (alpha_0 {a.esc_alpha0}) vs black-box (box {a.box:g}), '
          f'{a.iterations} iterations each, start {x1.tolist()} '
          f'({load_average()} at the start)', flush=True)
    g = TuningGraph(a.domain, {'output_dir': a.out}, log_path=os.path.join(a.out, 'stack.log'))
    rows = []
    try:
        gear = [g.tuner.model(name).N]
        from rclpy.parameter import Parameter
        runs = [(m, a0, sc) for m in a.methods
                for a0 in (a.esc_alpha0 if m == 'esc' else [None])
                for sc in (a.esc_scaling if m == 'esc' else [None])]
        for m, alpha0, scaling in runs:
            t0 = time.perf_counter()
            if m == 'esc':
                g.tuner.set_parameters([Parameter('scaling', value=scaling),
                                        Parameter('perturbation_margin', value=a.esc_margin)])
                goal = Tune.Goal(joints=[name], task=f'arc:{name}', iterations=a.iterations,
                                 apply_final=False, alpha_0=float(alpha0))
                goal.initial_gains = [JointGains(name=name, kp=x1[0], kv=x1[1], ki=x1[2])]
                r, wall = g.tune(goal, progress('esc'))
                hist = getattr(g.tuner.last_summary, 'history', None) or []
                cks = [(h.index, h.scale) for h in hist if not math.isnan(h.scale)]
                changes = [f'{it}: {c:g}' for k, (it, c) in enumerate(cks)
                           if k == 0 or c != cks[k - 1][1]]
                sys.stderr.write(f'\nESC c_k of D_k (iteration: value, at each change): '
                                 f'{", ".join(changes) or "none"}\n')
                perf = np.array(r.performance_cost)
                fin = r.final_gains[0]
                rec = [fin.kp, fin.kv, fin.ki]
                label = (f'ESC (tuner node, D_k {scaling})'
                         + ('' if alpha0 == 0.5 else f', alpha_0 {alpha0:g}')
                         + (', perturbation margin' if a.esc_margin else ''))
                s = {'method': label, 'final': float(perf[-1]),
                     'first': float(perf[0]), 'best': float(np.nanmin(perf)),
                     'to_90': iterations_to_fraction(perf), 'non_ok': r.non_ok_iterations,
                     'refused': int(sum(st == 'refused' for st in r.status)),
                     'recommended': rec, 'iterations': len(perf)}
            else:
                for ok, msg in (g.servo.set_trajectory(f'arc:{name}'), g.servo.set_mode('pid')):
                    assert ok, msg
                obj = B.GainObjective(g.servo, [name], x1, box=a.box, penalty=2.0,
                                      gear_ratios=gear, budget=a.iterations)
                fn = {'tpe': lambda o: B.run_optuna_tpe(o, a.seed),
                      'cmaes': lambda o: B.run_cmaes(o, a.seed),
                      'nm': B.run_nelder_mead, 'spsa': lambda o: B.run_spsa(o, seed=a.seed)}[m]
                res = fn(obj)
                s = res.summary()
                g.servo.set_gains({name: tuple(x1)})
            wall = time.perf_counter() - t0
            sys.stderr.write('\n')
            rows.append([s['method'], s['iterations'], s['first'], s['final'], s['best'],
                         f'{100 * (s["final"] - s["first"]) / s["first"]:+.1f} %',
                         s['to_90'] if s['to_90'] is not None else '-', s['non_ok'],
                         s['refused'], ' / '.join(f'{v:.4g}' for v in s['recommended']),
                         f'{wall:.0f} s'])
            print(f'{s["method"]}: final {s["final"]:.5g}, best {s["best"]:.5g} ({wall:.0f} s)',
                  flush=True)
    finally:
        g.close()
    print()
    print(format_table(['method', 'iterations', 'perf. cost first', 'final', 'best',
                        'final vs first', 'it. to 90 %', 'non-ok', 'refused',
                        'Kp / Kv / Ki', 'wall'], rows))
    print(f'\n({load_average()} at the end)')


if __name__ == '__main__':
    main()
