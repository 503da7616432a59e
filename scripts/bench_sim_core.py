#!/usr/bin/env python3
"""Benchmark of the flexbot_sim physics core (no ROS).

Prints the physics cost per 0.5 ms servo sample (microseconds, with the substeps used) beside
the measured cost of each pinocchio call the core makes (aba per substep; forward kinematics and
frame queries per sample for the IMU and the tool pose), the cost of a sensor sample, and the
pure-core real-time factor (simulated seconds per wall second) with a constant command.  Each
figure is the best of several repeats (the machine is shared; the best is the least disturbed).

Before/after: ``--before ROOT`` (a checkout or git worktree of an earlier commit, e.g.
``git worktree add --detach /tmp/flexbot-before HEAD~3``) runs this benchmark alternately on
that code and on this checkout's, ``--rounds`` times each in child processes, and prints both
side by side with the load average of each run (interleaved, so both see the same machine).
``--root ROOT`` (used by those children) times the code of ROOT instead of this checkout's.

Usage: python scripts/bench_sim_core.py [--seconds 5] [--repeats 5] [--before ROOT [--rounds 3]]
"""
import argparse
import json
import os
import subprocess
import sys
import time
import timeit

HERE = os.path.dirname(os.path.abspath(__file__))
CODE_PACKAGES = ('flexbot_sim', 'flexbot_description', 'flexbot_runtime', 'flexbot_control',
                 'flexbot_tuning')


def code_env(root):
    """The environment of a child process that imports the packages of checkout ``root``
    (their source trees ahead of the installed ones on PYTHONPATH)."""
    env = dict(os.environ)
    src = os.path.join(os.path.abspath(root), 'ros2_ws', 'src')
    paths = [os.path.join(src, p) for p in CODE_PACKAGES if os.path.isdir(os.path.join(src, p))]
    env['PYTHONPATH'] = os.pathsep.join(paths + [env.get('PYTHONPATH', '')])
    return env


def _root_arg(argv):
    for i, a in enumerate(argv):
        if a == '--root' and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith('--root='):
            return a.split('=', 1)[1]
    return os.path.dirname(HERE)


sys.path.insert(0, os.path.join(os.path.abspath(_root_arg(sys.argv)), 'ros2_ws', 'src',
                                'flexbot_sim'))

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402,F401 - used by the timed statements

from flexbot_sim.dynamics import FlexibleJointRobot  # noqa: E402
from flexbot_sim.truth import load_truth_params as load_robot_params  # noqa: E402
from flexbot_sim.sensors import SensorSuite  # noqa: E402

DT = 5e-4


def per_call_us(stmt, env, number=20000, repeats=5):
    return min(timeit.repeat(stmt, globals=env, number=number, repeat=repeats)) / number * 1e6


def compare(args):
    """--before: this benchmark on ROOT's code and on this checkout's, alternately."""
    me = os.path.dirname(HERE)
    runs = {'before': [], 'after': []}
    for r in range(args.rounds):
        for tag, root in (('before', args.before), ('after', me)):
            la = os.getloadavg()[0]
            out = subprocess.run([sys.executable, os.path.abspath(__file__), '--root', root,
                                  '--json', '--seconds', str(args.seconds), '--repeats',
                                  str(args.repeats)], env=code_env(root), check=True,
                                 capture_output=True, text=True).stdout
            res = json.loads(out.strip().splitlines()[-1])
            res['load'] = la
            runs[tag].append(res)
            print(f'round {r + 1} {tag:6s} ({root}): physics step {res["step_us"]:.1f} us, '
                  f'sensor read {res["sensor_us"]:.1f} us, aba {res["aba_us"]:.2f} us per call '
                  f'(load average {la:.2f} at start)', flush=True)
    keys = (('step_us', 'physics step per 0.5 ms sample (with the drive)'),
            ('bare_us', 'physics step without the drive (drive=False)'),
            ('sensor_us', 'sensor read (SensorSuite.read)'),
            ('aba_us', 'pinocchio aba per call'))
    print(f'\nbest of {args.rounds} interleaved rounds, us (before = {args.before}, after = '
          f'{me}); load average {min(x["load"] for v in runs.values() for x in v):.2f}-'
          f'{max(x["load"] for v in runs.values() for x in v):.2f}')
    print('| per sample | before | after | after / before |')
    print('|---|---|---|---|')
    for k, label in keys:
        b = min(x[k] for x in runs['before'])
        a = min(x[k] for x in runs['after'])
        print(f'| {label} | {b:.1f} | {a:.1f} | {a / b:.2f} |')
    b = min(x['step_us'] + x['sensor_us'] for x in runs['before'])
    a = min(x['step_us'] + x['sensor_us'] for x in runs['after'])
    print(f'| physics + sensors | {b:.1f} | {a:.1f} | {a / b:.2f} |')


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=5.0, help='simulated seconds per repeat')
    ap.add_argument('--repeats', type=int, default=5)
    ap.add_argument('--before', metavar='ROOT', help='also run the code of checkout ROOT, '
                    'interleaved, and print both')
    ap.add_argument('--rounds', type=int, default=3, help='with --before: runs of each')
    ap.add_argument('--root', metavar='ROOT', help='time the code of checkout ROOT')
    ap.add_argument('--json', action='store_true', help='print one JSON line of the figures')
    args = ap.parse_args()
    if args.before:
        return compare(args)
    if args.json:
        sys.stdout = open(os.devnull, 'w')       # the tables; the figures go to the real stdout

    params = load_robot_params()
    robot = FlexibleJointRobot(params, q0=params.posture('identification'))
    suite = SensorSuite(robot, seed=0)
    hold = robot.gravity_torque() / params.gear_ratio
    model, data = robot.model, robot.model.createData()
    fid = model.getFrameId('tool0')
    q, v, a, tau = robot.q.copy(), robot.dq.copy() + 0.1, np.zeros(6), hold.copy()
    env = dict(globals(), **locals())

    print(f'flexbot_sim physics core: substeps = {robot.substeps} per {DT * 1e3:g} ms sample '
          f'(omega_max h = {robot.omega_max * DT / robot.substeps:.3f}, '
          f'rate_max h = {robot.rate_max * DT / robot.substeps:.3f}; stability limit 2)')
    print(f'machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} '
          '(other processes share them)\n')

    print('| pinocchio call (6 DOF) | calls per sample | us per call |')
    print('|---|---|---|')
    calls = [
        ('aba(q, v, tau)', 'pin.aba(model, data, q, v, tau)', robot.substeps),
        ('rnea(q, v, a)', 'pin.rnea(model, data, q, v, a)', 0),
        ('crba(q)', 'pin.crba(model, data, q)', 0),
        ('forwardKinematics(q, v, a) (IMU)', 'pin.forwardKinematics(model, data, q, v, a)', 1),
        ('updateFramePlacement (IMU)', 'pin.updateFramePlacement(model, data, fid)', 1),
        ('getFrameVelocity LOCAL (IMU)', 'pin.getFrameVelocity(model, data, fid, pin.LOCAL)', 1),
        ('getFrameClassicalAcceleration (IMU)',
         'pin.getFrameClassicalAcceleration(model, data, fid, pin.LOCAL)', 1),
        ('computeGeneralizedGravity (reset only)',
         'pin.computeGeneralizedGravity(model, data, q)', 0),
    ]
    pin_per_sample = 0.0
    cost = {}
    for label, stmt, n in calls:
        us = per_call_us(stmt, env)
        cost[label] = us
        pin_per_sample += n * us
        print(f'| {label} | {n} | {us:.2f} |')
    aba_us = cost['aba(q, v, tau)']

    n_steps = int(round(args.seconds / DT))

    def time_steps(r):
        b = float('inf')
        for _ in range(args.repeats):
            r.reset(params.posture('identification'))
            t0 = time.perf_counter()
            for _ in range(n_steps):
                r.step(tau, DT)
            b = min(b, time.perf_counter() - t0)
        return b
    # the plant without the drive of flexbot_sim.drive (current loop, delay, shafts): the path
    # before issue 10, interleaved with the drive's so both see the same machine load
    bare = FlexibleJointRobot(params, q0=params.posture('identification'), drive=False)
    best = best_bare = float('inf')
    for _ in range(2):
        best = min(best, time_steps(robot))
        best_bare = min(best_bare, time_steps(bare))
    step_us = best / n_steps * 1e6
    bare_us = best_bare / n_steps * 1e6
    best_s = best_c = float('inf')
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        for _ in range(2000):
            suite.read(DT)
        best_s = min(best_s, time.perf_counter() - t0)
        t0 = time.perf_counter()
        for _ in range(2000):
            suite.sample(DT)
        best_c = min(best_c, time.perf_counter() - t0)
    sensor_us = best_s / 2000 * 1e6
    print()
    print('| per 0.5 ms sample | us |')
    print('|---|---|')
    print(f'| physics step with the drive ({robot.substeps} substeps, leapfrog) | {step_us:.1f} |')
    print(f'| physics step without it (drive=False: {bare.substeps} substeps, the plant before '
          f'issue 10) | {bare_us:.1f} |')
    print(f'| cost of the drive per sample | {step_us - bare_us:+.1f} |')
    print(f'| of which pinocchio aba ({robot.substeps} calls) | {robot.substeps * aba_us:.1f} |')
    print(f'| sensor read (encoders, IMU, ground truth; SensorSuite.read) | {sensor_us:.1f} |')
    print('| (SensorSuite.sample, the same as copies in a dataclass) | '
          f'{best_c / 2000 * 1e6:.1f} |')
    print(f'| of which pinocchio kinematics for the IMU | '
          f'{pin_per_sample - robot.substeps * aba_us:.1f} |')
    print(f'| physics + sensors | {step_us + sensor_us:.1f} |')
    print()
    print(f'pure-core real-time factor, constant command (physics only): '
          f'{DT / (best / n_steps):.1f}x  ({args.seconds:g} s simulated in {best:.3f} s)')
    print(f'with the sensor read every step: {DT / (best / n_steps + best_s / 2000):.1f}x')
    if args.json:
        print(json.dumps({'step_us': step_us, 'bare_us': bare_us, 'sensor_us': sensor_us,
                          'aba_us': aba_us, 'substeps': robot.substeps}), file=sys.__stdout__)


if __name__ == '__main__':
    main()
