"""The composed stack (sim + servo) driven through the servo's services, for studies and scripts.

One runner instead of a copy per script (dob_range, scripts/stable_ranges.py, the tests'
harness.ComposedStack):

* :class:`StackRunner` builds flexbot_control.stack.build_stack (the simulated robot and the
  servo, as ``ros2 run flexbot_control stack`` does) in an rclpy Context of its own on one ROS
  domain, in this process: the loop nodes spin on a loop executor thread
  (flexbot_runtime.spinning.make_loop_executor), the supervisor on its own executor, and a
  client node, spun only while a call waits, calls the servo's services with a timeout
  (:meth:`StackRunner.call`; one client per service name, kept).  Helpers for the servo's
  services raise :class:`Refused` with the servo's message when it says no;
  :meth:`StackRunner.iterate` runs one iteration of a task with gains forced (pid) or with C_t
  in DOB mode.  :meth:`StackRunner.close` tears it down.
* :func:`run_jobs` runs independent jobs ``fn(runner, job)`` on ``workers`` such stacks, each in
  a process of its own (spawned, on ROS domain ``domain_id + k``), and returns the results in
  the jobs' order.  Every iteration resets the sim to the task's start with the same noise
  seed, so a job's result does not depend on the stack or the order it ran in.

The runner reads nothing of the plant's truth: the servo's sample time and torque limits are
the servo's (nominal) ones.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import threading
import time

import numpy as np


class Refused(RuntimeError):
    """A servo service answered success=false; ``what`` names the call."""

    def __init__(self, what, message):
        super().__init__(f'{what}: {message}')
        self.what, self.reason = what, message


class StackRunner:
    """The composed stack in this process on ROS domain ``domain_id``.

    ``args``: ROS arguments of the context (e.g. ``['--ros-args', '-p', 'sim:mode:=realtime']``);
    ``log_level`` adds ``--log-level``; ``coupling`` and ``with_recorder`` as in build_stack.
    ``nodes[0]`` is the sim (tests only; the studies use the servo's services), ``nodes[1]`` the
    servo's loop node, ``supervisor`` the servo supervisor."""

    def __init__(self, domain_id, args=None, coupling='direct', with_recorder=False,
                 log_level=None, client_name='stack_runner_client'):
        import rclpy
        from flexbot_control.servo_node import spin_supervisor
        from flexbot_control.stack import build_stack
        from flexbot_runtime.spinning import make_loop_executor, spin_until_shutdown
        domain_id = int(domain_id)
        if not 0 <= domain_id <= 232:
            raise ValueError(f'ROS domain id must be in 0..232, got {domain_id}')
        args = list(args or [])
        if log_level:
            if '--ros-args' not in args:
                args.append('--ros-args')
            args += ['--log-level', str(log_level)]
        self.domain_id = domain_id
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id, args=args or None)
        self.nodes, self.supervisor = [], None
        try:
            self.nodes, self.supervisor = build_stack(self.ctx, with_recorder=with_recorder,
                                                      coupling=coupling)
            self.sim = self.nodes[0]
            # direct coupling: a waitset executor (make_loop_executor; the EventsExecutor
            # dispatched sim/reset late there, issue 15)
            self._loop_exec = make_loop_executor(self.ctx,
                                                 per_sample_topics=coupling == 'topics')
            for n in self.nodes:
                self._loop_exec.add_node(n)
            self._sup_exec, _ = spin_supervisor(self.supervisor, self.ctx)
            self._spinner = threading.Thread(target=spin_until_shutdown,
                                             args=(self._loop_exec, self.ctx), daemon=True,
                                             name='stack-runner-loop')
            self._spinner.start()
            self.client = rclpy.create_node(client_name, context=self.ctx)
            self._client_exec = make_loop_executor(self.ctx, per_sample_topics=False)
            self._client_exec.add_node(self.client)
        except BaseException:
            self.ctx.try_shutdown()
            raise
        servo = self.nodes[1].core
        self.dt = float(servo.dt)
        self.torque_limit = np.asarray(servo.torque_limit, float).copy()
        self._clients = {}
        self._task = None

    # ---- calls -----------------------------------------------------------------------------
    def call(self, srv_type, name, request, timeout=60.0, wait=20.0):
        """Call service ``name`` and return its response; TimeoutError when the service is not
        there within ``wait`` s or does not answer within ``timeout`` s (the request is then
        dropped, so a late answer cannot be taken for the next one's)."""
        cli = self._clients.get(name)
        if cli is None:
            cli = self.client.create_client(srv_type, name)
            self._clients[name] = cli
        if not cli.wait_for_service(timeout_sec=wait):
            raise TimeoutError(f'{name} not available within {wait:g} s')
        future = cli.call_async(request)
        self._client_exec.spin_until_future_complete(future, timeout_sec=timeout)
        if not future.done():
            cli.remove_pending_request(future)
            raise TimeoutError(f'no answer from {name} within {timeout:g} s')
        return future.result()

    @staticmethod
    def _ok(reply, what):
        if not reply.success:
            raise Refused(what, reply.message)
        return reply

    @staticmethod
    def gain_msgs(gains, joints=None):
        """JointGains messages from a dict kp/kv/ki of 6-arrays (``joints``: indices, default
        all six)."""
        from flexbot_msgs.msg import JointGains
        joints = range(len(gains['kp'])) if joints is None else joints
        return [JointGains(name=f'joint_{i + 1}', kp=float(gains['kp'][i]),
                           kv=float(gains['kv'][i]), ki=float(gains['ki'][i])) for i in joints]

    def set_trajectory(self, task, timeout=60.0):
        from flexbot_msgs.srv import SetTrajectory
        r = self._ok(self.call(SetTrajectory, '/flexbot/servo/set_trajectory',
                               SetTrajectory.Request(task=task), timeout), 'set_trajectory')
        self._task = task
        return r

    def load(self, task, timeout=60.0):
        """set_trajectory(task) unless it is the task this runner loaded last."""
        if self._task != task:
            self.set_trajectory(task, timeout)

    def set_gains(self, gains, force=False, timeout=60.0):
        """``gains``: dict kp/kv/ki of 6-arrays or a list of JointGains."""
        from flexbot_msgs.srv import SetGains
        msgs = self.gain_msgs(gains) if isinstance(gains, dict) else list(gains)
        return self._ok(self.call(SetGains, '/flexbot/servo/set_gains',
                                  SetGains.Request(gains=msgs, force=bool(force)), timeout),
                        'set_gains' + (' (forced)' if force else ''))

    def set_mode(self, mode, tuned_gains=(), q_bandwidth=0.0, timeout=60.0):
        from flexbot_msgs.srv import SetMode
        return self._ok(self.call(SetMode, '/flexbot/servo/set_mode',
                                  SetMode.Request(mode=mode, tuned_gains=list(tuned_gains),
                                                  q_bandwidth=float(q_bandwidth)), timeout),
                        f'set_mode {mode}')

    def run_iteration(self, return_signals=True, timeout=300.0):
        """The RunIteration response (not checked: an aborted iteration is a result too)."""
        from flexbot_msgs.srv import RunIteration
        return self.call(RunIteration, '/flexbot/servo/run_iteration',
                         RunIteration.Request(return_signals=bool(return_signals)), timeout)

    def iterate(self, task, gains, mode='pid', joint=None, tuned=None, q_bandwidth=20.0,
                return_signals=True, timeout=300.0):
        """One iteration of ``task`` (loaded once per runner) with the servo in pid mode first:

        * ``mode='pid'``: ``gains`` (dict of 6-arrays) forced (set_gains force=true, no
          stability check);
        * ``mode='dob'``: ``gains`` set as C (checked), then DOB mode with C_t = ``tuned``
          (kp, kv, ki) on ``joint`` (index) and Q at ``q_bandwidth`` Hz.

        Returns the RunIteration response; :class:`Refused` when the servo refuses a step."""
        from flexbot_msgs.msg import JointGains
        self.load(task)
        self.set_mode('pid')
        if mode == 'pid':
            self.set_gains(gains, force=True)
        elif mode == 'dob':
            self.set_gains(gains)
            kp, kv, ki = (float(x) for x in tuned)
            self.set_mode('dob', [JointGains(name=f'joint_{joint + 1}', kp=kp, kv=kv, ki=ki)],
                          q_bandwidth)
        else:
            raise ValueError(f"mode must be 'pid' or 'dob', got {mode!r}")
        return self.run_iteration(return_signals, timeout)

    # ---- teardown --------------------------------------------------------------------------
    def close(self):
        try:
            self._sup_exec.shutdown(timeout_sec=2.0)
        except Exception:  # noqa: BLE001 - shutting down
            pass
        self.ctx.try_shutdown()
        self._spinner.join(5.0)
        for n in self.nodes + [self.supervisor, self.client]:
            try:
                n.destroy_node()
            except Exception:  # noqa: BLE001 - shutting down
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ---- independent jobs on parallel stacks -----------------------------------------------------
def base_domain_id():
    """The first domain of :func:`run_jobs`' stacks when none is given: ROS_DOMAIN_ID if set,
    else spread by pid over 10..89 like the tests' harness."""
    env = os.environ.get('ROS_DOMAIN_ID')
    if env and env.isdigit():
        return int(env)
    return 10 + (os.getpid() * 7) % 80


def foreign_domains(base, n):
    """{domain: [FlexBot nodes / services]} of the domains ``base .. base + n - 1`` on which
    any lives now (flexbot_runtime.orphans.flexbot_nodes_on: ~4 s when they are clean).  A
    caller of :func:`run_jobs` asks once before its study: a stack left on one of them (a
    killed run's) would answer the jobs' service calls beside the job's own stack."""
    from flexbot_runtime.orphans import flexbot_nodes_on
    return flexbot_nodes_on(list(range(int(base), int(base) + int(n))))


def _worker(domain_id, stack_kwargs, fn, jobs, out, parent_pid=None):
    """A process: one stack, ``fn(runner, job)`` for the jobs (index, job) in order, each
    result (index, True, value) or (index, False, message) onto the queue ``out``; a job that
    times out leaves the stack for dead (the rest of its jobs fail with that reason).  It gets
    SIGTERM when ``parent_pid`` dies (SIGKILL included), so no stack outlives run_jobs' caller."""
    if parent_pid is not None:
        from flexbot_runtime.orphans import tie_to_parent
        tie_to_parent(parent_pid)
    runner = None
    try:
        runner = StackRunner(domain_id, **stack_kwargs)
        dead = None
        for idx, job in jobs:
            if dead is not None:
                out.put((idx, False, dead))
                continue
            try:
                out.put((idx, True, fn(runner, job)))
            except Exception as exc:  # noqa: BLE001 - reported per job, the others go on
                out.put((idx, False, f'{type(exc).__name__}: {exc}'))
                if isinstance(exc, TimeoutError):
                    dead = f'stack stopped answering: {exc}'
    except Exception as exc:  # noqa: BLE001 - the stack itself failed: every job fails
        for idx, _ in jobs:
            out.put((idx, False, f'stack: {type(exc).__name__}: {exc}'))
    finally:
        if runner is not None:
            runner.close()
        out.put(None)


def run_jobs(fn, jobs, workers=2, domain_id=None, stack_kwargs=None, progress=None,
             timeout=600.0):
    """``fn(runner, job)`` for every job on ``workers`` stacks (processes spawned, each with a
    :class:`StackRunner` on ROS domain ``domain_id + k``; default :func:`base_domain_id`).
    ``fn`` must be a module-level function and jobs and results picklable.  Jobs are dealt
    round-robin.  Returns, in the jobs' order, (True, result) or (False, error message);
    ``progress(index, ok, value)`` is called as results arrive.  ``timeout``: seconds without
    any result before the rest is given up."""
    jobs = list(jobs)
    if not jobs:
        return []
    workers = max(1, min(int(workers), len(jobs)))
    base = base_domain_id() if domain_id is None else int(domain_id)
    if base < 0 or base + workers - 1 > 232:
        raise ValueError(f'domains {base}..{base + workers - 1} outside 0..232')
    ctx = mp.get_context('spawn')
    out = ctx.Queue()
    chunks = [[(i, j) for i, j in enumerate(jobs) if i % workers == w] for w in range(workers)]
    procs = [ctx.Process(target=_worker, args=(base + w, dict(stack_kwargs or {}), fn, ch, out,
                                               os.getpid()),
                         daemon=True) for w, ch in enumerate(chunks)]
    for p in procs:
        p.start()
    results = [None] * len(jobs)
    done = 0
    try:
        while done < len(procs):
            item = out.get(timeout=timeout)
            if item is None:
                done += 1
                continue
            idx, ok, value = item
            results[idx] = (ok, value)
            if progress:
                progress(idx, ok, value)
    finally:
        for p in procs:
            p.join(timeout=30.0)
            if p.is_alive():
                p.terminate()
    return [r if r is not None else (False, 'no result') for r in results]
