#!/usr/bin/env python3
"""Issue 14 items 5-6: the reproduction of sec 5.4 in the simulator and its baselines, printed as
a table (and plots in out/shaping/): the composed stack in this process (sim + servo, direct
coupling) driven through the servo's services by flexbot_tuning.shaping (the shaper node's own
code, without the action).  Usage: source scripts/env.sh && python scripts/shaping_table.py
[--ilc 20] [--out out/shaping] [--skip-square]"""
import argparse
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
    loop_exec = make_loop_executor(ctx)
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
    ap = argparse.ArgumentParser()
    ap.add_argument('--ilc', type=int, default=20)
    ap.add_argument('--out', default='out/shaping')
    ap.add_argument('--skip-square', action='store_true')
    ap.add_argument('--square-only', type=float, nargs=6, default=None,
                    metavar=('K1', 'D1', 'K2', 'D2', 'K3', 'D3'),
                    help='only the square, with these k_j, d_j of J1-J3')
    opts = ap.parse_args()
    import pinocchio as pin

    from flexbot_description.linearize import two_mass_parameters
    from flexbot_description.model import build_model
    from flexbot_description.params import load_robot_params
    from flexbot_tuning.shaping import Goal, shape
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
    rows = []

    def run(label, goal, plots=None):
        t0 = time.monotonic()
        out = shape(port, nom, model, goal)
        wall = time.monotonic() - t0
        rows.append((label, out, wall))
        own = out.load_error_after_own
        print(f'{label:44s} {np.linalg.norm(out.load_error_before):.4g} -> '
              f'{np.linalg.norm(out.load_error_after):.4g} rad ({-out.overall_reduction:+.1f} %)'
              f'; vs own ref {np.linalg.norm(own):.4g}; delay {1e3 * out.added_delay:.1f} ms; '
              f'windows {" ".join(f"{w[4]:+.0f}%" for w in out.windows)}; transient '
              f'{out.transient[0]:.4g} -> {out.transient[1]:.4g} '
              f'({100 * (out.transient[1] / out.transient[0] - 1):+.1f} %); {wall:.0f} s wall',
              flush=True)
        if plots:
            write_plots(out, opts.out, model, prefix=plots + '_')
        return out

    if opts.square_only:
        k, d = opts.square_only[0::2], opts.square_only[1::2]
        run('square, joint_1+joint_2+joint_3 modification',
            Goal(['joint_1', 'joint_2', 'joint_3'], task='square', k_j=k, d_j=d), plots='square')
        run('square, joint_1+joint_3 modification (J2 left out)',
            Goal(['joint_1', 'joint_3'], task='square', k_j=[k[0], k[2]], d_j=[d[0], d[2]]),
            plots='square_no_j2')
        try:
            run('square, joint_1 modification only',
                Goal(['joint_1'], task='square', k_j=[k[0]], d_j=[d[0]]), plots='square_j1')
        except ValueError as exc:          # ShapingError: say so, as a row of the table
            print(f'square, joint_1 modification only: failed: {exc}')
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
        idj = {}
        for j in ('joint_2', 'joint_3'):
            try:
                o = run(f'{j} step, home (ILC {opts.ilc // 2} + identify)',
                        Goal([j], task=f'step:{j}', ilc_iterations=opts.ilc // 2))
                idj[j] = (o.kj[0], o.dj[0])
                print(f'identified {j}: k {o.kj[0]:.5g}, d {o.dj[0]:.5g}, f_d '
                      f'{o.identified[0].f_d:.3f} Hz, zeta {o.identified[0].zeta:.4f}')
            except ValueError as exc:
                print(f'{j}: not identified: {exc}')
        joints = ['joint_1'] + list(idj)
        ks = [k1] + [idj[j][0] for j in idj]
        ds = [d1] + [idj[j][1] for j in idj]
        run(f'square, {"+".join(joints)} modification', Goal(joints, task='square', k_j=ks,
                                                              d_j=ds), plots='square')
        if 'joint_2' in idj:
            jj = [j for j in joints if j != 'joint_2']
            run(f'square, {"+".join(jj)} modification (J2 left out)',
                Goal(jj, task='square', k_j=[ks[joints.index(j)] for j in jj],
                     d_j=[ds[joints.index(j)] for j in jj]), plots='square_no_j2')
    print(f'total {time.monotonic() - t_all:.0f} s wall; load average {os.getloadavg()}')
    sys.stdout.flush()
    os._exit(0)          # executor threads still spin: no rclpy teardown under them (an abort)


if __name__ == '__main__':
    sys.exit(main())
