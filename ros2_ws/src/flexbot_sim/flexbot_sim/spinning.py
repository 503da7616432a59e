"""How the per-sample nodes spin (shared by `flexbot_sim sim`, `flexbot_control servo` and
`flexbot_control stack`).

rclpy's SingleThreadedExecutor rebuilds its wait set in Python for every callback (about
100 us with a node's parameter services, timers and subscriptions: DESIGN.md section 5 measured
2,850 in-process round trips/s against 21,000 for the EventsExecutor). The per-sample loop
therefore spins an ``rclpy.experimental.EventsExecutor``, but not with its ``spin()``: in these
rclpy 7.1 wheels that busy-waits holding its queue lock (no timers after the first, no wake-ups
from other threads, no exit on shutdown; see scripts/bench_loop.py).
"""
import rclpy
from rclpy.task import Future


def spin_until_shutdown(executor, context=None, slice_sec=0.5):
    """Spin ``executor`` until ``context`` shuts down (Ctrl-C, SIGTERM, rclpy.shutdown).

    Half-second slices of spin_until_future_complete on a future that never completes
    dispatch events without returning to Python between them (83k vs 53k in-process round
    trips/s for spin_once slices) and still notice the shutdown within a slice."""
    context = context or rclpy.get_default_context()
    never = Future()
    while context.ok():
        executor.spin_until_future_complete(never, timeout_sec=slice_sec)


def make_loop_executor(context=None):
    """The executor of a per-sample loop node (see the module docstring)."""
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)
