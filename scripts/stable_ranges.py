#!/usr/bin/env python3
"""Stable gain ranges of the simulated arm, measured through the servo's services.

The composed stack (flexbot_control.stack.build_stack, direct coupling, no recorder) runs in
process; for each joint and gain the script forces that one gain (servo/set_gains with
force=true, every other gain at Table 3.1's initial values, flexbot_control.cascade), loads
``arc:<joint>`` (servo/set_trajectory) and runs it (servo/run_iteration with the signals).
An iteration is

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
"""
import argparse
import math
import os
import sys
import threading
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


class InProcessStack:
    """sim + servo composed in this process with a client node (cf. tests/test_stack.py)."""

    def __init__(self):
        import rclpy
        from rclpy.experimental import EventsExecutor
        from flexbot_control.servo_node import spin_supervisor
        from flexbot_control.stack import build_stack
        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '77')))
        self.executor = EventsExecutor(context=self.ctx)
        nodes, self.sup = build_stack(self.ctx, with_recorder=False, coupling='direct')
        self.nodes = nodes
        for n in nodes:
            self.executor.add_node(n)
        self.sup_exec, _ = spin_supervisor(self.sup, self.ctx)
        self.client = rclpy.create_node('stable_ranges_client', context=self.ctx)
        self.executor.add_node(self.client)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()
        self.torque_limit = np.asarray(nodes[1].core.torque_limit, dtype=float)
        self.dt = float(nodes[1].core.dt)

    def _spin(self):
        while not self._stop.is_set() and self.ctx.ok():
            try:
                self.executor.spin_once(timeout_sec=0.02)
            except Exception:  # noqa: BLE001 - shutdown races end the spin
                if self._stop.is_set() or not self.ctx.ok():
                    break
                raise

    def call(self, srv, name, request, timeout=120.0):
        cli = self.client.create_client(srv, name)
        if not cli.wait_for_service(timeout_sec=20.0):
            raise RuntimeError(f'{name} not available')
        fut = cli.call_async(request)
        end = time.monotonic() + timeout
        while not fut.done():
            if time.monotonic() > end:
                raise RuntimeError(f'no answer from {name}')
            time.sleep(0.005)
        self.client.destroy_client(cli)
        return fut.result()

    def close(self):
        self.sup_exec.shutdown(timeout_sec=2.0)
        self._stop.set()
        self._thread.join(5.0)
        self.executor.shutdown(timeout_sec=2.0)
        for n in self.nodes + [self.sup, self.client]:
            try:
                n.destroy_node()
            except Exception:  # noqa: BLE001
                pass
        self.ctx.try_shutdown()


def run_arc(stack, joint, gains):
    """Force ``gains`` (dict of 6-arrays), run arc:joint_<joint+1>; (verdict, detail)."""
    from flexbot_msgs.msg import JointGains
    from flexbot_msgs.srv import RunIteration, SetGains, SetTrajectory
    from flexbot_control.chatter import LEVEL, detect, tail_level
    req = SetGains.Request(force=True, gains=[
        JointGains(name=f'joint_{i + 1}', kp=float(gains['kp'][i]), kv=float(gains['kv'][i]),
                   ki=float(gains['ki'][i])) for i in range(6)])
    r = stack.call(SetGains, '/flexbot/servo/set_gains', req)
    if not r.success:
        raise RuntimeError(r.message)
    r = stack.call(SetTrajectory, '/flexbot/servo/set_trajectory',
                   SetTrajectory.Request(task=f'arc:joint_{joint + 1}'))
    if not r.success:
        raise RuntimeError(r.message)
    r = stack.call(RunIteration, '/flexbot/servo/run_iteration',
                   RunIteration.Request(return_signals=True))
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


def scan(stack, joint, gain, start, tol, log):
    from flexbot_control.cascade import TABLE_3_1_INITIAL

    def trial(value):
        g = {k: v.copy() for k, v in TABLE_3_1_INITIAL.items()}
        g[gain][joint] = value
        verdict, detail = run_arc(stack, joint, g)
        log(f'  J{joint + 1} {gain}={value:.5g}: {verdict} ({detail})')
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
    args = ap.parse_args()
    joints = {int(j) - 1 for j in args.joints.split(',')}
    log = (lambda s: None) if args.quiet else (lambda s: print(s, flush=True))
    from flexbot_control.cascade import (TABLE_3_1_FINAL, TABLE_3_1_INITIAL,
                                         identification_gains)
    stack = InProcessStack()
    t0 = time.monotonic()
    rows = []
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
            lo, (hi, bad) = scan(stack, joint, gain, start, args.tolerance, log)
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


if __name__ == '__main__':
    sys.exit(main())
