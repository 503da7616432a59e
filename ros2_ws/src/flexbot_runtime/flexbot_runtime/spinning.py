"""How the per-sample nodes spin (shared by `flexbot_sim sim`, `flexbot_control servo` and
`flexbot_control stack`).

rclpy's SingleThreadedExecutor rebuilds its wait set in Python for every callback (about
100 us with a node's parameter services, timers and subscriptions: DESIGN.md section 5 measured
2,850 in-process round trips/s against 21,000 for the EventsExecutor). The per-sample loop
therefore spins an ``rclpy.experimental.EventsExecutor``, but not with its ``spin()``: in these
rclpy 7.1 wheels that busy-waits holding its queue lock (no timers after the first, no wake-ups
from other threads, no exit on shutdown; see scripts/bench_loop.py).
"""
import os

import rclpy
from rclpy.task import Future



def sigint_without_keyboard_interrupt():
    """Call before ``rclpy.init``: Ctrl-C (SIGINT) then only shuts the contexts down (rclpy's
    own handler, which chains to this one) instead of also raising KeyboardInterrupt wherever
    the main thread is. A KeyboardInterrupt raised inside a recorder's write, between the MCAP
    writer counting a message and finishing the chunk that holds it, lost that chunk (once in
    five Ctrl-C'ed demos: the summary counted 4,939 messages the file did not hold). The spin
    loops here end on the shut-down context instead. Main thread only (``signal.signal``)."""
    import signal

    def _shutdown_only(_signum, _frame):
        pass                                   # rclpy's handler ran first and shut down
    signal.signal(signal.SIGINT, _shutdown_only)


def start_or_exit_code(build, name, built=None, running=None):
    """Build a process's nodes, sorting out a start that cannot go on. ``build(built)`` makes
    the nodes, appending each to ``built`` the moment it exists, and returns what the caller
    spins. Returns ``(result, None)``, or ``(None, code)`` once the nodes in ``built`` are
    destroyed (newest first: a recorder finishes its record) and rclpy is shut down:

    * 0 when the context is down (SIGTERM or Ctrl-C while starting: a demo killed as its stack
      starts, the parent-death signal of flexbot_runtime.orphans; the next node cannot be made
      on the shut-down context). Not an error: one INFO line;
    * 2 for a ValueError (a bad parameter) or rclpy's ParameterException (a parameter of the
      wrong type, or outside its descriptor's range): one FATAL line saying which;
    * anything else is re-raised after the same clean-up.

    One policy for the sim, servo, stack and supervision processes. ``running`` (optional,
    ``exc -> message or None``) lets a caller name a failure of its own as a FATAL exit 2."""
    from rclpy.exceptions import ParameterException
    built = [] if built is None else built
    logger = rclpy.logging.get_logger(name)
    try:
        return build(built), None
    except (Exception, KeyboardInterrupt) as exc:  # noqa: BLE001 - sorted here
        code = None
        own = running(exc) if running is not None else None
        if own:
            logger.fatal(f'cannot start: {own}')
            code = 2
        elif not rclpy.ok() or isinstance(exc, KeyboardInterrupt):
            logger.info(f'shut down while starting ({len(built)} node(s) built): exiting')
            code = 0
        elif isinstance(exc, (ValueError, ParameterException)):
            logger.fatal(f'cannot start: {exc}')   # e.g. `-p rate:=fast`: the type, which
            code = 2
        for node in reversed(built):
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001 - shutting down
                pass
        rclpy.try_shutdown()
        if code is None:
            raise
        return None, code


def spin_until_shutdown(executor, context=None, slice_sec=0.5):
    """Spin ``executor`` until ``context`` shuts down (Ctrl-C, SIGTERM, rclpy.shutdown).

    Half-second slices of spin_until_future_complete on a future that never completes
    dispatch events without returning to Python between them (83k vs 53k in-process round
    trips/s for spin_once slices) and still notice the shutdown within a slice.

    A new future per slice: the executor adds a done callback to the future it spins on (the
    SingleThreadedExecutor one per callback it runs), so one future kept for the whole spin
    held every one of them, as many as callbacks ran (issue 15 item 5: ~170 lambdas a second
    in the composed stack, ~2,000 per square iteration, never freed)."""
    from rclpy._rclpy_pybind11 import RCLError
    from rclpy.executors import ExternalShutdownException
    context = context or rclpy.get_default_context()
    try:
        while context.ok():
            executor.spin_until_future_complete(Future(), timeout_sec=slice_sec)
    except ExternalShutdownException:
        pass                                   # the shutdown this waits for
    except RCLError:
        # a wait set cannot be made on a context shut down between the ok() check and the
        # wait (SIGTERM as a stack starts): the shutdown this waits for, too; else re-raise
        if context.ok():
            raise


def make_loop_executor(context=None, per_sample_topics=True):
    """The executor of a per-sample loop node (see the module docstring).

    ``per_sample_topics=False`` (the composed stack's direct coupling, where each sample is
    handed over in process and the executor only runs the sim's wall-clock slices, the status
    timers, the services and the recorder): rclpy's SingleThreadedExecutor instead. There the
    EventsExecutor's speed buys nothing and its service dispatch was found unreliable (issue
    15): with the sim stepping in 4 ms timer slices on it, a /flexbot/sim/reset request was in
    the sim's reader within 15 ms (taken by a probe from the timer) but dispatched only 0.03 s
    to 23 s later, growing over an ESC run (the rmw's new-request event came late or not at
    all; the waitset executors of the supervisor and the tuning nodes in the same process got
    theirs within 50 ms). A waitset executor looks at the readers every time it waits."""
    if not per_sample_topics:
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def set_cpu_affinity(cpus):
    """Pin every thread of this process (the executor's, the DDS middleware's) to ``cpus``, as
    ros2_control's controller manager does with its ``cpu_affinity`` parameter. Empty: leave
    the affinity alone. Returns the CPU set in effect; ValueError names CPUs this process may
    not use.

    Why: a sim and a servo in separate processes alternate every sample, each waking the
    other through the middleware's threads; on this 2-vCPU machine keeping each process on its
    own CPU made that loop about 1.2-1.3x faster (scripts/bench_loop.py prints both)."""
    cpus = [int(c) for c in cpus]
    if not cpus:
        return set(os.sched_getaffinity(0))
    n = os.cpu_count() or 1
    bad = sorted(c for c in set(cpus) if not 0 <= c < n)
    if bad:
        raise ValueError(f'cpu_affinity {cpus}: no CPU {bad} on this machine (CPUs 0..{n - 1})')
    try:
        os.sched_setaffinity(0, cpus)          # the calling thread first: checks the cpuset
    except OSError as exc:
        raise ValueError(f'cpu_affinity {cpus} not allowed here: {exc}') from None
    for tid in os.listdir('/proc/self/task'):
        try:
            os.sched_setaffinity(int(tid), cpus)
        except (ProcessLookupError, PermissionError):  # a thread that just ended
            pass
    return set(os.sched_getaffinity(0))


def apply_cpu_affinity_parameter(node):
    """Read the node's declared ``cpu_affinity`` parameter ([-1] or [] = leave alone) and pin
    the process (:func:`set_cpu_affinity`); logs what it did. Returns the CPUs in effect."""
    cpus = [int(c) for c in node.get_parameter('cpu_affinity').value]
    if cpus in ([], [-1]):
        return set_cpu_affinity([])
    if any(c < 0 for c in cpus):
        raise ValueError(f'cpu_affinity must list CPU numbers >= 0 (or be [-1]), got {cpus}')
    now = set_cpu_affinity(cpus)
    node.get_logger().info(f'pinned to CPUs {sorted(now)} (cpu_affinity)')
    return now


def quiet_at_shutdown(callback):
    """Decorate a node's per-sample callback so that Ctrl-C or SIGTERM under a running sample
    ends it quietly instead of reaching the executor, which would log it as FATAL: a
    KeyboardInterrupt raised inside it shuts the context down (as rclpy's own signal handler
    does) and returns; an exception raised because the context shut down under it ("publisher's
    context is invalid") returns; any other exception, or one while the context is still up,
    propagates. Costs one Python call per callback (the try block itself is free)."""
    import functools

    @functools.wraps(callback)
    def wrapper(self, *args):
        try:
            return callback(self, *args)
        except KeyboardInterrupt:
            try:
                self.context.try_shutdown()
            except Exception:  # noqa: BLE001 - rclpy's signal handler shut it down meanwhile
                pass
            return None
        except Exception:
            if self.context.ok():
                raise
            return None
    return wrapper


def run_supervision_node(make_node, name, ready_message=None, args=None, num_threads=4):
    """The ``main()`` of a supervision node (tuner, identifier, shaper): rclpy up, the node on a
    MultiThreadedExecutor (its long actions block one thread while they wait for the servo's
    services on the others) until Ctrl-C or SIGTERM, everything torn down. A ValueError from
    the node's constructor (a bad parameter) is one FATAL line and exit code 2. Returns the exit
    code."""
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
    from flexbot_runtime.orphans import end_despite_stuck_callbacks
    rclpy.init(args=args)

    def build(built):
        built.append(make_node())
        return built[-1]
    node, code = start_or_exit_code(build, name)
    if node is None:
        return end_despite_stuck_callbacks(code, logger=rclpy.logging.get_logger(name))
    executor = None
    try:
        executor = MultiThreadedExecutor(num_threads=num_threads)
        executor.add_node(node)
        if ready_message:
            node.get_logger().info(ready_message)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: BLE001 - a callback racing the shutdown (context invalid)
        if rclpy.ok():
            raise
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    # a goal's callback still waiting for the servo (gone, or cut off by SIGTERM) must not
    # keep the process alive for its timeout (service_timeout, iteration_timeout: minutes)
    return end_despite_stuck_callbacks(0, logger=rclpy.logging.get_logger(name))
