#!/usr/bin/env python3
"""Time the RNE feedforward of a 4,000-sample six-joint trajectory (issue 4 target: < 20 ms).

Usage: scripts/bench_feedforward.py [--samples 4000] [--repeat 20]
Prints the per-trajectory time of flexbot_control.feedforward.rne_feedforward (pinocchio rnea per
sample + the vectorised motor mapping), the bare rnea loop and the per-sample cost, on the
flexbot_sim robot model (or, if flexbot_sim's parameter file is not there, pinocchio's 6-DOF sample
manipulator, which the output names).
"""
import argparse
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
for pkg in ('flexbot_control', 'flexbot_sim'):
    path = os.path.join(ROOT, 'ros2_ws', 'src', pkg)
    if path not in sys.path:
        sys.path.insert(0, path)

import pinocchio as pin  # noqa: E402

from flexbot_control.feedforward import rne_feedforward  # noqa: E402
from flexbot_control.trajectory import from_points  # noqa: E402


def robot():
    try:
        from flexbot_description.model import build_model
        from flexbot_description.params import load_robot_params
        p = load_robot_params()
        return (build_model(p), p.gear_ratio, p.motor_inertia, p.motor_damping,
                'flexbot_sim M-16iB/20 model')
    except Exception as exc:  # noqa: BLE001 - report and fall back
        model = pin.buildSampleModelManipulator()
        n = model.nv
        return (model, np.full(n, 100.0), np.full(n, 1e-3), np.full(n, 1e-2),
                f'pinocchio sample manipulator (flexbot_sim model unavailable: {exc})')


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--samples', type=int, default=4000)
    ap.add_argument('--repeat', type=int, default=20)
    args = ap.parse_args()
    model, gr, jm, dm, name = robot()
    n = model.nv
    dt = 0.5e-3
    rng = np.random.default_rng(0)
    t_end = (args.samples - 1) * dt
    pts = rng.uniform(-0.5, 0.5, size=(6, n))
    pts[0] = 0.0
    if n == 6:
        traj = from_points(np.linspace(0, t_end, 6), pts, dt)
        q, dq, ddq = traj.q, traj.dq, traj.ddq
    else:
        t = np.arange(args.samples) * dt
        q = 0.3 * np.sin(np.outer(t, np.arange(1, n + 1)))
        dq = np.gradient(q, dt, axis=0)
        ddq = np.gradient(dq, dt, axis=0)
    assert len(q) == args.samples, len(q)
    data = model.createData()
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        rne_feedforward(model, q, dq, ddq, gr, jm, dm, data=data)
        times.append(time.perf_counter() - t0)
    bare = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        for i in range(len(q)):
            pin.rnea(model, data, q[i], dq[i], ddq[i])
        bare.append(time.perf_counter() - t0)
    times = np.array(times) * 1e3
    bare = np.array(bare) * 1e3
    print(f'model: {name}')
    print(f'trajectory: {len(q)} samples x {n} joints at {1 / dt:.0f} Hz')
    print(f'rne_feedforward: median {np.median(times):.2f} ms, best {times.min():.2f} ms '
          f'(target < 20 ms) over {args.repeat} runs')
    print(f'bare pinocchio.rnea loop: median {np.median(bare):.2f} ms '
          f'({np.median(bare) / len(q) * 1e3:.2f} us per sample)')
    print(f'mapping + validation overhead: {np.median(times) - np.median(bare):.2f} ms')


if __name__ == '__main__':
    main()
