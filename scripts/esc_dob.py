#!/usr/bin/env python3
"""ESC inside the DOB framework vs ESC on the plain PID (issue 13 item 5, sec 6.2's future work).

One stack process, one run of this script, back to back on the same servo: the tuner node's
ESC (Tune action, the paper's parameters: 65 iterations, 10 % amplitudes, 0.293pi / 0.467pi /
0.313pi, b 0.1, alpha_0 = alpha_r = 0.5, gamma automatic, W1 1 / W2 0.3, motor-side cost) on
arc:<joint> from Table 3.1's initial gains of the joint,

* ``pid``: the P-PI cascade tuned directly, barrier eq 3.13 on the nominal two-mass poles;
* ``dob``: C of eq 4.9 fixed at those gains and C_t of eq 4.10 tuned from C, barrier
  eq 4.7's small-gain margin (flexbot_tuning.dob_barrier).

Prints side by side: performance cost first / final (the unperturbed final iteration) / best,
the best combined cost, iterations not ok, perturbed points not run (outside the barrier
region), gain updates made, updates whose step the tree had to shorten (and which check cut
them: [2] the 10 % cap per update, [3]/[4] the barrier region and the servo's check), updates
refused outright, the barrier's share of the cost at the start and at the end, the gains, and
the wall time; writes <out>/esc_dob.json (everything per iteration) and <out>/esc_dob.png
(cost vs iteration for both, performance dashed; gains vs iteration).

``--alpha-0`` (default 0.5, the paper's) and ``--max-relative-step`` (the tuner's cap per
update, default 0.1) make a stress variant: larger steps that reach the limits of the gains.

Usage: scripts/esc_dob.py [--iterations 65] [--joint joint_4] [--out out/esc_dob]
       [--order pid dob] [--domain 141] [--alpha-0 0.5] [--max-relative-step 0.1]
"""
import argparse
import json
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from table_3_1 import T31_INITIAL  # noqa: E402
from tuning_graph import TuningGraph, load_average, progress  # noqa: E402

JOINTS = [f'joint_{i}' for i in range(1, 7)]


def summarise(mode, result, summary, wall):
    """The figures of one run from the action's result and the run's own history."""
    import numpy as np
    h = summary.history
    perf = np.array([r.performance for r in h], dtype=float)
    bar = np.array([r.barrier for r in h], dtype=float)
    cuts = [c for r in h for c in r.step_cuts if r.step_exponent >= 0]
    updates = [r for r in h if r.step_exponent >= 0]
    shortened = [r for r in updates if r.step_exponent > 0 and r.step_size > 0]
    refused_updates = [r for r in updates if r.step_size == 0]
    not_run = [r for r in h if r.status == 'refused']
    ok = [r for r in h if r.status == 'ok']
    barrier_cut = [r for r in shortened if any(c in ('[3]', '[4]') for c in r.step_cuts)]
    cap_cut = [r for r in shortened if r.step_cuts and all(c == '[2]' for c in r.step_cuts)]
    fin = h[-1]
    first = float(perf[0])
    final = float(perf[-1]) if fin.kind == 'final' and fin.status == 'ok' else math.nan
    return {
        'mode': mode,
        'message': result.message,
        'iterations': len(h),
        'performance_first': first,
        'performance_final': final,
        'performance_best': float(np.nanmin(perf)),
        'change_final': (final - first) / first,
        'best_cost': float(summary.best_cost),
        'non_ok': int(summary.non_ok_iterations),
        'statuses': {s: sum(r.status == s for r in h) for s in sorted({r.status for r in h})},
        'not_run_outside_barrier': len(not_run),
        'updates': len(updates),
        'updates_shortened': len(shortened),
        'updates_shortened_by_barrier': len(barrier_cut),
        'updates_shortened_by_cap_only': len(cap_cut),
        'updates_refused': len(refused_updates),
        'step_reductions': int(sum(r.step_exponent for r in shortened)),
        'cuts_by_check': {c: cuts.count(c) for c in sorted(set(cuts))},
        'refused_steps_reported': int(summary.refused_steps),
        'barrier_share_first': float(bar[0] / (perf[0] + bar[0])),
        'barrier_share_last': float(bar[-1] / (perf[-1] + bar[-1])) if ok else math.nan,
        'small_gain_margin_max': (float(np.nanmax([r.small_gain for r in h]))
                                  if mode == 'dob' else None),
        'initial_gains': [float(v) for v in summary.initial],
        'final_gains': [float(v) for v in summary.final],
        'best_gains': [float(v) for v in summary.best],
        'gamma': None if summary.gamma is None else [float(v) for v in summary.gamma],
        'sigma0': None if summary.sigma0 is None else [float(v) for v in summary.sigma0],
        'wall_s': wall,
        'history': [{'index': r.index, 'kind': r.kind, 'status': r.status,
                     'gains': [float(v) for v in r.gains],
                     'centre': [float(v) for v in r.centre],
                     'performance': float(r.performance), 'barrier': float(r.barrier),
                     'cost': float(r.cost), 'step_size': float(r.step_size),
                     'step_exponent': int(r.step_exponent), 'step_cuts': list(r.step_cuts),
                     'small_gain': float(r.small_gain), 'note': r.note,
                     'servo_time': float(r.servo_time), 'tuner_time': float(r.tuner_time)}
                    for r in h],
    }


def plot(path, runs, joint):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), dpi=110)
    ax = axes[0, 0]
    colors = {'pid': 'C0', 'dob': 'C3'}
    labels = {'pid': 'PID (barrier eq 3.13)', 'dob': 'DOB, C_t (barrier eq 4.7)'}
    for r in runs:
        h = r['history']
        k = np.arange(1, len(h) + 1)
        c = colors[r['mode']]
        ax.plot(k, [x['cost'] for x in h], '-', color=c, lw=1.5, label=f'{labels[r["mode"]]} J + B')
        ax.plot(k, [x['performance'] for x in h], '--', color=c, lw=1.2, label=f'{r["mode"]} J')
        bad = [x['index'] for x in h if x['status'] != 'ok']
        if bad:
            ax.plot(bad, [np.nanmax([x['cost'] for x in h])] * len(bad), 'x', color=c,
                    label=f'{r["mode"]} not ok / not run')
    ax.set_xlabel('iteration')
    ax.set_ylabel('cost (eq 3.27 + barrier)')
    ax.set_title(f'{joint}: cost per iteration')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    for i, (lab, ax) in enumerate(zip(('Kp [1/s]', 'Kv [N m s/rad]', 'Ki [N m/rad]'),
                                      (axes[0, 1], axes[1, 0], axes[1, 1]))):
        for r in runs:
            h = r['history']
            k = np.arange(1, len(h) + 1)
            c = colors[r['mode']]
            ax.plot(k, [x['gains'][i] for x in h], '.', ms=3, color=c, alpha=0.6)
            ax.plot(k, [x['centre'][i] for x in h], '-', color=c, lw=1.5,
                    label=f'{labels[r["mode"]]}: centre x_k (dots: gains run)')
        ax.set_xlabel('iteration')
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
        if i == 0:
            ax.legend(fontsize=7)
    fig.suptitle(f'ESC on {joint}: plain PID vs C_t inside the DOB framework (same run)')
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--iterations', type=int, default=65)
    ap.add_argument('--joint', default='joint_4', choices=JOINTS)
    ap.add_argument('--out', default='out/esc_dob')
    ap.add_argument('--order', nargs='+', default=['pid', 'dob'], choices=['pid', 'dob'])
    ap.add_argument('--domain', type=int, default=None,
                    help='ROS_DOMAIN_ID of the stack (default: a random one)')
    ap.add_argument('--alpha-0', type=float, default=0.5,
                    help='initial step size alpha_0 of eq 3.16 (the paper: 0.5)')
    ap.add_argument('--max-relative-step', type=float, default=0.1,
                    help="the tuner's cap on a gain's relative change per update (check [2])")
    a = ap.parse_args()
    if len(set(a.order)) != len(a.order):
        ap.error('--order names a mode twice')
    from flexbot_msgs.action import Tune
    from flexbot_msgs.msg import JointGains
    from flexbot_tuning.tuning_report import format_table
    j = JOINTS.index(a.joint)
    x1 = [T31_INITIAL[k][j] for k in ('kp', 'kv', 'ki')]
    os.makedirs(a.out, exist_ok=True)
    print(f'# ESC on {a.joint} (arc:{a.joint}, {a.iterations} iterations, start = Table 3.1 '
          f'{x1}, alpha_0 {a.alpha_0:g}, step cap {a.max_relative_step:g}): plain PID vs C_t '
          f'in the DOB ({load_average()} at the start)', flush=True)
    g = TuningGraph(a.domain, {'output_dir': a.out, 'max_relative_step': a.max_relative_step},
                    log_path=os.path.join(a.out, 'stack.log'))
    runs = []
    try:
        for mode in a.order:
            goal = Tune.Goal(joints=[a.joint], task=f'arc:{a.joint}', iterations=a.iterations,
                             apply_final=False, mode=mode, alpha_0=a.alpha_0)
            goal.initial_gains = [JointGains(name=a.joint, kp=x1[0], kv=x1[1], ki=x1[2])]
            t0 = time.perf_counter()
            r, _ = g.tune(goal, progress(mode))
            wall = time.perf_counter() - t0
            sys.stderr.write('\n')
            s = g.tuner.last_summary
            if s is None or not s.history:
                print(f'{mode}: no run: {r.message}', flush=True)
                continue
            runs.append(summarise(mode, r, s, wall))
            print(f'{mode}: {r.message} ({wall:.0f} s)', flush=True)
    finally:
        g.close()
    if not runs:
        sys.exit('no run finished')
    rows = []
    for r in runs:
        cuts = ', '.join(f'{k} x{v}' for k, v in r['cuts_by_check'].items()) or '-'
        rows.append([
            r['mode'], r['iterations'], r['performance_first'], r['performance_final'],
            r['performance_best'], f'{100 * r["change_final"]:+.1f} %', r['best_cost'],
            r['non_ok'], r['not_run_outside_barrier'], r['updates'],
            f'{r["updates_shortened"]} ({r["updates_shortened_by_barrier"]} by the barrier)',
            cuts, r['updates_refused'],
            f'{100 * r["barrier_share_first"]:.0f} -> {100 * r["barrier_share_last"]:.0f} %',
            ' / '.join(f'{v:.4g}' for v in r['final_gains']), f'{r["wall_s"]:.0f} s'])
    print()
    print(format_table(['mode', 'iterations', 'perf. first', 'final', 'best', 'final vs first',
                        'best J+B', 'not ok', 'not run (outside barrier)', 'updates',
                        'updates shortened', 'cuts by check', 'updates refused',
                        'barrier share of J+B', 'final Kp / Kv / Ki', 'wall'], rows))
    for r in runs:
        if r['mode'] == 'dob':
            print(f'\ndob: largest eq 4.7 margin m of any C_t run: {r["small_gain_margin_max"]:.3f}'
                  ' (< 1: every iteration inside the guarantee)')
    out_json = os.path.join(a.out, 'esc_dob.json')
    meta = {'joint': a.joint, 'task': f'arc:{a.joint}', 'iterations': a.iterations,
            'alpha_0': a.alpha_0, 'max_relative_step': a.max_relative_step,
            'initial_gains': x1, 'load_average_end': load_average(), 'runs': runs}
    with open(out_json, 'w') as f:
        json.dump(meta, f, indent=1, allow_nan=True)
    png = plot(os.path.join(a.out, 'esc_dob.png'), runs, a.joint)
    print(f'\n({load_average()} at the end; {os.path.abspath(out_json)}, {os.path.abspath(png)})')


if __name__ == '__main__':
    main()
