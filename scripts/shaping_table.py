#!/usr/bin/env python3
"""Issue 14 items 5-6: the reproduction of sec 5.4 in the simulator and its baselines, printed as
a table (and plots in out/shaping/): the composed stack in this process (sim + servo, direct
coupling) driven through the servo's services by flexbot_tuning.shaping (the shaper node's own
code, without the action).  Usage: source scripts/env.sh && python scripts/shaping_table.py
[--ilc 20] [--out out/shaping] [--skip-square] [--j2-identified]
[--square-only K1 D1]"""
import argparse
import gc
import os
import random
import sys
import threading
import time

import numpy as np


def compose():
    import rclpy
    from rclpy.callback_groups import ReentrantCallbackGroup
    from rclpy.executors import MultiThreadedExecutor

    from flexbot_control.servo_node import spin_supervisor
    from flexbot_control.stack import build_stack
    from flexbot_runtime.spinning import make_loop_executor, spin_until_shutdown
    from flexbot_tuning.shaper_node import ServicePort
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    ctx = rclpy.Context()
    env = os.environ.get('ROS_DOMAIN_ID', '')       # scripts/reproduce gives each job its own
    rclpy.init(context=ctx, domain_id=int(env) if env.isdigit() else random.randint(120, 200))
    nodes, sup = build_stack(ctx, with_recorder=False)
    loop_exec = make_loop_executor(ctx, per_sample_topics=False)    # direct coupling (issue 15)
    for n in nodes:
        loop_exec.add_node(n)
    threading.Thread(target=spin_until_shutdown, args=(loop_exec, ctx), daemon=True).start()
    spin_supervisor(sup, ctx)
    client = rclpy.create_node('shaping_table', context=ctx)
    mt = MultiThreadedExecutor(num_threads=3, context=ctx)
    mt.add_node(client)
    threading.Thread(target=mt.spin, daemon=True).start()
    return ctx, ServicePort(client, ReentrantCallbackGroup(), nodes[1].dt, 120.0)


def main():
    if 'PYTHONMALLOC' not in os.environ and sys.platform.startswith('linux'):
        # Python's own small-object allocator frees a 1 MB arena only when no object in it
        # lives: the square's dense trajectories (24,201 points per request and per copy, ~15
        # MB of Python objects each) left ~20 MB of arenas behind, pinned by a few objects
        # made meanwhile.  From glibc's malloc the freed objects' pages go back with the heap
        # trims (flexbot_runtime.heap.trim).  The same process (pid) goes on with the setting.
        os.environ['PYTHONMALLOC'] = 'malloc'
        os.execv(sys.executable, [sys.executable, *sys.orig_argv[1:]])
    ap = argparse.ArgumentParser()
    ap.add_argument('--ilc', type=int, default=20)
    ap.add_argument('--out', default='out/shaping')
    ap.add_argument('--skip-square', action='store_true')
    ap.add_argument('--j2-identified', action='store_true',
                    help='shape J2 on the square with its identified k, d (default: nominal)')
    ap.add_argument('--square-only', type=float, nargs=2, default=None, metavar=('K1', 'D1'),
                    help='only the square part (J2, J3 identified as in the full run), with '
                    'these k_1, d_1 (e.g. those the full run identified)')
    opts = ap.parse_args()
    from flexbot_runtime.heap import release_large_blocks, release_middleware_buffers, trim
    release_large_blocks()      # the signals' MB-sized blocks back to the system when freed
    release_middleware_buffers()    # and Fast DDS's copies of them (before rclpy.init)
    import pinocchio as pin

    from flexbot_description.linearize import two_mass_parameters
    from flexbot_description.model import build_model
    from flexbot_description.params import load_robot_params
    from flexbot_tuning.shaping import (IMU_F_CUT, JOINT_NAMES, Goal, above_cut, load_errors,
                                        shape)
    from flexbot_tuning.shaping_plots import write_plots
    nom = load_robot_params()
    model = build_model(nom)
    try:
        from flexbot_sim.truth import load_truth_params   # the judge only (DESIGN sec 7)
        truth = load_truth_params()
    except ImportError:
        truth = None
    ctx, port = compose()
    t_all = time.monotonic()

    def run(label, goal, plots=None):
        t0 = time.monotonic()
        out = shape(port, nom, model, goal)
        wall = time.monotonic() - t0
        # nothing keeps ``out`` after its line and plots: each holds two whole runs' signals
        # (a list of every outcome, never read, held them all to the end of the run)
        own = out.load_error_after_own
        ib, ia = (np.linalg.norm(x) for x in (out.imu_error_before, out.imu_error_after))
        wins = ' '.join(f'{w[0]:.1f}-{w[1]:.1f}s {w[2]:.3g}->{w[3]:.3g} {w[4]:+.0f}%'
                        for w in out.windows)
        print(f'{label:44s} {np.linalg.norm(out.load_error_before):.4g} -> '
              f'{np.linalg.norm(out.load_error_after):.4g} rad ({-out.overall_reduction:+.1f} %)'
              f'; per joint {" ".join(f"{-x:+.1f}%" for x in out.reduction)}'
              f'; IMU {ib:.4g} -> {ia:.4g} ({100 * (ia / ib - 1):+.1f} %)'
              f'; vs own ref {np.linalg.norm(own):.4g}; delay {1e3 * out.added_delay:.1f} ms; '
              f'windows {wins}; transient {out.transient[0]:.4g} -> {out.transient[1]:.4g} '
              f'({100 * (out.transient[1] / out.transient[0] - 1):+.1f} %); {wall:.0f} s wall',
              flush=True)
        if out.imu_error_before is not None and np.all(np.isfinite(out.imu_error_before)):
            # per joint: what the IMU shows beside the ground truth above the same cut-off
            jx = [JOINT_NAMES.index(j) for j in out.joints]
            n = max(len(out.before.load), len(out.after.load))
            tb, ta = (np.linalg.norm(above_cut(load_errors(out.desired, r, n)[:, jx],
                                               port.dt), axis=0)
                      for r in (out.before, out.after))
            print('    IMU per joint ' + '; '.join(
                f'J{j + 1} {ib_:.3g} -> {ia_:.3g} (truth above {IMU_F_CUT:g} Hz {tb_:.3g} -> '
                f'{ta_:.3g})' for j, ib_, ia_, tb_, ta_ in zip(
                    jx, out.imu_error_before, out.imu_error_after, tb, ta)))
        if len(out.stops) > 2:
            print('    stops: ' + '; '.join(f'{w[0]:.1f}-{w[1]:.1f} s {w[2]:.3g} -> {w[3]:.3g} '
                                             f'({w[4]:+.0f} %)' for w in out.stops))
        for note in out.notes:
            print('    note:', note)
        if plots:
            write_plots(out, opts.out, model, prefix=plots + '_')
            # the closed figures (reference cycles: until the collector's next full pass they
            # hold their lines' arrays and Agg buffers, +25-33 MB per square row) go now
            gc.collect()
        trim()      # what the row's evaluation and plots freed: its pages back to the system
        return out

    def square_rows(k, d, ilc, j2_note):
        j3 = ['joint_1', 'joint_2', 'joint_3']
        run('square, J1-J3 eqs 5.7-5.10 only (no deflection)',
            Goal(j3, task='square', k_j=k, d_j=d, deflection=False), plots='square_plain')
        run(f'square, J1-J3 + deflection ({j2_note})',
            Goal(j3, task='square', k_j=k, d_j=d), plots='square')
        if ilc:
            run(f'square, J1-J3 + deflection + ILC feedforward ({ilc})',
                Goal(j3, task='square', k_j=k, d_j=d, learn_feedforward=True,
                     ilc_iterations=ilc), plots='square_ilc')

    def square(k1, d1):
        from flexbot_control.tasks import DEFAULT_SQUARE_START
        idj = {}
        for j in ('joint_2', 'joint_3'):
            i = int(j[-1]) - 1
            try:
                o = run(f'{j} step at the square start (ILC {opts.ilc // 2} + identify)',
                        Goal([j], task=f'step:{j}', start_positions=list(DEFAULT_SQUARE_START),
                             ilc_iterations=opts.ilc // 2))
                idj[j] = (o.kj[0], o.dj[0])
                print(f'identified {j}: k {o.kj[0]:.5g}, d {o.dj[0]:.5g}, f_d '
                      f'{o.identified[0].f_d:.3f} Hz, zeta {o.identified[0].zeta:.4f}')
            except ValueError as exc:
                print(f'{j}: not identified: {exc}')
            if truth is not None:
                tm = two_mass_parameters(truth, i, DEFAULT_SQUARE_START)
                print(f'truth {j}: k {tm.kj:.5g}, d {tm.dj:.5g}, J_l {tm.Jl:.4g}: f_n '
                      f'{np.sqrt(tm.kj / tm.Jl) / 2 / np.pi:.3f} Hz; nominal k '
                      f'{nom.joint_stiffness[i]:.5g}, d {nom.joint_damping[i]:.5g}')
        # J2: sec 5.4 found it too stiff to identify; here its step shows a lower coupled mode
        # (see the printout), so the nominal k_2, d_2 are used unless --j2-identified
        j2_id = opts.j2_identified and 'joint_2' in idj
        k2, d2 = idj['joint_2'] if j2_id else (nom.joint_stiffness[1], nom.joint_damping[1])
        k3, d3 = idj.get('joint_3', (nom.joint_stiffness[2], nom.joint_damping[2]))
        square_rows([k1, k2, k3], [d1, d2, d3], opts.ilc // 2,
                    'J2 identified' if j2_id else 'J2 nominal k, d')
        if 'joint_2' in idj and not j2_id:
            run('square, J1-J3 + deflection (J2 identified)',
                Goal(['joint_1', 'joint_2', 'joint_3'], task='square',
                     k_j=[k1, idj['joint_2'][0], k3], d_j=[d1, idj['joint_2'][1], d3]),
                plots='square_j2_identified')

    if opts.square_only:
        square(*opts.square_only)
        print(f'total {time.monotonic() - t_all:.0f} s wall; load average {os.getloadavg()}')
        sys.stdout.flush()
        os._exit(0)      # executor threads still spin: no rclpy teardown under them (an abort)
    home = nom.posture('home')
    data = model.createData()
    J0 = pin.crba(model, data, home)[0, 0]
    ident = run(f'J1 step, home, modification (ILC {opts.ilc} + identify)',
                Goal(['joint_1'], task='step:joint_1', ilc_iterations=opts.ilc),
                plots='j1_home')
    k1, d1 = ident.kj[0], ident.dj[0]
    idr = ident.identified[0]
    print(f'identified k_1 {k1:.5g} N m/rad, d_1 {d1:.5g} N m s/rad (f_d {idr.f_d:.3f} Hz, '
          f'zeta {idr.zeta:.4f}, J_l nominal {idr.Jl:.4g}); ILC motor error 2-norm '
          f'{idr.ilc_norms[0]:.4g} -> {idr.ilc_norms[-1]:.4g} rad')
    if truth is not None:
        tm = two_mass_parameters(truth, 0, home)
        print(f'truth k_1 {tm.kj:.5g}, d_1 {tm.dj:.5g}, J_l {tm.Jl:.4g}: f_n '
              f'{np.sqrt(tm.kj / tm.Jl) / 2 / np.pi:.3f} Hz, zeta '
              f'{tm.dj / 2 / np.sqrt(tm.kj * tm.Jl):.4f}')
    kd = dict(k_j=[k1], d_j=[d1])
    for m in ('direct', 'zv', 'zvd'):
        run(f'J1 step, home, {m}', Goal(['joint_1'], task='step:joint_1', method=m, **kd),
            plots=f'j1_home_{m}')
    run(f'J1 step, home, modification + ILC feedforward ({opts.ilc})',
        Goal(['joint_1'], task='step:joint_1', learn_feedforward=True, ilc_iterations=opts.ilc,
             **kd), plots='j1_home_mod_ilc')
    for label, q23 in (('90 %', (0.0, 0.3)), ('50 %', (-0.4, 0.0)), ('200 %', (0.4, -0.3))):
        q = home.copy()
        q[1], q[2] = q23
        ratio = pin.crba(model, data, q)[0, 0] / J0
        run(f'J1 step, {label} inertia (actual {100 * ratio:.1f} %), home k,d',
            Goal(['joint_1'], task='step:joint_1', start_positions=list(q), **kd),
            plots=f'j1_inertia_{label.split()[0]}')
    if not opts.skip_square:
        square(k1, d1)
    print(f'total {time.monotonic() - t_all:.0f} s wall; load average {os.getloadavg()}')
    sys.stdout.flush()
    os._exit(0)          # executor threads still spin: no rclpy teardown under them (an abort)


if __name__ == '__main__':
    sys.exit(main())
