#!/usr/bin/env python3
"""Issue 14 item 7: the shaping speed figures, printed.
* trajectory modification (eqs 5.7-5.10) of a 4,000-sample reference (target < 10 ms);
* 20 ILC iterations of step:joint_1 end to end through the servo's services on the composed
  stack in this process (target < 30 s wall on an idle machine): reports the load average.
Usage: source scripts/env.sh && python scripts/bench_shaping.py [--iterations 20]"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def bench_modification(repeats=50):
    from flexbot_control.tasks import step_task
    from flexbot_tuning.trajectory_modification import SingleMass, modify_reference
    tr = step_task('joint_1', np.zeros(6), 5e-4, rise_time=0.3, hold=0.9, settle=0.5)
    q = tr.q[:4000, 0]
    dq, ddq = tr.dq[:4000, 0], tr.ddq[:4000, 0]
    m = SingleMass(17.12, 1.31e5, 380.0, 145.0)
    modify_reference(m, q, 5e-4, dq, ddq)          # warm the discretisation cache
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        modify_reference(m, q, 5e-4, dq, ddq)
        times.append(time.perf_counter() - t0)
    cold = []
    for i in range(repeats):                        # a new model each time: its discretisation
        mi = SingleMass(17.12, 1.31e5 + i, 380.0, 145.0)
        t0 = time.perf_counter()
        modify_reference(mi, q, 5e-4, dq, ddq)
        cold.append(time.perf_counter() - t0)
    print(f'trajectory modification, {q.size} samples: median {1e3 * np.median(times):.2f} ms, '
          f'best {1e3 * min(times):.2f} ms (cached model); with a new model (discretised too) '
          f'median {1e3 * np.median(cold):.2f} ms, max {1e3 * max(cold):.2f} ms  '
          f'[target < 10 ms]; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs')


def bench_ilc(iterations):
    from shaping_table import compose

    from flexbot_description.model import build_model
    from flexbot_description.params import load_robot_params
    from flexbot_tuning.shaping import ID_STEP, Load, Procedure
    nom = load_robot_params()
    ctx, port = compose()
    proc = Procedure(port, nom, build_model(nom))
    proc._start_q = nom.posture('home')
    proc.stop_when_converged = False           # all the iterations asked for
    load0 = os.getloadavg()
    walls = []
    proc.feedback = lambda fb: walls.append(time.monotonic())
    t0 = time.monotonic()
    first, last, _, norms = proc._learn(Load(task='step:joint_1', label='step:joint_1'),
                                        [0], iterations, 'ilc')
    wall = time.monotonic() - t0
    per = np.diff([t0] + walls)
    print(f'{iterations} ILC iterations of step:joint_1 ({len(first.motor)} samples each), end '
          f'to end through servo/set_trajectory + run_iteration: {wall:.1f} s wall '
          f'({np.median(per):.2f} s median per iteration)  [target < 30 s idle]; motor error '
          f'2-norm {norms[0]:.4g} -> {norms[-1]:.4g} rad; load average before '
          f'{load0[0]:.1f}, after {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs')
    for note in proc.notes:
        print('  ', note)
    del ID_STEP
    # executor threads still spin: leave without tearing rclpy down under them (an abort)
    sys.stdout.flush()
    os._exit(0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--iterations', type=int, default=20)
    ap.add_argument('--skip-ilc', action='store_true')
    o = ap.parse_args()
    bench_modification()
    if not o.skip_ilc:
        bench_ilc(o.iterations)
    return 0


if __name__ == '__main__':
    sys.exit(main())
