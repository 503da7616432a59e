"""`ros2 run flexbot_tuning shaper`: the input-shaping action /flexbot/shaping/shape (ch. 5).

A thin shell around :mod:`flexbot_tuning.shaping`: the goal becomes a :class:`~flexbot_tuning.
shaping.Goal`, the servo is driven only through its services (servo/set_trajectory with the
motor-reference and added-feedforward fields, servo/run_iteration with the signals,
servo/get_gains; sim/set_payload when the goal sets a payload), feedback goes out once per
iteration (ILC, identification, evaluation) and the result carries the numbers and the plots
(:mod:`flexbot_tuning.shaping_plots`).  Cancel stops after the current iteration and loads the
original task again.  One goal at a time (a second is rejected while one runs).
"""
import array
import gc
import os
import sys
import threading
import time

import numpy as np
import rclpy
from builtin_interfaces.msg import Duration
from flexbot_msgs.action import Shape
from flexbot_msgs.srv import GetGains, RunIteration, SetPayload, SetTrajectory
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu

from flexbot_runtime.codecs import ImuCodec
from flexbot_runtime.heap import trim
from flexbot_runtime.params import describe
from flexbot_runtime.rclpy_private import take_queued
from flexbot_runtime.spinning import run_supervision_node
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from flexbot_tuning.shaping import (JOINT_NAMES, LEAD_IN, LOAD_SOURCES, Cancelled, Goal, Run,
                                    ServoPort, ShapingError, shape)

ACTION = '/flexbot/shaping/shape'


def trajectory_msg(q, dq, ddq, dt):
    """A dense JointTrajectory (one point per servo sample, with velocities and accelerations).

    Each point's values go in as array('d') cut from one buffer per field: the type the
    message stores them in, taken as it is (no list of Python floats per point for the setter
    to check and convert value by value)."""
    msg = JointTrajectory(joint_names=list(JOINT_NAMES))
    step = int(round(dt * 1e9))
    bufs = [np.ascontiguousarray(x, dtype=float).tobytes() for x in (q, dq, ddq)]
    width = 8 * np.shape(q)[1]
    pts = []
    for k in range(len(q)):
        ns = k * step
        a, b = k * width, (k + 1) * width
        pts.append(JointTrajectoryPoint(
            positions=array.array('d', bufs[0][a:b]), velocities=array.array('d', bufs[1][a:b]),
            accelerations=array.array('d', bufs[2][a:b]),
            time_from_start=Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)))
    msg.points = pts
    return msg


def _flat(cols):
    """Columns (T,) each -> sample-major flat array('d') (the request's float64[] fields take
    it as it is: no Python float per value)."""
    return array.array('d', np.ascontiguousarray(np.stack(cols, axis=1), dtype=float).tobytes())


IMU_TOPIC = '/flexbot/imu'
#: a whole square (24,000 samples) fits: the queue is drained in batches, a busy executor loses
#: nothing (the sim in lockstep runs several times faster than real time)
IMU_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=32768,
                     reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def _ignore(_data):
    """The capture's subscription is never spun (see ImuCapture): no callback runs."""


class ImuCapture:
    """/flexbot/imu for the span of one iteration: raw messages held in the subscription's own
    queue (depth IMU_QOS) and drained in batches (``flexbot_runtime.rclpy_private.take_queued``)
    after the run, decoded and put on the iteration's sample grid by their stamps.

    The subscription lives on ``capture_node``, a node no executor spins: creating and
    destroying a subscription per run on the shaper node itself, while its multi-threaded
    executor was building a wait set from it, killed that executor's thread ("cannot use
    Destroyable because destruction was requested") and with it every later service reply."""

    def __init__(self, capture_node, wait=2.0):
        self.node = capture_node
        self.raw = []
        self.sub = capture_node.create_subscription(Imu, IMU_TOPIC, _ignore, IMU_QOS, raw=True)
        end = time.monotonic() + wait
        while self.sub.get_publisher_count() == 0 and time.monotonic() < end:
            time.sleep(0.01)
        self.matched = self.sub.get_publisher_count() > 0

    def drain(self):
        """Move what the subscription's queue holds into this capture (while the run goes:
        the queue's depth need not hold a whole run)."""
        self.raw.extend(d for d, _ in take_queued(self.sub, 100000))

    def samples(self, t0_ns, n, dt_ns, pre=0, wait=2.0):
        """(pre + n, 3) linear acceleration [m/s^2] of samples t0 + k dt, k = -pre ... n - 1
        (NaN where none came; the first ``pre`` at rest before the start), or None when no
        sample of the span came at all."""
        codec = ImuCodec('tool0')
        out = np.full((pre + n, 3), np.nan)
        end = time.monotonic() + wait
        seen = 0
        last = -1
        while True:
            self.raw.extend(d for d, _ in take_queued(self.sub, 100000))
            batch, self.raw = self.raw, []
            for data in batch:
                m = codec.decode(data)
                k = int(round((m.sec * 1_000_000_000 + m.nanosec - t0_ns) / dt_ns))
                if -pre <= k < n:
                    out[pre + k] = m.linear_acceleration
                    seen += 1
                last = max(last, k)
            if last >= n - 1 or time.monotonic() > end:
                break
            time.sleep(0.01)
        return out if seen else None

    def close(self):
        self.node.destroy_subscription(self.sub)


class ServicePort(ServoPort):
    """The servo through its services (blocking calls from the action's thread)."""

    def __init__(self, node, group, dt, timeout):
        self.node, self.dt, self.timeout = node, float(dt), float(timeout)
        self.group = group
        self.c_traj = node.create_client(SetTrajectory, '/flexbot/servo/set_trajectory',
                                         callback_group=group)
        self.c_run = node.create_client(RunIteration, '/flexbot/servo/run_iteration',
                                        callback_group=group)
        self.c_gains = node.create_client(GetGains, '/flexbot/servo/get_gains',
                                          callback_group=group)
        self.c_payload = node.create_client(SetPayload, '/flexbot/sim/set_payload',
                                            callback_group=group)

    def _capture_node(self):
        """The IMU capture's own node (made once, never spun: see ImuCapture)."""
        if getattr(self, '_cap_node', None) is None:
            self._cap_node = rclpy.create_node(f'{self.node.get_name()}_imu_capture',
                                               context=self.node.context)
        return self._cap_node

    def call(self, client, request, timeout=None, while_waiting=None, sent=None):
        """Call and wait; ``while_waiting()`` runs every 50 ms meanwhile (the IMU drain),
        ``sent()`` once the request is sent (rclpy has serialised it: the Python request is no
        longer needed)."""
        timeout = self.timeout if timeout is None else timeout
        if not client.wait_for_service(timeout_sec=min(timeout, 10.0)):
            raise ShapingError(f'{client.srv_name} is not available')
        future = client.call_async(request)
        if sent is not None:
            sent()
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        end = time.monotonic() + timeout
        while not done.wait(0.05 if while_waiting else timeout):
            if while_waiting:
                while_waiting()
            if time.monotonic() >= end:
                client.remove_pending_request(future)
                raise ShapingError(f'{client.srv_name} did not answer within {timeout:g} s')
        return future.result()

    def load(self, what):
        req = SetTrajectory.Request()
        if what.task:
            req.task = what.task
        else:
            req.trajectory = trajectory_msg(what.q, what.dq, what.ddq, self.dt)
        if what.motor_reference:
            js = sorted(what.motor_reference)
            req.motor_reference_joints = [JOINT_NAMES[j] for j in js]
            for i, field in enumerate(('motor_reference', 'motor_reference_velocity',
                                       'motor_reference_acceleration')):
                setattr(req, field, _flat([what.motor_reference[j][i] for j in js]))
        if what.feedforward:
            js = sorted(what.feedforward)
            req.feedforward_joints = [JOINT_NAMES[j] for j in js]
            req.feedforward_torque = _flat([what.feedforward[j] for j in js])
        # the request's points go as soon as it is sent, before the servo (in this process when
        # composed) builds its task from its own copy: the task's objects then do not land in
        # Python's arenas among the points and keep them (measured, square rows in one process:
        # 93 -> 78-80 arenas of 1 MB, RSS 13-14 MB lower)
        r = self.call(self.c_traj, req, sent=lambda: setattr(req, 'trajectory', JointTrajectory()))
        del req
        trim()      # the request's points (24,201 on the square; with the servo in this process
        #             its copy too): their small blocks' pages back to the system
        if not r.success:
            raise ShapingError(f'servo refused {what.label or what.task}: {r.message}')
        return r.samples

    def run(self):
        cap = ImuCapture(self._capture_node()) if self.record_imu else None
        try:
            r = self.call(self.c_run, RunIteration.Request(return_signals=True),
                          timeout=self.timeout + 60.0,
                          while_waiting=cap.drain if cap is not None else None)
            s = r.signals
            n = len(s.time)
            imu = pre = None
            if cap is not None and cap.matched and n:
                t0 = r.result.start_time
                k0 = int(round(LEAD_IN / self.dt))
                full = cap.samples(t0.sec * 1_000_000_000 + t0.nanosec, n,
                                   int(round(self.dt * 1e9)), pre=k0)
                if full is not None:
                    pre, imu = full[:k0], full[k0:]
        finally:
            if cap is not None:
                cap.close()

        def a(x):
            return np.asarray(x, dtype=float).reshape(n, 6) if n else np.zeros((0, 6))
        run = Run(r.result.status, r.message, self.dt, a(s.motor_position_ref),
                  a(s.motor_position), a(s.load_position_ref), a(s.load_position),
                  a(s.feedforward), imu, pre)
        # the iteration's messages (this response, its C and serialised copies) are freed by
        # now: their small blocks' pages back to the system (flexbot_runtime.heap.trim: the
        # square left ~66 MB free in glibc's arenas otherwise)
        del r, s
        trim()
        return run

    def gains(self):
        r = self.call(self.c_gains, GetGains.Request())
        g = {k: np.zeros(6) for k in ('kp', 'kv', 'ki')}
        for item in r.gains:
            j = JOINT_NAMES.index(item.name)
            for k in g:
                g[k][j] = getattr(item, k)
        return g

    def set_payload(self, mass):
        r = self.call(self.c_payload, SetPayload.Request(mass=float(mass)))
        if not r.success:
            raise ShapingError(f'payload refused: {r.message}')


class ShaperNode(Node):
    def __init__(self, **kwargs):
        super().__init__('shaper', **kwargs)
        d = ParameterDescriptor
        self.declare_parameter('rate', 2000.0, describe('servo sample rate [Hz]', 10.0, 20000.0,
                                                        read_only=True))
        self.declare_parameter('params_file', '', d(
            description='nominal robot model (J_l per posture, gear ratios, limits); empty = '
            'flexbot_description config/m16ib20_nominal.yaml', read_only=True))
        self.declare_parameter('service_timeout', 30.0, describe(
            'wall-clock limit of one servo service call [s] (run_iteration: this + 60 s)',
            0.1, 3600.0))
        self.declare_parameter('plot_dir', '', d(
            description='directory for the plots of each goal (empty = no plots)'))
        self.declare_parameter('step_load_source', 'imu', d(
            description="where the identification step's k_j, d_j come from: 'imu' (the "
            "tool IMU, /flexbot/imu, as sec 5.4 measured the robot) or 'load_position' "
            "(/flexbot/load/joint_states: a real robot's load-side encoder; in the simulator "
            "its ground truth, for sim studies only)", read_only=True))
        self.step_source = self.get_parameter('step_load_source').value
        if self.step_source not in LOAD_SOURCES:
            raise ValueError(f'step_load_source must be one of {list(LOAD_SOURCES)}, not '
                             f'{self.step_source!r}')
        from flexbot_description.model import build_model
        from flexbot_description.params import load_robot_params
        self.params = load_robot_params(self.get_parameter('params_file').value or None)
        self.model = build_model(self.params)
        self.dt = 1.0 / float(self.get_parameter('rate').value)
        self.group = ReentrantCallbackGroup()
        self.port = ServicePort(self, self.group, self.dt,
                                self.get_parameter('service_timeout').value)
        self._busy = threading.Lock()
        self.server = ActionServer(self, Shape, ACTION, execute_callback=self.execute,
                                   goal_callback=self.on_goal, cancel_callback=self.on_cancel,
                                   callback_group=self.group)
        self.get_logger().info(f'shaper ready: {ACTION}')

    def on_goal(self, goal):
        if self._busy.locked():
            self.get_logger().warn('goal rejected: a shaping goal is running')
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def on_cancel(self, handle):
        return CancelResponse.ACCEPT

    def execute(self, handle):
        with self._busy:
            return self._execute(handle)

    def _execute(self, handle):
        g = handle.request
        result = Shape.Result()
        t_wall = time.monotonic()
        model = self.model

        def feedback(fb):
            msg = Shape.Feedback(phase=fb.phase, iteration=int(fb.iteration),
                                 motor_error_norm=float(fb.motor_error_norm),
                                 load_error_norm=float(fb.load_error_norm), message=fb.message)
            handle.publish_feedback(msg)
        try:
            goal = Goal(list(g.joints), task=g.task, k_j=list(g.k_j), d_j=list(g.d_j),
                        ilc_iterations=int(g.ilc_iterations), method=g.method or 'modification',
                        learn_feedforward=bool(g.learn_feedforward), apply=bool(g.apply),
                        start_positions=list(g.start_positions) or None,
                        load_source=self.step_source)
            if g.posture and goal.start_positions is None:
                try:
                    goal.start_positions = list(self.params.posture(g.posture))
                except (KeyError, ValueError) as exc:
                    raise ShapingError(f'unknown posture {g.posture!r}: {exc}') from exc
            if not g.task:
                if not g.trajectory.points:
                    raise ShapingError('give a task or a trajectory')
                from flexbot_control.trajectory import from_joint_trajectory_msg
                p = self.params
                try:
                    tr = from_joint_trajectory_msg(g.trajectory, self.dt,
                                                   position_lower=p.position_lower,
                                                   position_upper=p.position_upper,
                                                   velocity_limit=p.velocity_limit)
                except ValueError as exc:
                    raise ShapingError(f'trajectory refused: {exc}') from exc
                goal.q, goal.dq, goal.ddq = tr.q, tr.dq, tr.ddq
            if g.payload_mass >= 0:
                if not g.payload_mass <= 20.0:
                    raise ShapingError(f'payload_mass must be 0 ... 20 kg (or negative to '
                                       f'leave it), got {g.payload_mass}')
                from flexbot_description.model import build_model
                self.port.set_payload(g.payload_mass)
                model = build_model(self.params, payload_mass=float(g.payload_mass))
            out = shape(self.port, self.params, model, goal, feedback,
                        cancelled=lambda: handle.is_cancel_requested)
        except Cancelled:
            handle.canceled()
            result.success = False
            result.message = 'cancelled after the current iteration; the original task is ' \
                             'loaded again'
            self.get_logger().info(result.message)
            return result
        except ShapingError as exc:
            handle.abort()
            result.success, result.message = False, str(exc)
            self.get_logger().warn(f'shaping failed: {exc}')
            return result
        except Exception as exc:  # noqa: BLE001 - report, stay alive
            handle.abort()
            result.success, result.message = False, f'shaping failed: {type(exc).__name__}: {exc}'
            self.get_logger().error(result.message)
            return result
        result.success = True
        result.k_j = [float(x) for x in out.kj]
        result.d_j = [float(x) for x in out.dj]
        result.load_error_before = out.load_error_before.tolist()
        result.load_error_after = out.load_error_after.tolist()
        # what the tool IMU shows (above shaping.IMU_F_CUT; NaN when no IMU sample came)
        result.imu_error_before = [float(x) for x in out.imu_error_before]
        result.imu_error_after = [float(x) for x in out.imu_error_after]
        result.reduction = out.reduction.tolist()
        result.worst_window_start, result.worst_window_end, result.worst_window_change = \
            (float(x) for x in out.worst_window)
        result.window_start = [float(w[0]) for w in out.windows]
        result.window_end = [float(w[1]) for w in out.windows]
        result.window_change = [float(w[4]) for w in out.windows]
        result.added_delay = float(out.added_delay)
        result.ilc_error_norms = [float(x) for x in out.ilc_norms]
        plot_dir = g.plot_dir or self.get_parameter('plot_dir').value
        if plot_dir:
            try:
                from flexbot_tuning.shaping_plots import write_plots
                result.plot_paths = write_plots(out, os.path.expanduser(plot_dir), model)
            except Exception as exc:  # noqa: BLE001 - plots are extra
                self.get_logger().warn(f'plots not written: {exc}')
            # the closed figures are reference cycles holding their lines' arrays and Agg
            # buffers (+25-33 MB after a square goal) until the collector's next full pass
            gc.collect()
            trim()
        result.message = out.message + (' (applied)' if goal.apply else '') + \
            f'; {time.monotonic() - t_wall:.1f} s wall'
        handle.succeed()
        self.get_logger().info(result.message)
        return result


def main(args=None):
    return run_supervision_node(ShaperNode, 'shaper', None, args=args)


if __name__ == '__main__':
    sys.exit(main())
