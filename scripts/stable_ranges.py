#!/usr/bin/env python3
"""Stable gain ranges of the simulated arm, measured through the servo's services.

The composed stack (flexbot_control.stack.build_stack, direct coupling, no recorder) runs in
process (flexbot_tuning.stack_runner.StackRunner on ROS_DOMAIN_ID, default 77); for each joint
and gain the script forces that one gain (servo/set_gains with force=true, every other gain at
Table 3.1's initial values, flexbot_control.cascade), loads ``arc:<joint>``
(servo/set_trajectory) and runs it (servo/run_iteration with the signals). An iteration is

  * ``unstable`` when the servo ends it so (status unstable or limit),
  * ``chatter`` when the joint's torque meets the definition of flexbot_control.chatter
    (first-difference RMS above 1 % of the torque limit for 0.1 s, anywhere in the iteration)
    or does so over the rest after the motion (the last 0.4 s),
  * ``ok`` otherwise.

From the tuned value upward the gain is doubled until the iteration is not ok, then bisected
(geometrically) to 10 %.  The table gives the largest ok value and the smallest failing one,
beside the dissertation's figure and the linear prediction of flexbot_sim.drive (the two-mass
joint with the drive under the sampled P-PI cascade).  Also checks that Table 3.1's initial and
final gains and Table 2.1's holding gains (Ki = 0) run every joint's arc ok.

Usage: python scripts/stable_ranges.py [--joints 1,4,6] [--tolerance 0.1] [--no-tables]
                                       [--json out.json]
"""
import argparse
import json
import math
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

import numpy as np  # noqa: E402

# (joint index, gain, start value = the tuned one, dissertation's statement)
SCANS = [
    (0, 'kv', 0.3493, 'Table 3.1 final 0.3493 stable; no limit reported'),
    (1, 'kv', 0.2250, 'Table 3.1 final 0.2250 stable; no limit reported'),
    (2, 'kv', 0.1010, 'Table 3.1 final 0.1010 stable; no limit reported'),
    (3, 'kv', 0.0622, 'Table 4.1: PID stable for Kv < 0.25; sec 3.7: chatters beyond a value'),
    (3, 'kp', 20.0, 'Table 4.1: typical PID Kp 10-20'),
    (4, 'kv', 0.0025, 'Table 3.1: 0.002 -> 0.0025 (tuned near its optimum)'),
    (5, 'kv', 0.0069, 'Table 3.1 final 0.0069; sec 3.7: chatters beyond a value'),
]


def run_arc(stack, joint, gains):
    """Force ``gains`` (dict of 6-arrays), run arc:joint_<joint+1> on ``stack`` (a
    flexbot_tuning.stack_runner.StackRunner); (verdict, detail)."""
    from flexbot_control.chatter import LEVEL, detect, tail_level
    stack.set_gains(gains, force=True, timeout=120.0)
    stack.set_trajectory(f'arc:joint_{joint + 1}', timeout=120.0)
    r = stack.run_iteration(return_signals=True, timeout=120.0)
    res = r.result
    tau = np.asarray(r.signals.torque, dtype=float).reshape(-1, 6)
    if res.status in ('unstable', 'limit'):
        return 'unstable', f'{res.status}: {res.message}'
    if res.status != 'ok':
        raise RuntimeError(f'iteration {res.status}: {res.message}')
    chat, first, _ = detect(tau[:, joint], stack.dt, stack.torque_limit[joint])
    tail = int(round(0.4 / stack.dt))
    lv, f = tail_level(tau[:, joint], stack.dt, stack.torque_limit[joint],
                       start=max(0, len(tau) - tail))
    if chat[0] or lv[0] > LEVEL:
        when = f'{first[0] * stack.dt:.2f} s' if chat[0] else 'after the motion'
        return 'chatter', f'{f[0]:.0f} Hz, tail level {lv[0]:.3g}, from {when}'
    return 'ok', f'cost {res.cost:.4g}, tail level {lv[0]:.2g}'


def scan(stack, joint, gain, start, tol, log, trials=None):
    """(largest ok value or None, (smallest failing value, its verdict)); every iteration run
    is appended to ``trials`` as (joint, gain, value, verdict, detail) if given."""
    from flexbot_control.cascade import TABLE_3_1_INITIAL

    def trial(value):
        g = {k: v.copy() for k, v in TABLE_3_1_INITIAL.items()}
        g[gain][joint] = value
        verdict, detail = run_arc(stack, joint, g)
        log(f'  J{joint + 1} {gain}={value:.5g}: {verdict} ({detail})')
        if trials is not None:
            trials.append((joint + 1, gain, float(value), verdict, detail))
        return verdict, detail
    v0, _ = trial(start)
    if v0 != 'ok':
        return None, (start, v0)
    lo, hi, bad = start, None, None
    value = start
    while hi is None:
        value *= 2.0
        if value > start * 4096:
            return lo, (math.inf, 'none')
        verdict, _ = trial(value)
        if verdict == 'ok':
            lo = value
        else:
            hi, bad = value, verdict
    while hi / lo > 1.0 + tol:
        mid = math.sqrt(lo * hi)
        verdict, _ = trial(mid)
        if verdict == 'ok':
            lo = mid
        else:
            hi, bad = mid, verdict
    return lo, (hi, bad)


def linear_limit(joint, gain, start):
    """flexbot_sim.drive's prediction (Kv only) at the task start posture."""
    if gain != 'kv':
        return None
    try:
        from flexbot_description import linearize as lin
        from flexbot_control.cascade import TABLE_3_1_INITIAL
        from flexbot_sim.drive import DriveParams, kv_limit
        from flexbot_sim.truth import load_truth_params
    except ImportError:
        return None
    p = load_truth_params()
    tm = lin.two_mass_parameters(p, joint, 'home')
    kp, ki = TABLE_3_1_INITIAL['kp'][joint], TABLE_3_1_INITIAL['ki'][joint]
    return kv_limit(tm, DriveParams.of(p), joint, kp, ki, start)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--joints', default='1,2,3,4,5,6')
    ap.add_argument('--tolerance', type=float, default=0.1)
    ap.add_argument('--no-tables', action='store_true',
                    help='skip the check of the Table 2.1 / 3.1 gains')
    ap.add_argument('--quiet', action='store_true')
    ap.add_argument('--json', default=None,
                    help='also write the verdicts and limits found as JSON (no timings)')
    args = ap.parse_args()
    try:
        joints = {int(j) - 1 for j in args.joints.split(',') if j.strip()}
    except ValueError:
        ap.error(f'--joints must be joint numbers 1-6 separated by commas, got {args.joints!r}')
    if not joints or not joints <= set(range(6)):
        ap.error(f'--joints must be joint numbers 1-6 separated by commas, got {args.joints!r}')
    if not (math.isfinite(args.tolerance) and args.tolerance > 0):
        ap.error('--tolerance must be > 0')
    log = (lambda s: None) if args.quiet else (lambda s: print(s, flush=True))
    from flexbot_control.cascade import (TABLE_3_1_FINAL, TABLE_3_1_INITIAL,
                                         identification_gains)
    from flexbot_tuning.stack_runner import StackRunner
    stack = StackRunner(int(os.environ.get('ROS_DOMAIN_ID', '77')),
                        client_name='stable_ranges_client')
    t0 = time.monotonic()
    rows, trials = [], []
    try:
        if not args.no_tables:
            holding = identification_gains(0)
            holding['kp'][0], holding['kv'][0] = 10.0, 0.1533     # Table 2.1 J1 holding gains
            for name, g in (('Table 3.1 initial', TABLE_3_1_INITIAL),
                            ('Table 3.1 final', TABLE_3_1_FINAL),
                            ('Table 2.1 holding (Ki = 0)', holding)):
                runs = [run_arc(stack, j, g) for j in sorted(joints)]
                verdicts = [f'{v} ({d.split(",")[0]})' if v == 'ok' else v for v, d in runs]
                log(f'{name}: ' + ', '.join(f'J{j + 1} {v}' for j, v in
                                             zip(sorted(joints), verdicts)))
                rows.append((name, verdicts))
        results = []
        for joint, gain, start, diss in SCANS:
            if joint not in joints:
                continue
            lo, (hi, bad) = scan(stack, joint, gain, start, args.tolerance, log, trials)
            results.append((joint, gain, start, lo, hi, bad, diss,
                            linear_limit(joint, gain, start)))
    finally:
        stack.close()
    print(f'\n{time.monotonic() - t0:.0f} s wall; every other gain at Table 3.1 initial; '
          'arc:<joint> from home\n')
    if rows:
        print('| gains | ' + ' | '.join(f'J{j + 1}' for j in sorted(joints)) + ' |')
        print('|---|' + '---|' * len(joints))
        for name, verdicts in rows:
            print(f'| {name} | ' + ' | '.join(verdicts) + ' |')
        print()
    print('| joint | gain | sim: ok up to | sim: fails at | how | linear model (drive.py) | '
          'dissertation |')
    print('|---|---|---|---|---|---|---|')
    for joint, gain, start, lo, hi, bad, diss, lin_ in results:
        lin_s = (f'{lin_[0]:.3g} ({lin_[1]:.0f} Hz)' if lin_ and math.isfinite(lin_[0])
                 else '-')
        lo_s = f'{lo:.4g}' if lo is not None else f'fails at start {start:g}'
        print(f'| J{joint + 1} | {gain.capitalize()} | {lo_s} | {hi:.4g} | {bad} | {lin_s} | '
              f'{diss} |')
    if args.json:
        scans = [{'joint': joint + 1, 'gain': gain, 'start': start, 'ok_up_to': lo,
                  'fails_at': None if math.isinf(hi) else hi, 'how': bad,
                  'linear_model': None if not lin_ else [float(x) for x in lin_],
                  'dissertation': diss}
                 for joint, gain, start, lo, hi, bad, diss, lin_ in results]
        with open(args.json, 'w', encoding='utf-8') as f:
            json.dump({'joints': sorted(j + 1 for j in joints), 'tolerance': args.tolerance,
                       'tables': rows, 'scans': scans, 'trials': trials}, f, indent=1)
        print(f'json: {args.json}')


if __name__ == '__main__':
    sys.exit(main())
