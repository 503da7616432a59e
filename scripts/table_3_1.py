#!/usr/bin/env python3
"""Table 3.1 in the simulator (issue 12 item 5): each joint tuned alone by the tuner node.

For every joint asked (default all six): Table 3.1's initial gains for that joint, its task
arc:<joint>, the paper's parameters (65 iterations, 10 % amplitudes, 0.293pi/0.467pi/0.313pi,
b 0.1, alpha_0 = alpha_r = 0.5, sigma_0/gamma automatic, W1 1 / W2 0.3, motor-side cost),
through the Tune action of a tuner node in this process against the composed stack started as
a process (`ros2 run flexbot_control stack --no-recorder`).  Prints per joint the initial and
final gains beside Table 3.1's, the performance cost first vs last (and best), the non-ok
iterations, the direction of change vs the paper, and the wall time; the plots go to --out.

Usage: scripts/table_3_1.py [--joints 1 2 3] [--iterations 65] [--out out/table_3_1]
"""
import argparse
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from tuning_graph import TuningGraph, load_average, progress  # noqa: E402

T31_INITIAL = {'kp': [10.0, 10.0, 10.0, 20.0, 15.0, 20.0],
               'kv': [0.2300, 0.2000, 0.0507, 0.0560, 0.0020, 0.0040],
               'ki': [0.1000, 0.1000, 0.0100, 0.2000, 0.0020, 0.0040]}
T31_FINAL = {'kp': [10.293, 10.030, 9.991, 19.998, 15.000, 19.999],
             'kv': [0.3493, 0.2250, 0.1010, 0.0622, 0.0025, 0.0069],
             'ki': [0.1257, 0.1310, 0.0954, 0.2010, 0.0024, 0.0035]}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--joints', type=int, nargs='+', default=[1, 2, 3, 4, 5, 6])
    ap.add_argument('--iterations', type=int, default=65)
    ap.add_argument('--out', default='out/table_3_1')
    ap.add_argument('--domain', type=int, default=None)
    a = ap.parse_args()
    from flexbot_msgs.action import Tune
    from flexbot_msgs.msg import JointGains
    from flexbot_tuning.tuning_report import format_table, plot_gains
    import numpy as np
    print(f'# Table 3.1 in the sim ({load_average()} at the start)')
    g = TuningGraph(a.domain, {'output_dir': a.out}, log_path=os.path.join(
        a.out, 'stack.log') if os.makedirs(a.out, exist_ok=True) is None else None)
    rows, summary, failed = [], [], []
    try:
        for j in a.joints:
            name = f'joint_{j}'
            i = j - 1
            init = tuple(T31_INITIAL[k][i] for k in ('kp', 'kv', 'ki'))
            fin_paper = tuple(T31_FINAL[k][i] for k in ('kp', 'kv', 'ki'))
            goal = Tune.Goal(joints=[name], task=f'arc:{name}', iterations=a.iterations,
                             apply_final=False)
            goal.initial_gains = [JointGains(name=name, kp=init[0], kv=init[1], ki=init[2])]
            r, wall = g.tune(goal, progress(name))
            sys.stderr.write('\n')
            if not r.cost:
                print(f'{name}: {r.message}')
                failed.append(name)       # a refused goal is a failed job (reproduce sees it)
                continue
            fin = r.final_gains[0]
            perf = np.array(r.performance_cost)
            ok = np.isfinite(perf)
            first, last = perf[0], perf[-1]
            best = np.nanmin(perf)
            ours = (fin.kp, fin.kv, fin.ki)
            dirs = []
            for k, lab in enumerate(('Kp', 'Kv', 'Ki')):
                dp = np.sign(fin_paper[k] - init[k])
                do = np.sign(ours[k] - init[k])
                rel = (ours[k] - init[k]) / init[k]
                dirs.append(f'{lab} {rel:+.1%} ({"same" if dp == do or dp == 0 else "OPPOSITE"}'
                            f' dir. as paper {(fin_paper[k] - init[k]) / init[k]:+.1%})')
            gains = np.asarray(r.gains).reshape(len(r.cost), 3)
            plot_gains(os.path.join(a.out, f'{name}_gains_vs_table.png'), [name], gains,
                       reference={name: fin_paper}, title=f'{name}: gains per iteration')
            rows.append([name, f'{init[0]:g} / {init[1]:g} / {init[2]:g}',
                         f'{ours[0]:.4g} / {ours[1]:.4g} / {ours[2]:.4g}',
                         f'{fin_paper[0]:g} / {fin_paper[1]:g} / {fin_paper[2]:g}',
                         float(first), float(last), float(best),
                         f'{100 * (last - first) / first:+.1f} %',
                         int(r.non_ok_iterations), int(r.refused_steps), f'{wall:.0f} s'])
            tm = g.tuner.last_timing
            own = np.array(tm['tuner_times']) * 1e3
            summary.append(f'{name}: ' + '; '.join(dirs) + f'; {r.message}; wall {wall:.0f} s, '
                           f'in run_iteration {sum(tm["servo_times"]):.0f} s, tuner\'s own time '
                           f'per iteration mean {own.mean():.1f} ms / p90 '
                           f'{np.percentile(own, 90):.1f} ms (quick servo calls '
                           f'{1e3 * tm["round_trips"] / len(own):.1f} ms of it)')
            print(f'{name} done in {wall:.0f} s: perf {first:.5g} -> {last:.5g}', flush=True)
    finally:
        g.close()
    print()
    print(format_table(['joint', 'initial Kp/Kv/Ki (Table 3.1)', 'final ours',
                        'final Table 3.1', 'perf. cost first', 'last', 'best', 'change',
                        'non-ok', 'refused steps', 'wall'], rows))
    print()
    for s in summary:
        print('* ' + s)
    print(f'\n({load_average()} at the end; plots in {os.path.abspath(a.out)})')
    if failed:
        print(f'not tuned: {", ".join(failed)}')
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
