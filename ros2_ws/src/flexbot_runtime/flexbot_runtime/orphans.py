"""No orphaned stacks (issue 15 item 5): a stack process must not outlive whoever started it,
and a demo, a reproduce or a study must not share a ROS domain with a stack it did not start.

A composed stack left running by a SIGKILLed demo, reproduce or :func:`run_jobs` parent kept
its domain and answered the services of the next run there (its servo took that run's goals).
Two guards:

* :func:`die_with_parent` (``preexec_fn`` of ``subprocess.Popen``) and :func:`tie_to_parent`
  (first thing in a ``multiprocessing`` child): Linux's ``prctl(PR_SET_PDEATHSIG, SIGTERM)``,
  so the child gets SIGTERM (rclpy's handler: the nodes shut down, a record is finished) the
  moment its parent dies, SIGKILL included.  The setting survives ``exec`` (``ros2 run``
  execs the node's executable).  Linux fires it when the *thread* that started the child ends,
  so start children from a thread that lives as long as they should (the main thread, or one
  that waits for them).  Elsewhere (no ``prctl``) both are no-ops: the domain check below is
  then the only guard.
* :func:`flexbot_nodes_on`: a graph query on a domain for FlexBot's nodes (the stack's sim,
  servo, servo_supervisor, recorder, the tuning nodes) or services under ``/flexbot/``;
  callers skip a domain where it finds any.
"""
import os
import signal
import time

PR_SET_PDEATHSIG = 1          # linux/prctl.h
FLEXBOT_NODES = frozenset({'sim', 'servo', 'servo_supervisor', 'recorder', 'tuner',
                           'identifier', 'shaper'})

_prctl = None


def _load_prctl():
    """libc's prctl, loaded once in the parent (a preexec_fn should not dlopen), or None."""
    global _prctl
    if _prctl is None:
        _prctl = False
        if os.uname().sysname == 'Linux':
            try:
                import ctypes
                fn = ctypes.CDLL(None, use_errno=True).prctl
                fn.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong,
                               ctypes.c_ulong]
                fn.restype = ctypes.c_int
                _prctl = fn
            except (OSError, AttributeError):
                pass
    return _prctl or None


def pdeathsig_supported():
    return _load_prctl() is not None


def tie_to_parent(parent_pid, sig=signal.SIGTERM):
    """In a child: receive ``sig`` when the parent dies; if ``parent_pid`` already died (the
    child was re-parented before this ran), take ``sig`` now.  Returns whether the tie is set
    (False where prctl is missing)."""
    prctl = _load_prctl()
    if prctl is None:
        return False
    if prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
        return False
    if os.getppid() != parent_pid:
        os.kill(os.getpid(), sig)
    return True


def die_with_parent(sig=signal.SIGTERM):
    """A ``preexec_fn`` for ``subprocess.Popen``: the child gets ``sig`` when this process
    (the thread calling Popen) dies.  None where prctl is missing (Popen then runs no
    preexec_fn)."""
    if _load_prctl() is None:
        return None
    parent = os.getpid()

    def preexec():
        tie_to_parent(parent, sig)
    return preexec


def end_despite_stuck_callbacks(code, grace=3.0, logger=None):
    """Call at the very end of a process's main, after its nodes are destroyed: let the idle
    worker threads of thread pools end (what Python does at exit), wait up to ``grace`` s for
    the busy ones and the other non-daemon threads, then, if any is still alive, exit at once
    with ``code`` (``os._exit``, after flushing stdout/stderr) instead of letting Python wait
    for it at exit.  A callback of a MultiThreadedExecutor (a thread-pool worker: Python joins
    those at exit even when they are daemon threads) waiting for something the shut-down
    process will never deliver (the supervisor's run_iteration waiting for the sim's reset or
    the end of a run, a tuner's goal waiting for the supervisor) kept the stack process alive
    for that wait's timeout, 10 s to minutes, after SIGTERM.  Returns ``code`` when nothing
    hangs."""
    import sys
    import threading
    pools = {}
    try:                                  # CPython's own exit step for thread pools, early
        import concurrent.futures.thread as cft
        pools = dict(getattr(cft, '_threads_queues', {}))
        with getattr(cft, '_global_shutdown_lock', threading.Lock()):
            cft._shutdown = True
        for q in pools.values():
            q.put(None)                   # an idle worker ends on it; a busy one later
    except Exception:  # noqa: BLE001 - internals of another Python: only non-daemon threads
        pass
    me = threading.current_thread()
    end = time.monotonic() + grace
    while True:
        stuck = [t for t in threading.enumerate() if t is not me and t.is_alive()
                 and (not t.daemon or t in pools)]
        if not stuck or time.monotonic() > end:
            break
        time.sleep(0.05)
    if not stuck:
        return code
    msg = (f'{len(stuck)} callback thread(s) still busy {grace:g} s after shutdown '
           f'({", ".join(t.name for t in stuck[:4])}): exiting without them')
    try:
        logger.warning(msg)
    except Exception:  # noqa: BLE001 - no logger, or logging already finalised
        print(msg, file=sys.stderr)
    for f in (sys.stdout, sys.stderr):
        try:
            f.flush()
        except Exception:  # noqa: BLE001 - exiting
            pass
    os._exit(code)


def flexbot_nodes_on(domains, wait=4.0, period=0.1):
    """{domain: sorted ['/ns/name' of FlexBot nodes, '/flexbot/... services']} for each domain
    of ``domains`` (an int or a list) on which any lives now (localhost discovery, as the
    demo's and reproduce's nodes use); domains with none are left out.  Each domain is
    watched for up to ``wait`` s (together, not one after another); one found ends the wait
    for its domain.  A live stack is seen in about 0.3 s, but when the probe's first
    announcements are missed only at the next periodic one, 3 s later (measured: 14 of 15
    probes within 1.2 s, one at 2.9 s), hence the 4 s: a clean domain costs that much."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    domains = [domains] if isinstance(domains, int) else list(domains)
    unset = 'ROS_AUTOMATIC_DISCOVERY_RANGE' not in os.environ
    probes = {}
    found = {}
    try:
        for d in domains:
            ctx = rclpy.Context()
            if unset:                  # localhost, the demo's and reproduce's setting
                os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
            try:
                rclpy.init(context=ctx, domain_id=int(d), args=[],
                           signal_handler_options=SignalHandlerOptions.NO)
            finally:
                if unset:
                    os.environ.pop('ROS_AUTOMATIC_DISCOVERY_RANGE', None)
            probes[d] = (ctx, rclpy.create_node(f'flexbot_domain_probe_{os.getpid()}_{d}',
                                                context=ctx, start_parameter_services=False,
                                                enable_rosout=False))
        end = time.monotonic() + wait
        while probes:
            for d in list(probes):
                node = probes[d][1]
                names = [f'{ns.rstrip("/")}/{n}' for n, ns in node.get_node_names_and_namespaces()
                         if n in FLEXBOT_NODES or n.startswith('flexbot_') and
                         not n.startswith('flexbot_domain_probe_')]
                names += [s for s, _ in node.get_service_names_and_types()
                          if s.startswith('/flexbot/')]
                if names:
                    found[d] = sorted(set(names))
                    _close(*probes.pop(d))
            if time.monotonic() > end:
                break
            time.sleep(period)
    finally:
        for ctx, node in probes.values():
            _close(ctx, node)
    return found


def _close(ctx, node):
    try:
        node.destroy_node()
    except Exception:  # noqa: BLE001 - closing a probe
        pass
    ctx.try_shutdown()


def describe(names, limit=4):
    """'servo, sim, ... (n in all)' for a log line."""
    short = [n.rsplit('/', 1)[-1] if not n.startswith('/flexbot/') else n for n in names]
    text = ', '.join(short[:limit])
    return text + (f' ... ({len(short)} in all)' if len(short) > limit else '')


def main(argv=None):
    """``python -m flexbot_runtime.orphans [--wait S] DOMAIN ...``: one JSON line
    {domain: [FlexBot nodes and services]} of the domains on which any lives (scripts/reproduce
    asks this way to keep rclpy out of its own process)."""
    import argparse
    import json
    ap = argparse.ArgumentParser(description=main.__doc__.splitlines()[0])
    ap.add_argument('domains', type=int, nargs='+')
    ap.add_argument('--wait', type=float, default=4.0)
    args = ap.parse_args(argv)
    bad = [d for d in args.domains if not 0 <= d <= 232]
    if bad:
        ap.error(f'ROS domain ids must be in 0..232, got {bad}')
    print(json.dumps({str(d): v for d, v in flexbot_nodes_on(args.domains, args.wait).items()}))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
