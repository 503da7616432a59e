#!/usr/bin/env python3
"""Echo node of the two-process DDS ping-pong of scripts/bench_loop.py, and the ways to spin.

Republishes every /bench/ping sensor_msgs/JointState onto /bench/pong with the QoS of the
flexbot per-sample stream (flexbot_sim.sim_node.STREAM_QOS). By default it hands the
serialized CDR bytes straight back (raw subscription, bytes published), as the sim and servo
nodes do with their per-sample messages; with --typed it deserializes to a JointState and
publishes the object (the kind of DESIGN.md section 5's table).

Usage: bench_echo.py [--executor slices|spin|future|single] [--typed] [--cpu-affinity N ...]
  slices: EventsExecutor.spin_once(timeout_sec=0.1) in a loop (flexbot_control.servo_node.
          spin_until_shutdown, what `ros2 run flexbot_control servo` and `stack` do)
  spin:   EventsExecutor.spin() (what they did before; see SPIN_MODES)
  future: EventsExecutor.spin_until_future_complete(never_done, timeout_sec=0.5) in a loop
  single: rclpy.spin(), the SingleThreadedExecutor (what `ros2 run flexbot_sim sim` does)
Prints 'ready' once its pong publisher has matched a subscriber, then spins until SIGINT.
"""
import argparse
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.task import Future
from sensor_msgs.msg import JointState

from flexbot_runtime.qos import STREAM_QOS

# Measured with the rclpy 7.1.6 wheels here: EventsExecutor.spin() (no timeout) waits on its
# event queue's condition variable until steady_clock::time_point::max(); the wait returns at
# once every time, so the thread busy-polls (100 % of a core while idle) holding the queue
# mutex almost always, and every other thread that queues an event starves: its timers stop
# firing, wake() and publishing from another thread of the same context block, and DDS
# samples from other processes are not dispatched. A finite timeout (spin_once or
# spin_until_future_complete with timeout_sec) waits properly.
SPIN_MODES = ('slices', 'spin', 'future')


def spin_events(executor, context, mode):
    """Spin an EventsExecutor in `mode` (see SPIN_MODES) until the context shuts down or a
    callback raises (the exception propagates)."""
    if mode == 'spin':
        executor.spin()
    elif mode == 'slices':
        try:
            from flexbot_control.servo_node import spin_until_shutdown
        except ImportError:            # older servo_node: the same loop
            def spin_until_shutdown(ex, ctx):
                while ctx.ok():
                    ex.spin_once(timeout_sec=0.1)
        spin_until_shutdown(executor, context)
    elif mode == 'future':
        never = Future()
        while context.ok():
            executor.spin_until_future_complete(never, timeout_sec=0.5)
    else:
        raise ValueError(f'unknown spin mode {mode!r}; valid: {SPIN_MODES}')


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--executor', choices=SPIN_MODES + ('single',), default='slices')
    ap.add_argument('--typed', action='store_true', help='deserialize and republish objects')
    ap.add_argument('--cpu-affinity', type=int, nargs='*', default=[],
                    help='pin this process to these CPUs (as the nodes\' cpu_affinity)')
    args = ap.parse_args()
    rclpy.init()
    if args.cpu_affinity:
        from flexbot_runtime.spinning import set_cpu_affinity
        set_cpu_affinity(args.cpu_affinity)
    node = rclpy.create_node('bench_echo')
    pub = node.create_publisher(JointState, '/bench/pong', STREAM_QOS)
    node.create_subscription(JointState, '/bench/ping', pub.publish, STREAM_QOS,
                             raw=not args.typed)
    try:
        while pub.get_subscription_count() < 1:
            time.sleep(0.01)
        print('ready', flush=True)
        if args.executor == 'single':
            rclpy.spin(node)
        else:
            from rclpy.experimental import EventsExecutor
            ex = EventsExecutor()
            ex.add_node(node)
            spin_events(ex, rclpy.get_default_context(), args.executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
