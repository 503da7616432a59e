"""`ros2 run flexbot_tuning tuner`: the ESC tuner (ch. 3) as a thin node (DESIGN.md secs 2-3).

* action ``/flexbot/tuning/tune`` (flexbot_msgs/action/Tune): one ESC run of
  :class:`flexbot_tuning.tuning_run.EscTuning`, feedback once per task iteration, the whole
  history and the plot paths in the result; cancel stops after the current iteration and leaves
  the best gains that ran ok; a second goal while one runs is rejected.
* service ``/flexbot/tuning/initial_gains`` (InitialGains): sec 3.6 on the nominal model.
* service ``/flexbot/tuning/check_dob`` (CheckDob): conditions 4.6-4.8 by
  :func:`flexbot_tuning.dob_analysis.analyze_dob` on the nominal joint (see
  :meth:`TunerNode.on_check_dob`, the DOB engineer's hook).

The node drives the servo only through its services (``servo/get_gains``, ``set_gains`` with
its stability check, ``set_trajectory``, ``set_mode``, ``run_iteration``), with the client of
:class:`ServoClient`: quick requests are idempotent and sent again every ``retry_every``
seconds until ``call_timeout`` (a request sent before a restarted servo is discovered is
lost); ``run_iteration`` is sent once and waited for up to ``iteration_timeout``, and reported
lost when the servo disappears and comes back meanwhile (the run then re-sends its task, mode
and gains and runs the iteration again).  The action runs on a MultiThreadedExecutor in a
ReentrantCallbackGroup; its execute callback is a plain function that waits on the service
futures, which the executor's other threads complete.
"""
from __future__ import annotations

import math
import os
import sys
import threading
import time

import numpy as np
import rclpy
from flexbot_msgs.action import Tune
from flexbot_msgs.msg import JointGains
from flexbot_msgs.srv import (CheckDob, GetGains, InitialGains, RunIteration, SetGains, SetMode,
                              SetTrajectory)
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node

from flexbot_runtime.params import describe
from flexbot_runtime.spinning import run_supervision_node

from flexbot_tuning.esc import DEFAULT_WINDOW
from flexbot_tuning.tuning_run import (JOINT_NAMES, REFUSED, EscTuning, IterationData,
                                       ServoError, TuneError, gains_dict, make_config)

SIGNAL_FIELDS = ('motor_position_ref', 'motor_velocity_ref', 'motor_position',
                 'motor_velocity', 'load_position_ref', 'load_position')


_desc = describe          # flexbot_runtime.params: a descriptor, with a range when given


def gains_msgs(gains: dict):
    return [JointGains(name=j, kp=float(g[0]), kv=float(g[1]), ki=float(g[2]))
            for j, g in gains.items()]


# ------------------------------------------------------------------------- the servo client
class ServoClient:
    """:class:`flexbot_tuning.tuning_run.ServoPort` over the servo's services.

    Waits on futures with threading events: call it from a callback of a multi-threaded
    executor (or any thread other than the one spinning ``node``).  ServoError when the servo
    does not answer within the timeouts."""

    def __init__(self, node: Node, group, call_timeout=10.0, retry_every=2.0,
                 iteration_timeout=120.0, servo_wait=15.0, prefix='/flexbot/servo'):
        self.node = node
        self.call_timeout = float(call_timeout)
        self.retry_every = float(retry_every)
        self.iteration_timeout = float(iteration_timeout)
        self.servo_wait = float(servo_wait)
        mk = node.create_client
        self.c_get = mk(GetGains, f'{prefix}/get_gains', callback_group=group)
        self.c_set = mk(SetGains, f'{prefix}/set_gains', callback_group=group)
        self.c_traj = mk(SetTrajectory, f'{prefix}/set_trajectory', callback_group=group)
        self.c_mode = mk(SetMode, f'{prefix}/set_mode', callback_group=group)
        self.c_run = mk(RunIteration, f'{prefix}/run_iteration', callback_group=group)
        self.round_trips = 0.0            # seconds spent in quick calls (for the benchmark)

    @staticmethod
    def _wait(future, timeout):
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        return done.wait(max(timeout, 0.0))

    def _available(self, client, deadline):
        while not client.service_is_ready():
            if time.monotonic() >= deadline or not self.node.context.ok():
                return False
            time.sleep(0.05)
        return True

    def call(self, client, request, timeout=None):
        """An idempotent request: sent again every ``retry_every`` s until answered."""
        t0 = time.perf_counter()
        timeout = self.call_timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        try:
            while True:
                if not self._available(client, deadline):
                    raise ServoError(f'{client.srv_name} is not available (waited {timeout:g} s:'
                                     ' is the servo running?)')
                future = client.call_async(request)
                if self._wait(future, min(self.retry_every, deadline - time.monotonic())):
                    return future.result()
                client.remove_pending_request(future)
                if time.monotonic() >= deadline:
                    raise ServoError(f'no answer from {client.srv_name} within {timeout:g} s')
        finally:
            self.round_trips += time.perf_counter() - t0

    # the ServoPort
    def get_gains(self, timeout=None):
        r = self.call(self.c_get, GetGains.Request(), timeout)
        if not r.success:
            raise ServoError(f'servo/get_gains failed: {r.message}')
        mode = (r.message.split() or ['pid'])[0]
        return {g.name: (g.kp, g.kv, g.ki) for g in r.gains}, mode

    def set_gains(self, gains):
        r = self.call(self.c_set, SetGains.Request(gains=gains_msgs(gains)))
        return bool(r.success), r.message

    def set_trajectory(self, task):
        r = self.call(self.c_traj, SetTrajectory.Request(task=task))
        return bool(r.success), r.message

    def set_mode(self, mode):
        r = self.call(self.c_mode, SetMode.Request(mode=mode))
        return bool(r.success), r.message

    def run_with_gains(self, gains, return_signals=False):
        """set_gains and run_iteration in one request (RunIteration's gains field): status
        'refused' and nothing run when the servo refuses the gains."""
        return self.run_iteration(return_signals, gains)

    def run_iteration(self, return_signals=False, gains=None):
        """One iteration (with ``gains``, {joint: (kp, kv, ki)}, set first as set_gains
        does); a servo busy with another iteration (seen once in ~10 test runs: a
        run_iteration request taken a second time after it was answered, so our next one
        found the servo running) is asked again every 0.5 s until iteration_timeout."""
        end = time.monotonic() + self.iteration_timeout
        while True:
            data = self._run_once(return_signals, gains)
            if not (data.not_run and 'already running' in data.message):
                return data
            if time.monotonic() > end:
                raise ServoError(f'the servo stayed busy with another iteration for '
                                 f'{self.iteration_timeout:g} s')
            self.node.get_logger().warn(f'servo/run_iteration: {data.message}; asking again')
            time.sleep(0.5)

    def _run_once(self, return_signals, gains=None):
        client = self.c_run
        deadline = time.monotonic() + self.servo_wait
        if not self._available(client, deadline):
            raise ServoError(f'{client.srv_name} is not available (waited {self.servo_wait:g} s)')
        request = RunIteration.Request(return_signals=bool(return_signals))
        if gains:
            request.gains = gains_msgs(gains)
        future = client.call_async(request)
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        end = time.monotonic() + self.iteration_timeout
        gone_since = None
        while not done.wait(0.25):
            now = time.monotonic()
            if now > end or not self.node.context.ok():
                client.remove_pending_request(future)
                raise ServoError(f'servo/run_iteration gave no answer within '
                                 f'{self.iteration_timeout:g} s (iteration_timeout)')
            if not client.service_is_ready():
                gone_since = gone_since or now
                if now - gone_since > self.servo_wait:
                    client.remove_pending_request(future)
                    raise ServoError(f'the servo went away during an iteration and did not '
                                     f'come back within {self.servo_wait:g} s')
            elif gone_since is not None:        # it came back: our request died with it
                client.remove_pending_request(future)
                return IterationData('lost', 'the servo restarted during the iteration',
                                     lost=True)
        r = future.result()
        res = r.result
        if not r.success and res.status == REFUSED:          # the gains: nothing was run
            return IterationData(REFUSED, r.message)
        if not r.success and not res.status:
            return IterationData('', r.message, not_run=True)
        signals = None
        if return_signals and len(r.signals.time):
            n = len(r.signals.time)
            signals = {k: np.asarray(getattr(r.signals, k), dtype=float).reshape(n, -1)
                       for k in SIGNAL_FIELDS}
        return IterationData(res.status, res.message, int(res.iteration),
                             tuple(res.joint_names), tuple(res.joint_cost),
                             tuple(res.load_joint_cost), float(res.w1), float(res.w2),
                             float(res.sample_time or 5e-4), signals)


# ------------------------------------------------------------------------------- the node
class TunerNode(Node):
    """Node ``tuner``: the Tune action and the two quick services."""

    def __init__(self, **kwargs):
        super().__init__('tuner', **kwargs)
        dp = self.declare_parameter
        dp('output_dir', 'out/tuning', _desc('directory the plots of each run are written to '
                                             '(created; empty = no plots)'))
        dp('call_timeout', 10.0, _desc('limit on a quick servo request (get/set_gains, '
                                       'set_trajectory, set_mode), re-sends included [s]',
                                       0.1, 3600.0))
        dp('retry_every', 2.0, _desc('re-send an unanswered idempotent servo request after '
                                     'this long [s] (requests before discovery are lost)',
                                     0.05, 3600.0))
        dp('iteration_timeout', 120.0, _desc('limit on one servo/run_iteration (wall) [s]',
                                             1.0, 86400.0))
        dp('servo_wait', 15.0, _desc('how long the servo may be away (restart) before the run '
                                     'stops with an error [s]', 0.0, 3600.0))
        dp('params_file', '', _desc('the robot model the barrier and sec 3.6 use; empty = the '
                                    'nominal model (flexbot_description)', read_only=True))
        dp('model_posture', 'home', _desc('posture (parameter file name) of the two-mass '
                                          'models of the barrier (the built-in tasks start '
                                          'there)'))
        dp('barrier_points', 600, _desc('grid points of the eq 3.13 search (refined by a '
                                        'bounded scalar search around each peak)', 20, 100000))
        dp('sample_time', 5e-4, _desc('the servo\'s sample time for the sampled checks [s]',
                                      1e-5, 0.1, read_only=True))
        dp('window', DEFAULT_WINDOW, _desc('N of eq 3.8: iterations in the gradient '
                                           'estimate\'s window (a goal needs N + 2 '
                                           'iterations)', 2, 1000))
        dp('max_relative_step', 0.1, _desc('largest relative change of a gain in one ESC '
                                           'update (check [2] of the step-size tree; 0 = off)',
                                           0.0, 1.0))
        dp('outlier_ratio', 5.0, _desc('an ok iteration costing more than this times J(x_1) '
                                       'is treated as not ok', 1.0, 1e6))
        dp('scaling', 'adaptive', _desc('D_k of eq 3.2: adaptive (amplitude units with a factor '
                                        'that grows while the descent is consistent, '
                                        'flexbot_tuning.esc.AdaptiveScale), amplitude or '
                                        'relative'))
        dp('perturbation_margin', False, _desc('ESC steps keep the perturbation box (centre '
                                               '+- a x_1) inside the barrier domain and the '
                                               'sampled check (pid mode; '
                                               'flexbot_tuning.stepsize.StepSizeRule margin)'))
        dp('inner_bandwidth', 50.0, _desc('default velocity-loop bandwidth of '
                                          'tuning/initial_gains [rad/s]', 0.1, 1e4))
        dp('outer_bandwidth', 10.0, _desc('default position-loop bandwidth of '
                                          'tuning/initial_gains [rad/s]', 0.1, 1e4))
        from flexbot_description.params import load_robot_params
        path = str(self.get_parameter('params_file').value) or None
        self.robot = load_robot_params(path)
        self._models = {}
        from flexbot_tuning.esc import SCALINGS
        if self.get_parameter('scaling').value not in SCALINGS:        # a bad start: exit 2
            raise ValueError(f'scaling must be one of {list(SCALINGS)}, not '
                             f'{self.get_parameter("scaling").value!r}')
        try:
            self.robot.posture(str(self.get_parameter('model_posture').value))
        except (KeyError, ValueError) as exc:
            raise ValueError(f'model_posture: {exc}') from None
        self.group = ReentrantCallbackGroup()
        gp = self.get_parameter
        self.servo = ServoClient(self, self.group, gp('call_timeout').value,
                                 gp('retry_every').value, gp('iteration_timeout').value,
                                 gp('servo_wait').value)
        self._active = threading.Lock()
        self._action = ActionServer(self, Tune, '/flexbot/tuning/tune',
                                    execute_callback=self.execute, goal_callback=self.on_goal,
                                    cancel_callback=self.on_cancel, callback_group=self.group)
        self.create_service(InitialGains, '/flexbot/tuning/initial_gains',
                            self.on_initial_gains, callback_group=self.group)
        self.create_service(CheckDob, '/flexbot/tuning/check_dob', self.on_check_dob,
                            callback_group=self.group)
        self.last_timing = {}
        self.last_summary = None

    # -------------------------------------------------------------------- models
    def model(self, joint, posture=None):
        """Two-mass model of ``joint`` at ``posture`` (name or 6 angles), cached."""
        from flexbot_description.linearize import two_mass_parameters
        posture = posture if posture is not None else str(
            self.get_parameter('model_posture').value)
        key = (joint, posture if isinstance(posture, str) else tuple(np.round(posture, 9)))
        if key not in self._models:
            q = self.robot.posture(posture) if isinstance(posture, str) else np.asarray(posture)
            self._models[key] = two_mass_parameters(self.robot, joint, q)
        return self._models[key]

    # -------------------------------------------------------------------- the action
    def on_goal(self, goal):
        if not self._active.acquire(blocking=False):
            self.get_logger().warn('Tune goal rejected: a tuning run is already active')
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def on_cancel(self, _goal_handle):
        self.get_logger().info('cancel requested: stopping after the current iteration')
        return CancelResponse.ACCEPT

    def execute(self, goal_handle):
        try:
            return self._execute(goal_handle)
        finally:
            self._active.release()

    def _config(self, g):
        return make_config(list(g.joints), g.task, g.iterations, list(g.amplitudes),
                           list(g.frequencies), g.b, g.alpha_0, g.alpha_r, g.sigma_0, g.gamma,
                           g.w1, g.w2, g.cost_side, g.mode, g.apply_final,
                           [(x.name, x.kp, x.kv, x.ki) for x in g.initial_gains],
                           g.on_unstable, int(self.get_parameter('window').value))

    def _execute(self, goal_handle):
        log = self.get_logger()
        result = Tune.Result()
        try:
            cfg = self._config(goal_handle.request)
            run = EscTuning(cfg, self.servo, [self.model(j) for j in cfg.joints],
                            float(self.get_parameter('sample_time').value),
                            int(self.get_parameter('barrier_points').value),
                            max_relative_step=float(
                                self.get_parameter('max_relative_step').value) or None,
                            outlier_ratio=float(self.get_parameter('outlier_ratio').value),
                            scaling=str(self.get_parameter('scaling').value),
                            perturbation_margin=bool(
                                self.get_parameter('perturbation_margin').value))
            run.start()
        except (TuneError, ServoError, ValueError) as exc:
            result.success, result.message = False, f'goal refused, nothing changed: {exc}'
            log.error(result.message)
            goal_handle.abort()
            return result
        log.info(f'tuning {list(cfg.joints)} on {cfg.task} ({cfg.mode}, {cfg.cost_side} side),'
                 f' {cfg.iterations} iterations')
        cancelled, error = False, ''
        t_round0 = self.servo.round_trips
        t0 = time.perf_counter()
        try:
            while not run.done:
                if goal_handle.is_cancel_requested:
                    cancelled = True
                    break
                rep = run.step()
                goal_handle.publish_feedback(self._feedback(cfg, rep))
        except (TuneError, ServoError, ValueError) as exc:
            error = str(exc)
        wall = time.perf_counter() - t0
        s = run.finish(cancelled=cancelled, error=error)
        self.last_summary = s       # the whole history for in-process scripts (esc_dob.py)
        self._timing(s, wall, self.servo.round_trips - t_round0)
        result = self._result(s)
        try:
            result.plot_paths = self._plots(s)
        except Exception as exc:  # noqa: BLE001 - plots are a by-product; say why none
            result.message += f'; plots not written: {exc}'
        (log.info if s.success else log.warn)(result.message)
        if cancelled:
            goal_handle.canceled()
        elif error:
            goal_handle.abort()
        else:
            goal_handle.succeed()
        return result

    def _timing(self, s, wall, round_trips):
        servo = sum(r.servo_time for r in s.history)
        own = [r.tuner_time for r in s.history]
        self.last_timing = {'wall': wall, 'iterations': len(s.history), 'servo_time': servo,
                            'tuner_time_mean': float(np.mean(own)) if own else math.nan,
                            'tuner_time_max': float(np.max(own)) if own else math.nan,
                            'round_trips': round_trips, 'tuner_times': own,
                            'servo_times': [r.servo_time for r in s.history]}

    @staticmethod
    def _feedback(cfg, rep):
        fb = Tune.Feedback()
        fb.iteration = rep.index
        fb.gains = gains_msgs(gains_dict(cfg.joints, rep.gains))
        fb.cost, fb.performance_cost, fb.barrier = rep.cost, rep.performance, rep.barrier
        fb.step_size = rep.step_size
        fb.status = rep.status
        fb.refused_steps = rep.refused_steps
        return fb

    @staticmethod
    def _result(s):
        r = Tune.Result()
        r.success, r.message = bool(s.success), s.message
        r.initial_gains = gains_msgs(gains_dict(s.joints, s.initial))
        r.final_gains = gains_msgs(gains_dict(s.joints, s.final))
        r.best_gains = gains_msgs(gains_dict(s.joints, s.best))
        r.best_cost = float(s.best_cost)
        r.cost = [float(h.cost) for h in s.history]
        r.performance_cost = [float(h.performance) for h in s.history]
        r.barrier = [float(h.barrier) for h in s.history]
        r.status = [h.status for h in s.history]
        r.gains = [float(v) for h in s.history for v in h.gains]
        r.gain_joint_names = list(s.joints)
        r.refused_steps, r.non_ok_iterations = int(s.refused_steps), int(s.non_ok_iterations)
        return r

    def _plots(self, s):
        out = str(self.get_parameter('output_dir').value)
        if not out or not s.history:
            return []
        from flexbot_tuning.tuning_report import plot_cost, plot_gains
        stem = time.strftime('%Y%m%d-%H%M%S') + '_' + '_'.join(s.joints)
        h = s.history
        paths = [plot_cost(os.path.join(out, f'{stem}_cost.png'), [r.cost for r in h],
                           [r.performance for r in h], [r.barrier for r in h],
                           [r.status for r in h], title=f'ESC tuning of {", ".join(s.joints)}'),
                 plot_gains(os.path.join(out, f'{stem}_gains.png'), s.joints,
                            [r.gains for r in h], [r.centre for r in h])]
        return [os.path.abspath(p) for p in paths]

    # -------------------------------------------------------------------- services
    def on_initial_gains(self, request, response):
        """Sec 3.6 on the nominal two-mass joint (J = J_m + J_l/N^2, D = d_m of eq 3.17)."""
        from flexbot_tuning.initial_gains import initial_gains
        try:
            if request.joint not in JOINT_NAMES:
                raise ValueError(f'unknown joint {request.joint!r}; known: {list(JOINT_NAMES)}')
            method = request.method or 'standard'
            posture = list(request.posture) or 'identification'
            if not isinstance(posture, str) and len(posture) != 6:
                raise ValueError(f'posture must have 6 angles, got {len(posture)}')
            tm = self.model(request.joint, posture)
            wi = request.inner_bandwidth or float(self.get_parameter('inner_bandwidth').value)
            wo = request.outer_bandwidth or float(self.get_parameter('outer_bandwidth').value)
            r = initial_gains(tm, wi, wo, method=method,
                              dt=float(self.get_parameter('sample_time').value))
        except ValueError as exc:
            response.success, response.message = False, f'initial gains refused: {exc}'
            return response
        response.success = True
        response.gains = JointGains(name=request.joint, kp=r.Kp, kv=r.Kv, ki=r.Ki)
        response.inner_bandwidth_achieved = float(r.inner_bandwidth)
        response.outer_bandwidth_achieved = float(r.outer_bandwidth)
        response.stable = bool(r.stable_continuous and r.stable_sampled)
        response.reduced_inertia = float(tm.reduced_inertia)
        response.damping = float(tm.dm)
        response.model_source = 'nominal'
        response.message = (f'{method} gains for {request.joint} (inner {wi:g} rad/s, outer '
                            f'{wo:g} rad/s targets) on the nominal model: '
                            f'{"stable" if response.stable else "NOT stable"} on its two-mass '
                            'model (continuous and sampled)')
        return response

    def on_check_dob(self, request, response):
        """HOOK of the DOB study (its engineer owns the computation): the request -> reply of
        :func:`flexbot_tuning.dob_service.fill_response` (analyze_dob on the nominal joint at
        the identification posture).  C: baseline_gains unless all zero, then the servo's
        current gains (servo/get_gains, 2 s; in dob mode those are C_t, so give C then), else
        Table 3.1's initial gains, as the reply's message says."""
        from flexbot_tuning.dob_service import fill_response
        b = request.baseline_gains
        servo_gains = None
        if not any((b.kp, b.kv, b.ki)):
            try:
                servo_gains = self.servo.get_gains(timeout=2.0)[0]
            except ServoError:
                servo_gains = None
        return fill_response(request, response, servo_gains=servo_gains, params=self.robot,
                             dt=float(self.get_parameter('sample_time').value))


def main(args=None):
    return run_supervision_node(TunerNode, 'tuner', ('tuner ready: action /flexbot/tuning/tune, services '
                                '/flexbot/tuning/initial_gains, /flexbot/tuning/check_dob'), args=args)


if __name__ == '__main__':
    sys.exit(main())
