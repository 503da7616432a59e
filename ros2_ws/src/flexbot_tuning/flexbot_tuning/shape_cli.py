"""`ros2 run flexbot_tuning shape --joint joint_1`: send a /flexbot/shaping/shape goal, show a
progress bar from its feedback, print the result; the shaper writes the plots into --out.

Exit codes: 0 shaped, 1 the goal failed or was rejected, 2 no shaper, 130 cancelled (Ctrl-C).
"""
import argparse
import os
import sys
import time

import rclpy
from rclpy.action import ActionClient
from rclpy.utilities import remove_ros_args

ACTION = '/flexbot/shaping/shape'


def parse(argv):
    ap = argparse.ArgumentParser(prog='ros2 run flexbot_tuning shape',
                                 description='Input shaping of ch. 5 through the shaper node.')
    ap.add_argument('--joint', action='append', required=True,
                    help='joint to shape (repeat for several, e.g. J1-J3 of the square)')
    ap.add_argument('--task', default='', help='step:<joint> or square (default step:<first '
                    'joint>)')
    ap.add_argument('--method', default='modification',
                    choices=('modification', 'direct', 'zv', 'zvd'))
    ap.add_argument('--k', type=float, action='append', default=[],
                    help='k_j [N m/rad] per --joint (omit to identify)')
    ap.add_argument('--d', type=float, action='append', default=[],
                    help='d_j [N m s/rad] per --joint (omit to identify)')
    ap.add_argument('--ilc-iterations', type=int, default=20)
    ap.add_argument('--posture', default='', help='posture name of the parameter file')
    ap.add_argument('--start', type=float, nargs=6, default=None, metavar='Q',
                    help='explicit start posture, 6 angles [rad]')
    ap.add_argument('--payload', type=float, default=-1.0, help='payload [kg] (-1 = leave)')
    ap.add_argument('--learn-feedforward', action='store_true',
                    help='ILC on the shaped task before the evaluation')
    ap.add_argument('--apply', action='store_true', help='leave the shaped task loaded')
    ap.add_argument('--out', default='out/shape', help='plot directory')
    ap.add_argument('--timeout', type=float, default=900.0, help='wall-clock limit [s]')
    return ap.parse_args(argv)


def bar(done, total, text, width=30):
    frac = min(1.0, done / total) if total else 0.0
    fill = int(round(width * frac))
    sys.stderr.write(f'\r[{"#" * fill}{"." * (width - fill)}] {100 * frac:5.1f} % {text[:70]:70s}')
    sys.stderr.flush()


def main(args=None):
    argv = remove_ros_args(args if args is not None else sys.argv)[1:]
    opts = parse(argv)
    from flexbot_msgs.action import Shape
    rclpy.init(args=args)
    node = rclpy.create_node('shape_cli')
    try:
        client = ActionClient(node, Shape, ACTION)
        if not client.wait_for_server(timeout_sec=10.0):
            print(f'no shaper: {ACTION} not available (ros2 run flexbot_tuning shaper)',
                  file=sys.stderr)
            return 2
        goal = Shape.Goal(joints=opts.joint, task=opts.task or f'step:{opts.joint[0]}',
                          method=opts.method, k_j=opts.k, d_j=opts.d,
                          ilc_iterations=opts.ilc_iterations, posture=opts.posture,
                          payload_mass=opts.payload, apply=opts.apply,
                          learn_feedforward=opts.learn_feedforward,
                          plot_dir=os.path.abspath(opts.out))
        if opts.start:
            goal.start_positions = opts.start
        identify = not opts.k
        total = 2 + (opts.ilc_iterations * len(opts.joint) if identify else 0) \
            + (opts.ilc_iterations if opts.learn_feedforward else 0)
        seen = [0]

        def on_feedback(msg):
            fb = msg.feedback
            if fb.phase in ('ilc', 'evaluate'):
                seen[0] += 1
            bar(seen[0], total, f'{fb.phase} {fb.iteration}: motor {fb.motor_error_norm:.3g} '
                f'load {fb.load_error_norm:.3g} rad')
        fut = client.send_goal_async(goal, feedback_callback=on_feedback)
        rclpy.spin_until_future_complete(node, fut, timeout_sec=30.0)
        handle = fut.result()
        if handle is None or not handle.accepted:
            print('goal rejected (is another shaping goal running?)', file=sys.stderr)
            return 1
        res_f = handle.get_result_async()
        deadline = time.monotonic() + opts.timeout
        try:
            while not res_f.done() and time.monotonic() < deadline:
                rclpy.spin_once(node, timeout_sec=0.1)
        except KeyboardInterrupt:
            c = handle.cancel_goal_async()
            rclpy.spin_until_future_complete(node, c, timeout_sec=5.0)
            rclpy.spin_until_future_complete(node, res_f, timeout_sec=120.0)
            print('\ncancelled', file=sys.stderr)
            return 130
        sys.stderr.write('\n')
        if not res_f.done():
            print(f'no result within {opts.timeout:g} s', file=sys.stderr)
            return 1
        r = res_f.result().result
        print(r.message)
        if not r.success:
            return 1
        for jn, k, d, b, a, red, ib, ia in zip(opts.joint, r.k_j, r.d_j, r.load_error_before,
                                               r.load_error_after, r.reduction,
                                               r.imu_error_before, r.imu_error_after):
            print(f'{jn}: k_j {k:.5g} N m/rad, d_j {d:.5g} N m s/rad, load error 2-norm '
                  f'{b:.4g} -> {a:.4g} rad ({-red:+.1f} %); the IMU shows {ib:.4g} -> '
                  f'{ia:.4g} rad (above 0.5 Hz)')
        print(f'worst window {r.worst_window_start:.2f}-{r.worst_window_end:.2f} s: '
              f'{r.worst_window_change:+.1f} %; added delay {r.added_delay * 1e3:.1f} ms')
        for p in r.plot_paths:
            print(p)
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
