"""Launch-free test harness: start real nodes in-process or as `ros2 run` processes.

Every test gets its own ROS_DOMAIN_ID (0-101 per the ROS 2 docs for Linux) with discovery limited
to this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST); whatever a test starts is torn down
when it ends, pass, fail or time out.

* In-process: `InProcessGraph` owns an rclpy Context initialised on the test's domain and an
  EventsExecutor spinning in a thread; `add(node)` puts a node on it.
* Processes: `ProcessGroup.start([...])` runs a command in its own session (process group);
  `stop()` sends SIGINT, then SIGTERM, then SIGKILL to the whole group and checks nothing of it
  is left (no orphans, children included).
"""
import os
import signal
import subprocess
import threading
import time

from flexbot_tuning.stack_runner import StackRunner

_DOMAIN_FIRST, _DOMAIN_LAST = 10, 99
_domain_counter = [0]


def domain_range():
    """10..99, or FLEXBOT_TEST_DOMAINS='FIRST-LAST' (a range of one's own on a shared
    machine)."""
    spec = os.environ.get('FLEXBOT_TEST_DOMAINS', '')
    if spec:
        first, _, last = spec.partition('-')
        first, last = int(first), int(last or first)
        if not 0 <= first <= last <= 232:
            raise ValueError(f'FLEXBOT_TEST_DOMAINS={spec!r}: want FIRST-LAST within 0..232')
        return first, last
    return _DOMAIN_FIRST, _DOMAIN_LAST


def allocate_domain_id():
    """A domain id for one test, spread by pid so concurrent test runs rarely collide."""
    first, last = domain_range()
    span = last - first + 1
    k = _domain_counter[0]
    _domain_counter[0] += 1
    return first + (os.getpid() * 7 + k) % span


def wait_for(predicate, timeout, what='condition', period=0.01):
    """Poll predicate() until it is truthy; raise TimeoutError naming `what` otherwise."""
    end = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > end:
            raise TimeoutError(f'timed out after {timeout:g} s waiting for {what}')
        time.sleep(period)


class InProcessGraph:
    """An rclpy context on one domain with a SingleThreadedExecutor spinning in a background
    thread.  Not the EventsExecutor: it dispatched service requests and responses late or never
    (issue 15: a sim/reset request in the reader for seconds; in CI, test clients whose answers
    never came and a SimStatus subscription that went silent), the waitset executor looks at
    every reader each time it waits."""

    def __init__(self, domain_id, events=False):
        """events=True: the EventsExecutor after all, for a graph that spins per-sample topics
        at 2 kHz (tests/test_stack.py's loop nodes and its subscription to every command)."""
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.experimental import EventsExecutor
        self._rclpy = rclpy
        self.domain_id = domain_id
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.executor = (EventsExecutor if events else SingleThreadedExecutor)(
            context=self.context)
        self.nodes = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name='test-executor', daemon=True)
        self._thread.start()

    def _spin(self):
        # spin_once in a loop rather than spin(): nodes are added from the test thread while it
        # spins, so keep each spin short.
        while not self._stop.is_set() and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.02)
            except Exception:  # noqa: BLE001 - shutdown races end the spin
                if self._stop.is_set() or not self.context.ok():
                    break
                raise

    def create_node(self, name, **kwargs):
        """A plain helper node (clients, probes) in this graph."""
        node = self._rclpy.create_node(name, context=self.context, **kwargs)
        return self.add(node)

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def call(self, client, request, timeout=10.0, retry_every=None):
        """Call a service from the test thread while the executor thread spins.

        retry_every (idempotent requests only): send the request again when no answer came in
        that many seconds. Around discovery a request can go unanswered for good: one sent
        before the client knows a restarted server goes to the dead one, and a server that has
        not yet matched the client's response reader drops its answer ("client will not
        receive response")."""
        if not client.wait_for_service(timeout_sec=timeout):
            raise TimeoutError(f'service {client.srv_name} not available within {timeout:g} s')
        end = time.monotonic() + timeout
        while True:
            future = client.call_async(request)
            wait = end - time.monotonic() if retry_every is None else min(
                retry_every, end - time.monotonic())
            try:
                wait_for(future.done, max(wait, 0.0), what=f'response of {client.srv_name}')
                return future.result()
            except TimeoutError:
                client.remove_pending_request(future)
                if retry_every is None or time.monotonic() >= end:
                    raise

    def close(self):
        self._stop.set()
        self._thread.join(timeout=5.0)
        try:
            self.executor.shutdown(timeout_sec=2.0)
        except Exception:  # noqa: BLE001
            pass
        for node in reversed(self.nodes):
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001
                pass
        self.nodes.clear()
        self.context.try_shutdown()


def sigint_as_from_a_terminal():
    """A ``preexec_fn``: SIGINT back to its default in the child, so Python there turns Ctrl-C
    into KeyboardInterrupt as it does for a command typed at a terminal.  A suite started as a
    background job of a non-interactive shell inherits SIGINT ignored (and passes it on through
    exec): the demo then never saw the tests' Ctrl-C."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class ProcessGroup:
    """Processes started in their own sessions, all killed (with their children) on stop()."""

    def __init__(self, env, log_dir):
        self.env = env
        self.log_dir = log_dir
        self.procs = []

    def start(self, argv, name=None):
        name = name or os.path.basename(argv[0] if argv[0] != 'ros2' else '_'.join(argv[1:4]))
        log_path = os.path.join(self.log_dir, f'{name}-{len(self.procs)}.log')
        log = open(log_path, 'wb')
        proc = subprocess.Popen(argv, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True,
                                preexec_fn=sigint_as_from_a_terminal)
        proc.log_path = log_path
        proc.log_file = log
        self.procs.append(proc)
        return proc

    @staticmethod
    def output(proc):
        proc.log_file.flush()
        with open(proc.log_path, 'rb') as f:
            return f.read().decode(errors='replace')

    @staticmethod
    def group_alive(pgid):
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True

    def stop(self, proc, grace=5.0):
        """SIGINT, then SIGTERM, then SIGKILL to the whole process group; returns the exit code."""
        pgid = proc.pid  # start_new_session: the process leads its own group
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            if proc.poll() is None or self.group_alive(pgid):
                try:
                    os.killpg(pgid, sig)
                except ProcessLookupError:
                    pass
                end = time.monotonic() + wait
                while time.monotonic() < end and (proc.poll() is None or self.group_alive(pgid)):
                    time.sleep(0.02)
        proc.wait(timeout=5.0)
        proc.log_file.close()
        if self.group_alive(pgid):
            raise RuntimeError(f'process group {pgid} survived SIGKILL')
        return proc.returncode

    def stop_all(self):
        errors = []
        for proc in reversed(self.procs):
            try:
                self.stop(proc)
            except Exception as exc:  # noqa: BLE001
                errors.append(exc)
        self.procs.clear()
        if errors:
            raise errors[0]


class ComposedStack(StackRunner):
    """The composed stack (flexbot_control.stack.build_stack) in a context of its own, started
    with ``args`` (e.g. ['--ros-args', '-p', 'sim:mode:=realtime']): the loop nodes spin on the
    loop executor thread of `ros2 run flexbot_control stack`, the supervisor on its own
    executor; ``call(srv_type, name, request, timeout)`` from a client node. ``nodes[0]`` is
    the sim, ``supervisor`` the servo supervisor. close() tears everything down.
    (flexbot_tuning.stack_runner.StackRunner, the runner the studies and scripts use.)"""

    def __init__(self, domain_id, args=None, coupling='direct', with_recorder=False):
        super().__init__(domain_id, args=args, coupling=coupling, with_recorder=with_recorder,
                         client_name='composed_stack_client')
