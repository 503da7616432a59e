"""`ros2 run flexbot_tuning tune --joint joint_1 [--iterations N ...]`: send a Tune goal to the
tuner node (/flexbot/tuning/tune), show a progress bar with the cost per iteration and the ETA,
write the plots, print the summary.  Ctrl-C (or SIGTERM) cancels the goal: the tuner stops
after the current iteration and leaves the best gains that ran ok; the summary still prints.

Exit codes: 0 success, 1 the run failed or was cancelled, 2 bad arguments or no tuner.
"""
from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading
import time

DESCRIPTION = __doc__.split('\n\n')[0]


def parse_args(argv):
    p = argparse.ArgumentParser(prog='ros2 run flexbot_tuning tune', description=DESCRIPTION)
    p.add_argument('--joint', action='append', required=True, dest='joints',
                   help='joint to tune (repeat for several: tuned at once with distinct '
                        'perturbation frequencies)')
    p.add_argument('--task', default='', help='servo task (default arc:<first joint>; '
                   "'loaded' = the trajectory the servo has loaded)")
    p.add_argument('--iterations', type=int, default=65, help='ESC iterations (sec 3.7: 65)')
    p.add_argument('--amplitude', type=float, action='append', dest='amplitudes',
                   help='relative perturbation amplitude, once or 3 per joint (default 0.1)')
    p.add_argument('--frequency', type=float, action='append', dest='frequencies',
                   help='perturbation frequency [rad/iteration], 3 per joint (default: '
                        'sec 3.7 set)')
    p.add_argument('--b', type=float, default=0.1, help='band-pass parameter b (sec 3.2)')
    p.add_argument('--alpha0', type=float, default=0.5, help='initial step alpha_0 (eq 3.16)')
    p.add_argument('--alpha-r', type=float, default=0.5, help='step reduction alpha_r')
    p.add_argument('--sigma0', type=float, default=0.0, help='barrier pole bound [1/s], '
                   '0 = automatic')
    p.add_argument('--gamma', type=float, default=0.0, help='barrier weight, 0 = automatic')
    p.add_argument('--w1', type=float, default=1.0, help='W1 of eq 3.27')
    p.add_argument('--w2', type=float, default=0.3, help='W2 of eq 3.27')
    p.add_argument('--cost-side', choices=('motor', 'load'), default='motor')
    p.add_argument('--mode', choices=('pid', 'dob'), default='pid')
    p.add_argument('--keep-initial', action='store_true',
                   help='restore the initial gains at the end (default: apply the final)')
    p.add_argument('--on-unstable', choices=('continue', 'stop'), default='continue')
    p.add_argument('--initial', action='append', default=[], metavar='JOINT:KP,KV,KI',
                   help="initial gains, e.g. joint_1:10,0.23,0.1 (default: the servo's)")
    p.add_argument('--out', default='', help='directory for the plots (default: the '
                   "tuner's plots as it wrote them; given: redrawn here)")
    p.add_argument('--server-timeout', type=float, default=20.0,
                   help='seconds to wait for the tuner [s]')
    return p.parse_args(argv)


def initial_gains_msgs(items):
    from flexbot_msgs.msg import JointGains
    out = []
    for item in items:
        name, _, vals = item.partition(':')
        try:
            kp, kv, ki = (float(v) for v in vals.split(','))
        except ValueError:
            raise SystemExit(f'--initial {item!r}: expected JOINT:KP,KV,KI') from None
        out.append(JointGains(name=name, kp=kp, kv=kv, ki=ki))
    return out


def make_goal(a):
    from flexbot_msgs.action import Tune
    g = Tune.Goal()
    g.joints = list(a.joints)
    g.task = a.task
    g.iterations = int(a.iterations)
    g.amplitudes = list(a.amplitudes or [0.1])
    g.frequencies = list(a.frequencies or [])
    g.b, g.alpha_0, g.alpha_r = a.b, a.alpha0, a.alpha_r
    g.sigma_0, g.gamma, g.w1, g.w2 = a.sigma0, a.gamma, a.w1, a.w2
    g.cost_side, g.mode, g.on_unstable = a.cost_side, a.mode, a.on_unstable
    g.apply_final = not a.keep_initial
    g.initial_gains = initial_gains_msgs(a.initial)
    return g


def progress_line(k, n, cost, status, t_start, now, width=30) -> str:
    """`[#####.....] 12/65 cost 123.4 ok ETA 0:31`."""
    frac = min(max(k / n, 0.0), 1.0) if n else 1.0
    bar = '#' * int(round(frac * width))
    eta = (now - t_start) / k * (n - k) if k else math.nan
    eta_s = '--:--' if not math.isfinite(eta) else f'{int(eta) // 60}:{int(eta) % 60:02d}'
    c = 'n/a' if not math.isfinite(cost) else f'{cost:.5g}'
    return f'[{bar:<{width}}] {k}/{n} cost {c} {status} ETA {eta_s}'


def summary_text(r) -> str:
    lines = [r.message]
    names = ('initial', 'final', 'best')
    for label, gains in zip(names, (r.initial_gains, r.final_gains, r.best_gains)):
        for g in gains:
            lines.append(f'  {label:8s} {g.name}: Kp {g.kp:.5g}  Kv {g.kv:.5g}  Ki {g.ki:.5g}')
    perf = [p for p in r.performance_cost if math.isfinite(p)]
    if perf:
        lines.append(f'  performance cost first {perf[0]:.6g}, last {perf[-1]:.6g}, best '
                     f'{min(perf):.6g}; non-ok iterations {r.non_ok_iterations}, refused steps '
                     f'{r.refused_steps}')
    for p in r.plot_paths:
        lines.append(f'  plot: {p}')
    return '\n'.join(lines)


def redraw(r, out):
    import numpy as np

    from flexbot_tuning.tuning_report import plot_cost, plot_gains
    k = len(r.cost)
    g = np.asarray(r.gains, dtype=float).reshape(k, -1) if k else np.zeros((0, 3))
    stem = os.path.join(out, 'tune_' + '_'.join(r.gain_joint_names))
    return [plot_cost(stem + '_cost.png', r.cost, r.performance_cost, r.barrier, r.status),
            plot_gains(stem + '_gains.png', list(r.gain_joint_names), g)]


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    import rclpy
    from rclpy.action import ActionClient
    from rclpy.executors import MultiThreadedExecutor

    from flexbot_msgs.action import Tune
    args = rclpy.utilities.remove_ros_args(['tune'] + list(argv))[1:]
    a = parse_args(args)
    rclpy.init(args=['tune'] + list(argv), signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node('tune_cli')
    ex = MultiThreadedExecutor(num_threads=2)
    ex.add_node(node)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()
    stop = threading.Event()

    def on_signal(_sig, _frm):
        stop.set()
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    code = 1
    client = None
    try:
        client = ActionClient(node, Tune, '/flexbot/tuning/tune')
        if not client.wait_for_server(timeout_sec=a.server_timeout):
            print(f'no tuner at /flexbot/tuning/tune within {a.server_timeout:g} s '
                  '(start it: ros2 run flexbot_tuning tuner)', file=sys.stderr)
            return 2
        t0 = time.monotonic()
        n = int(a.iterations)

        def on_fb(msg):
            f = msg.feedback
            line = progress_line(f.iteration, n, f.cost, f.status, t0, time.monotonic())
            print('\r' + line, end='', flush=True) if sys.stdout.isatty() else print(line)
        fut = client.send_goal_async(make_goal(a), feedback_callback=on_fb)
        while not fut.done():
            if stop.wait(0.05):
                break
        if not fut.done():
            print('interrupted before the goal was accepted', file=sys.stderr)
            return 1
        handle = fut.result()
        if not handle.accepted:
            print('goal rejected (is another tuning run active?)', file=sys.stderr)
            return 2
        res_fut = handle.get_result_async()
        cancelled = False
        while not res_fut.done():
            if stop.wait(0.1) and not cancelled:
                print('\ncancelling: the tuner stops after the current iteration ...',
                      file=sys.stderr)
                handle.cancel_goal_async()
                cancelled = True
                stop.clear()
        r = res_fut.result().result
        print()
        if a.out and r.cost:
            r.plot_paths = [os.path.abspath(p) for p in redraw(r, a.out)]
        print(summary_text(r))
        code = 0 if r.success else 1
    finally:
        rclpy.try_shutdown()          # ends the executor's spin
        spin.join(timeout=5.0)
        ex.shutdown(timeout_sec=1.0)
        if client is not None:
            client.destroy()
        node.destroy_node()
    return code


if __name__ == '__main__':
    sys.exit(main())
