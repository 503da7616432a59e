"""`ros2 run flexbot_tuning identify`: send one Identify goal, show progress, print the result.

    ros2 run flexbot_tuning identify --joint joint_1 --method sweep
    ros2 run flexbot_tuning identify --joint joint_2 --method sine_by_sine --frequencies 2 5 10
    ros2 run flexbot_tuning identify --joint joint_1 --method step
    ros2 run flexbot_tuning identify --from-bag run.mcap [--joint joint_1]

Needs the identifier node (`ros2 run flexbot_tuning identifier`) and, online, the servo (e.g.
`ros2 run flexbot_control stack`).  Plots go to --plot-dir (default out/identification).
Ctrl-C cancels the goal (the identifier stops after the current block and restores the servo).
Exit code 0 on success, 1 when the goal failed or was cancelled, 2 when no identifier answers.
"""
import argparse
import os
import sys
import threading
import time

import rclpy
from rclpy.action import ActionClient
from rclpy.executors import MultiThreadedExecutor

from flexbot_msgs.action import Identify
from flexbot_tuning.identification import default_frequencies

ACTION = '/flexbot/identification/identify'


def parse_args(argv):
    p = argparse.ArgumentParser(prog='ros2 run flexbot_tuning identify',
                                description=__doc__.splitlines()[0])
    p.add_argument('--joint', default='', help='joint_1 ... joint_6')
    p.add_argument('--method', default='', help='sweep (default), sine_by_sine or step')
    p.add_argument('--amplitude', type=float, default=0.0,
                   help='torque [N m] (sweep, sine by sine) or step [rad]; 0 = default')
    p.add_argument('--f-start', type=float, default=0.0, help='sweep start [Hz] (1)')
    p.add_argument('--f-end', type=float, default=0.0, help='sweep end [Hz] (100)')
    p.add_argument('--duration', type=float, default=0.0, help='sweep duration [s] (180)')
    p.add_argument('--frequencies', type=float, nargs='*', default=None,
                   help='sine-by-sine frequencies [Hz] (default 24 from 1.5 to 40 Hz)')
    p.add_argument('--dwell', type=float, default=0.0, help='sine-by-sine dwell [s] (2)')
    p.add_argument('--settle', type=float, default=0.0, help='settle [s] (1)')
    p.add_argument('--ilc-iterations', type=int, default=20,
                   help='step: ILC iterations before the log decrement (sec 5.4; 0 = no ILC)')
    p.add_argument('--posture', default='', help='posture name of the parameter file')
    p.add_argument('--posture-positions', type=float, nargs=6, default=None,
                   help='six load-side angles [rad]')
    p.add_argument('--from-bag', default='', help='identify offline from this MCAP')
    p.add_argument('--record', action='store_true', help='record the run into an MCAP')
    p.add_argument('--plot-dir', default='out/identification', help="'' = no plots")
    p.add_argument('--timeout', type=float, default=5.0, help='seconds to find the identifier')
    return p.parse_args(argv)


def make_goal(a):
    g = Identify.Goal()
    g.joint, g.method, g.amplitude = a.joint, a.method, a.amplitude
    if not a.from_bag and not g.method:
        g.method = 'sweep'
    g.f_start, g.f_end, g.duration = a.f_start, a.f_end, a.duration
    if a.frequencies is not None:
        g.frequencies = list(a.frequencies)
    elif g.method == 'sine_by_sine' and not a.from_bag:
        g.frequencies = default_frequencies()
    g.dwell, g.settle, g.posture = a.dwell, a.settle, a.posture
    if a.ilc_iterations < 0:
        raise SystemExit(f'--ilc-iterations must be >= 0, got {a.ilc_iterations}')
    g.ilc_iterations = int(a.ilc_iterations)
    if a.posture_positions:
        g.posture_positions = list(a.posture_positions)
    g.from_bag = os.path.abspath(a.from_bag) if a.from_bag else ''
    g.record = a.record
    g.plot_dir = os.path.abspath(a.plot_dir) if a.plot_dir else ''
    return g


def print_result(r, out=sys.stdout):
    print(('SUCCESS: ' if r.success else 'FAILED: ') + r.message, file=out)
    for n, v, u in zip(r.parameter_names, r.parameter_values, r.parameter_units):
        print(f'  {n:14s} {v:12.6g} {u}', file=out)
    if r.antiresonance:
        print(f'  antiresonance {", ".join(f"{x:.3f}" for x in r.antiresonance)} Hz, '
              f'resonance {", ".join(f"{x:.3f}" for x in r.resonance)} Hz, fit residual '
              f'{r.fit_residual:.3g} dB RMS', file=out)
    if r.frequencies:
        print(f'  {len(r.frequencies)} points {min(r.frequencies):.3g}-'
              f'{max(r.frequencies):.3g} Hz', file=out)
    for p in r.plot_paths:
        print(f'  plot: {p}', file=out)
    if r.record_path:
        print(f'  record: {r.record_path}', file=out)


def main(args=None):
    a = parse_args(sys.argv[1:] if args is None else args)
    rclpy.init()
    node = rclpy.create_node('identify_cli')
    ex = MultiThreadedExecutor(num_threads=2)
    ex.add_node(node)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    client = ActionClient(node, Identify, ACTION)
    code = 1
    try:
        if not client.wait_for_server(timeout_sec=a.timeout):
            print(f'no identifier on {ACTION} (ros2 run flexbot_tuning identifier)',
                  file=sys.stderr)
            return 2
        t0 = time.monotonic()

        def feedback(fb):
            f = fb.feedback
            bar = '#' * int(round(30 * f.progress))
            sys.stdout.write(f'\r[{bar:30s}] {100 * f.progress:5.1f} % block {f.block}/'
                             f'{f.block_count} {f.frequency:7.2f} Hz {f.status:8s} '
                             f'{time.monotonic() - t0:6.1f} s')
            sys.stdout.flush()
        gh_future = client.send_goal_async(make_goal(a), feedback_callback=feedback)
        while not gh_future.done():
            time.sleep(0.05)
        gh = gh_future.result()
        if not gh.accepted:
            print('goal rejected (an identification is running?)', file=sys.stderr)
            return 1
        res_future = gh.get_result_async()
        try:
            while not res_future.done():
                time.sleep(0.05)
        except KeyboardInterrupt:
            print('\ncancelling after the current block ...')
            gh.cancel_goal_async()
            while not res_future.done():
                time.sleep(0.05)
        print()
        r = res_future.result().result
        print_result(r)
        code = 0 if r.success else 1
    finally:
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
