"""`ros2 run flexbot_control servo`: the servo (DESIGN.md sections 1-3) as two thin nodes.

* ``servo`` (the loop, like a ros2_control hardware loop): answers every
  /flexbot/motor/encoders sample with a /flexbot/motor/command carrying the sample's stamp;
  the torque comes from :class:`flexbot_control.servo_core.ServoCore`. Nothing else runs on its
  executor, and it reads and writes the per-sample messages as fixed-layout CDR bytes.
* ``servo_supervisor`` (supervision around the loop, its own executor thread): the services
  servo/set_gains, get_gains, set_trajectory, set_mode, run_iteration, the status topic and the
  per-iteration result topic. A run_iteration request blocks only this thread while the loop
  runs the task sample by sample.

In the ``servo`` process the loop node is on an rclpy Context of its own, i.e. a DDS participant
of its own (:func:`main`): Fast DDS's shared-memory transport sends everything a participant
writes through one 512 KB segment, and a multi-MB reply (run_iteration's signals, 2.2 MB for
the 2.5 s arc) overflows it; Fast DDS then reclaims the oldest buffers no reader has started on,
and on a busy machine that was now and then the command of the sample the sim waited for. It
came 1.0-1.9 s late (a reliable writer resends once a heartbeat, every 3 s by default, lets the
reader ask): the sim's lockstep timeout braked the robot, and a next iteration starting within
that second aborted as unstable (README, flexbot_control `servo`).
"""
import array
import math
import sys
import threading
import time

import numpy as np
import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from flexbot_msgs.msg import IterationResult, IterationSignals, JointGains, MotorCommand, ServoStatus
from flexbot_msgs.srv import GetGains, Reset, RunIteration, SetGains, SetMode, SetTrajectory
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node

from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool

from flexbot_control.cascade import validate_gains
from flexbot_control.servo_core import (GAIN_PRESETS, JOINT_NAMES, AddedFeedforward,
                                        MotorReference, ServoCore)
from flexbot_control.tasks import make_task
from flexbot_control.trajectory import from_dense, from_joint_trajectory_msg
from flexbot_description.model import build_model
from flexbot_description.params import load_robot_params
from flexbot_runtime.codecs import CodecError, JointStateCodec, MotorCommandCodec
from flexbot_runtime.params import describe
from flexbot_runtime.qos import ENCODER_QOS, STREAM_QOS
from flexbot_runtime.sample_publisher import SamplePublisher
from flexbot_runtime.spinning import (apply_cpu_affinity_parameter, make_loop_executor,  # noqa: F401
                                  quiet_at_shutdown, spin_until_shutdown, start_or_exit_code)


_desc = describe          # flexbot_runtime.params: a descriptor, with a range when given


class ServoLoop(Node):
    """The per-sample loop. Owns the ServoCore; `lock` guards it against the supervisor.

    ``subscribe_samples=False`` (the composed stack's in-process coupling): no subscriptions to
    the encoders and the ground truth; the simulator hands each sample to :meth:`answer`
    (see flexbot_sim.sim_node.SimNode.attach_controller). The command is published either way."""

    def __init__(self, subscribe_samples=True, **kwargs):
        super().__init__('servo', **kwargs)
        dp = self.declare_parameter
        dp('rate', 2000.0, _desc('servo sample rate [Hz] (the simulator\'s rate)', 10.0, 20000.0,
                                 read_only=True))
        dp('params_file', '', _desc('the robot model the servo knows (gear ratios, inertias, '
                                    'stiffness, limits); empty = the nominal model, '
                                    'flexbot_description config/m16ib20_nominal.yaml',
                                    read_only=True))
        dp('gains_preset', 'table_3_1_initial', _desc(
            'initial gains: table_3_1_initial or table_3_1_final (Table 3.1)', read_only=True))
        dp('kp', [0.0], _desc('initial Kp [1/s] per joint (6 values override the preset)',
                              read_only=True))
        dp('kv', [0.0], _desc('initial Kv [N m s/rad] per joint (6 values override)',
                              read_only=True))
        dp('ki', [0.0], _desc('initial Ki [N m/rad] per joint (6 values override)',
                              read_only=True))
        dp('w1', 1.0, _desc('weight W1 of the position error in the cost of eq. 3.27', 0.0, 1e6))
        dp('w2', 0.3, _desc('weight W2 of the velocity error in the cost of eq. 3.27', 0.0, 1e6))
        dp('abort_error', 0.2, _desc('abort an iteration as unstable when a load-side error '
                                     '(motor error / N) exceeds this [rad]', 1e-6, 100.0,
                                     read_only=True))
        dp('abort_saturation_time', 0.25, _desc('abort as unstable when a torque stays saturated '
                                                'this long [s]', 1e-3, 3600.0, read_only=True))
        dp('chatter_level', 0.01, _desc(
            'abort as unstable when the feedback torque (u - u_ff) of a joint chatters: the RMS '
            'of its first difference over 10 ms blocks above this fraction of the torque limit '
            'for 0.1 s (flexbot_control.chatter); 0 = not watched', 0.0, 1.0,
            read_only=True))
        dp('deflection_compensation', False, _desc(
            'motor reference F1 = N (q_ref + tau_l,ref / k_nominal) instead of N q_ref (eq 5.7): '
            'the reducer spring then holds the load on the reference instead of letting it sag '
            'by tau_l/k; applies to the trajectories loaded after a change'))
        dp('cpu_affinity', [-1], _desc('CPUs to pin this process to (all its threads), e.g. '
                                       '[1]; [-1] or [] = no pinning (see '
                                       'flexbot_runtime.spinning.set_cpu_affinity)', read_only=True))
        gp = self.get_parameter
        self.cpus = apply_cpu_affinity_parameter(self)
        self.rate = float(gp('rate').value)
        self.dt = 1.0 / self.rate
        self.dt_ns = int(round(1e9 / self.rate))
        self.params = load_robot_params(gp('params_file').value or None)
        self.model = build_model(self.params)
        preset = str(gp('gains_preset').value)
        if preset not in GAIN_PRESETS:
            raise ValueError(f'gains_preset {preset!r} unknown; valid: {sorted(GAIN_PRESETS)}')
        gains = {k: list(v) for k, v in GAIN_PRESETS[preset].items()}
        for k in ('kp', 'kv', 'ki'):
            v = list(gp(k).value)
            if len(v) == 6:
                gains[k] = v
            elif len(v) > 1:
                raise ValueError(f'parameter {k} needs 6 values, got {len(v)}')
        self.core = ServoCore(self.params, self.model, self.dt, gains=gains,
                              w1=gp('w1').value, w2=gp('w2').value,
                              abort_error=gp('abort_error').value,
                              abort_saturation_time=gp('abort_saturation_time').value,
                              deflection_compensation=gp('deflection_compensation').value,
                              chatter_level=gp('chatter_level').value)
        self.lock = threading.Lock()
        self.finished = threading.Event()
        self.samples = 0
        self.last_theta = None
        self._q_load = np.zeros(6)
        self._dq_load = np.zeros(6)
        self.last_load_wall = -1e9
        self.last_stamp_ns = -1
        self.last_sample_wall = -1e9
        self._theta = np.zeros(6)
        self._dtheta = np.zeros(6)
        self.undecodable = 0             # samples that were no JointState of these joints
        # the in-process robot of the composed stack's direct coupling (build_stack sets it):
        # its post_reset(request, then) runs a sim/reset on the sample loop's thread
        self.direct_robot = None
        # wall clock [s] of the last iteration's first and last task samples (the sample loop)
        self.task_wall = [math.nan, math.nan]
        # the per-sample messages (flexbot_runtime.codecs): the samples decoded straight into
        # the arrays above, the command encoded in place and sent through the rcl handle
        # (flexbot_runtime.sample_publisher; the stack's recorder taps it)
        self.c_cmd = MotorCommandCodec(JOINT_NAMES)
        samples = JointStateCodec(JOINT_NAMES)
        self._decode_encoders = samples.decoder(position=self._theta, velocity=self._dtheta)
        self._decode_load = samples.decoder(position=self._q_load, velocity=self._dq_load)
        self.p_cmd = SamplePublisher(self, MotorCommand, '/flexbot/motor/command', STREAM_QOS)
        self.sample_publishers = (self.p_cmd,)
        self.encoders_topic = None       # resolved name, when subscribed
        if subscribe_samples:
            self.create_subscription(JointState, '/flexbot/load/joint_states', self.on_load,
                                     STREAM_QOS, raw=True)
            # depth 1: the loop answers the newest sample. In lockstep only one is ever in
            # flight; while the sim streams on the wall clock (its servo was away) a loop that
            # fell behind, e.g. while the supervisor computed a new trajectory's feedforward,
            # skips the stale backlog instead of answering it sample by sample, too late for
            # the sim's lockstep timeout after the next reset
            self.encoders_topic = self.create_subscription(
                JointState, '/flexbot/motor/encoders', self.on_encoders, ENCODER_QOS,
                raw=True).topic_name
        self.get_logger().info(f'servo loop ready at {self.rate:g} Hz, gains {preset}, samples '
                               + ('from /flexbot/motor/encoders' if subscribe_samples else
                                  'handed over in process'))

    def _undecodable(self, topic, exc):
        self.undecodable += 1
        self.get_logger().warn(f'{topic}: sample ignored, {exc} ({self.undecodable} so far)',
                               throttle_duration_sec=5.0)

    @quiet_at_shutdown
    def on_load(self, data):
        """Ground truth of a sample: published after its encoders (the servo answers first),
        recorded by its stamp."""
        try:
            stamp = self._decode_load(data)          # into _q_load, _dq_load
        except CodecError as exc:
            self._undecodable('ground truth', exc)
            return
        if not math.isfinite(np.add.reduce(self._q_load)):
            return
        self.last_load_wall = time.monotonic()
        with self.lock:
            was_running = self.core.state == 'running'
            self.core.record_load(stamp[0] * 1_000_000_000 + stamp[1], self._q_load)
            done = was_running and self.core.state == 'idle'
        if done:                                  # a load sample beyond a limit ended it
            self.finished.set()

    def receiving_ground_truth(self, within=0.5):
        """True if a load joint-state sample arrived in the last `within` seconds."""
        return time.monotonic() - self.last_load_wall < within

    @quiet_at_shutdown
    def on_encoders(self, data):
        try:
            stamp = self._decode_encoders(data)      # into _theta, _dtheta
        except CodecError as exc:
            # not a sample of this robot: no answer (the sim times out, brakes)
            self._undecodable('encoders', exc)
            return
        self.last_stamp_ns = stamp[0] * 1_000_000_000 + stamp[1]
        self.last_sample_wall = time.monotonic()
        # a NaN or inf anywhere makes the sums non-finite: one check, no temporaries
        if not math.isfinite(np.add.reduce(self._theta) + np.add.reduce(self._dtheta)):
            return        # not a sample of this robot: no answer (the sim times out, brakes)
        # the ground truth of this sample comes after it (on_load records it by its stamp)
        self._update(stamp[0], stamp[1], self._theta, self._dtheta, None)

    def answer(self, sec, nanosec, theta, dtheta, q_load=None):
        """A sample handed over in process (stamp, motor position and velocity, ground-truth
        load position): the motor torque, also published as /flexbot/motor/command."""
        self.last_stamp_ns = sec * 1_000_000_000 + nanosec
        self.last_sample_wall = time.monotonic()
        return self._update(sec, nanosec, theta, dtheta, q_load)

    def _update(self, sec, nanosec, theta, dtheta, q_load):
        core = self.core
        with self.lock:
            was_running = core.state in ('armed', 'running')
            u = core.update(theta, dtheta, q_load, self.last_stamp_ns)
            state = core.state
        self.p_cmd.publish(self.c_cmd.encode(sec, nanosec, u))
        self.samples += 1
        self.last_theta = theta
        if state == 'running':
            if core.i == 1:                    # the task's first sample: its wall clock
                self.task_wall[0] = time.monotonic()
        elif state == 'idle':
            if was_running:
                self.task_wall[1] = time.monotonic()
                self.finished.set()
            # holding between iterations: hand the GIL to a supervisor thread that waits for
            # it (a lockstep loop runs flat out and kept it ~10x longer: an info log line of
            # the supervisor took 2.7 ms instead of 0.28 ms, every service call likewise)
            time.sleep(0)
        return u

    def start_at(self, stamp_ns, late_ok=False):
        """Start the armed iteration at the first sample stamped >= stamp_ns. False (and
        nothing set) when that sample has passed already, unless late_ok."""
        with self.lock:
            late = self.last_stamp_ns >= stamp_ns
            if late and not late_ok:
                return False
            self.core.start_at(stamp_ns)
        if late:
            self.get_logger().warn('the reset reply came after the planned start sample: this '
                                   'iteration starts late and may not repeat exactly '
                                   '(raise servo_supervisor settle_samples)')
        return True


class ServoSupervisor(Node):
    """Services and status of the servo; talks to the loop only through its core and lock."""

    def __init__(self, loop: ServoLoop, **kwargs):
        super().__init__('servo_supervisor', **kwargs)
        self.loop = loop
        self.core = loop.core
        dp = self.declare_parameter
        dp('iteration_timeout', 300.0, _desc('wall-clock limit of one iteration [s] when the '
                                             'request gives none', 0.1, 86400.0))
        dp('seed', 0, _desc('noise seed the simulator is reset with before each iteration'))
        dp('task_start_posture', 'home', _desc('posture (parameter file name) the built-in '
                                               'tasks start from', read_only=True))
        dp('check_stability', True, _desc('refuse gains the two-mass model says are unstable '
                                          '(set_gains force=true overrides)'))
        dp('status_rate', 5.0, _desc('rate of /flexbot/servo/status [Hz]', 0.1, 1000.0,
                                      read_only=True))
        # 400 (0.2 s): the robot holds on feedforward alone meanwhile and drifts where the
        # nominal gravity is not the truth's (arc:joint_1 at Table 3.1's gains: the six-joint
        # cost 318.5 with 1000 samples, 303.2 with 400), so the count is part of every
        # iteration's start; the sim steps them inside its reset (Reset.rest_samples) but for
        # settle_margin_samples over DDS (in the composed stack the reply landed <= 133
        # samples after the reset at load 4-5, measured when all 400 were lockstep samples)
        dp('settle_samples', 400, _desc('samples between the sim\'s reset and the start of '
                                        'the iteration, at rest under the start\'s '
                                        'feedforward (stepped by the sim inside its reset but '
                                        'for settle_margin_samples)', 1, 10_000_000))
        dp('settle_margin_samples', 150, _desc('samples of the settle stepped in lockstep '
                                               'after the sim/reset reply when the sim is '
                                               'reached over DDS (the rest of it the sim steps '
                                               'inside the reset): they cover the reply\'s '
                                               'latency; the composed stack needs none',
                                               0, 10_000_000))
        dp('reset_timeout', 10.0, _desc('how long to wait for the sim/reset reply [s]', 0.1,
                                          3600.0))
        self.group = ReentrantCallbackGroup()
        g = self.group
        self.create_service(SetGains, '/flexbot/servo/set_gains', self.on_set_gains,
                            callback_group=g)
        self.create_service(GetGains, '/flexbot/servo/get_gains', self.on_get_gains,
                            callback_group=g)
        self.create_service(SetTrajectory, '/flexbot/servo/set_trajectory',
                            self.on_set_trajectory, callback_group=g)
        self.create_service(SetMode, '/flexbot/servo/set_mode', self.on_set_mode,
                            callback_group=g)
        self.create_service(RunIteration, '/flexbot/servo/run_iteration', self.on_run_iteration,
                            callback_group=g)
        self.c_reset = self.create_client(Reset, '/flexbot/sim/reset', callback_group=g)
        self.c_brakes = self.create_client(SetBool, '/flexbot/sim/set_brakes', callback_group=g)
        self.p_result = self.create_publisher(IterationResult, '/flexbot/servo/iteration', 10)
        self.p_status = self.create_publisher(ServoStatus, '/flexbot/servo/status', 10)
        self.p_signals = self.create_publisher(IterationSignals,
                                               '/flexbot/servo/iteration_signals', 10)
        self.create_timer(1.0 / float(self.get_parameter('status_rate').value),
                          self.publish_status, callback_group=g)
        self.busy = threading.Lock()
        # configuration requests one at a time (their prepare steps run outside the loop's
        # lock); the longest the supervisor held the loop's lock, for tests and benchmarks
        self.config_lock = threading.Lock()
        self.lock_hold_max = 0.0
        self.message = 'ready'
        self.start_posture_name = str(self.get_parameter('task_start_posture').value)
        self.core.params.posture(self.start_posture_name)   # validates the name

    # ------------------------------------------------------------------ helpers
    def _install(self, fn, *args):
        """Run an install step of the core (a reference swap) under the loop's lock: the only
        time a configuration request holds it. The work was done before, outside the lock."""
        with self.loop.lock:
            t0 = time.perf_counter()
            out = fn(*args)
            held = time.perf_counter() - t0
        if held > self.lock_hold_max:
            self.lock_hold_max = held
        return out

    def _gains_msgs(self, gains):
        return [JointGains(name=n, kp=float(gains['kp'][i]), kv=float(gains['kv'][i]),
                           ki=float(gains['ki'][i])) for i, n in enumerate(JOINT_NAMES)]

    def _current_gains(self):
        if self.core.mode == 'dob' and self.core.dob_tuned is not None:
            return self.core.dob_tuned
        return self.core.gains()

    def _merge_gains(self, items):
        g = {k: v.copy() for k, v in self._current_gains().items()}
        seen = set()
        for item in items:
            if item.name not in JOINT_NAMES:
                raise ValueError(f'unknown joint {item.name!r}; known: {list(JOINT_NAMES)}')
            if item.name in seen:
                raise ValueError(f'joint {item.name} named twice')
            seen.add(item.name)
            j = JOINT_NAMES.index(item.name)
            for k in ('kp', 'kv', 'ki'):
                v = float(getattr(item, k))
                if not math.isfinite(v):
                    raise ValueError(f'{item.name} {k} is not finite ({v})')
                if v < 0:
                    raise ValueError(f'{item.name} {k} must be >= 0, got {v:g}')
                g[k][j] = v
        validate_gains(g['kp'], g['kv'], g['ki'])
        return g, seen

    # ------------------------------------------------------------------ services
    def on_get_gains(self, request, response):
        response.success = True
        response.message = f'{self.core.mode} gains' + (' (C_t of the DOB framework)'
                                                        if self.core.mode == 'dob' else '')
        response.gains = self._gains_msgs(self._current_gains())
        return response

    def on_set_gains(self, request, response):
        try:
            if not request.gains:
                raise ValueError('no gains given')
            joints = self._set_gains(request.gains, request.force)
        except ValueError as exc:
            response.success, response.message = False, f'gains refused: {exc}'
            response.gains = self._gains_msgs(self._current_gains())
            self.get_logger().warn(response.message)
            return response
        response.success = True
        response.message = f'gains set for {", ".join(sorted(joints))}' + (
            ' (forced)' if request.force else '')
        response.gains = self._gains_msgs(self._current_gains())
        self.get_logger().info(response.message)
        return response

    def _set_gains(self, items, force=False):
        """set_gains' work (JointGains items merged into the gains in effect, checked,
        installed between iterations); the joints named, or ValueError changing nothing."""
        gains, joints = self._merge_gains(items)
        skip_check = force or not self.get_parameter('check_stability').value
        with self.config_lock:       # prepare (stability check, DOB realisation) unlocked
            prepared = self.core.prepare_gains(gains['kp'], gains['kv'], gains['ki'],
                                               force=skip_check)
            self._install(self.core.install_gains, prepared)
        return joints

    def on_set_trajectory(self, request, response):
        core = self.core
        p = core.params
        limits = dict(position_lower=p.position_lower, position_upper=p.position_upper,
                      velocity_limit=p.velocity_limit)
        try:
            if request.task:
                traj = make_task(request.task, model=core.model,
                                 start_q=p.posture(self.start_posture_name), dt=self.loop.dt,
                                 **limits)
                name = request.task
            else:
                traj = from_joint_trajectory_msg(request.trajectory, self.loop.dt, **limits)
                name = 'trajectory'
            mref, added = self._servo_inputs(request)
            with self.config_lock:       # feedforward of the whole task outside the loop's lock
                core.deflection_compensation = bool(
                    self.loop.get_parameter('deflection_compensation').value)
                task = core.prepare_trajectory(traj, name, motor_reference=mref,
                                               feedforward=added)
                self._install(core.install_task, task)
            if mref is not None or added is not None:
                name += (' with ' + ' and '.join(
                    w for w, x in (('motor reference', mref), ('added feedforward', added))
                    if x is not None))
        except ValueError as exc:
            response.success, response.message = False, f'trajectory refused: {exc}'
            self.get_logger().warn(response.message)
            return response
        response.success = True
        response.samples = len(traj)
        response.duration = float(traj.duration)
        response.message = f'loaded {name}: {len(traj)} samples, {traj.duration:.3f} s'
        self.message = response.message
        self.get_logger().info(response.message)
        return response

    @staticmethod
    def _servo_inputs(request):
        """The optional motor reference and added feedforward of a SetTrajectory request as the
        core's MotorReference / AddedFeedforward (validated by prepare_trajectory)."""
        mref = added = None
        if request.motor_reference_joints or len(request.motor_reference):
            mref = MotorReference(tuple(request.motor_reference_joints),
                                  np.asarray(request.motor_reference, dtype=float),
                                  np.asarray(request.motor_reference_velocity, dtype=float)
                                  if len(request.motor_reference_velocity) else None,
                                  np.asarray(request.motor_reference_acceleration, dtype=float)
                                  if len(request.motor_reference_acceleration) else None)
        if request.feedforward_joints or len(request.feedforward_torque):
            added = AddedFeedforward(tuple(request.feedforward_joints),
                                     np.asarray(request.feedforward_torque, dtype=float))
        return mref, added

    def on_set_mode(self, request, response):
        try:
            ex = request.excitation
            excitation = None
            if request.mode == 'identification':
                excitation = {'type': ex.type, 'joint': ex.joint, 'amplitude': ex.amplitude,
                              'f_start': ex.f_start, 'f_end': ex.f_end,
                              'duration': ex.duration, 'logarithmic': ex.logarithmic,
                              'frequencies': list(ex.frequencies),
                              'dwell': ex.dwell or 2.0, 'settle': ex.settle or 1.0,
                              'fade': ex.fade, 'amplitudes': list(ex.amplitudes),
                              'posture': list(ex.posture)}
            tuned = None
            if request.mode == 'dob' and request.tuned_gains:
                tuned, _ = self._merge_gains(request.tuned_gains)
            with self.config_lock:       # realisation / experiment built outside the lock
                prepared = self.core.prepare_mode(request.mode, excitation=excitation,
                                                  tuned_gains=tuned,
                                                  q_bandwidth=request.q_bandwidth)
                self._install(self.core.apply_mode, prepared)
        except (ValueError, KeyError, TypeError) as exc:
            response.success, response.message = False, f'mode refused: {exc}'
            self.get_logger().warn(response.message)
            return response
        response.success = True
        response.message = f'mode {request.mode}' + (
            f': {self.core.task.name}, {len(self.core.task.traj)} samples'
            if request.mode == 'identification' else '')
        self.message = response.message
        self.get_logger().info(response.message)
        return response

    def on_run_iteration(self, request, response):
        if not self.busy.acquire(blocking=False):
            response.success, response.message = False, 'an iteration is already running'
            return response
        try:
            return self._run(request, response)
        finally:
            self.busy.release()

    def _call(self, client, request, timeout):
        if not client.wait_for_service(timeout_sec=timeout):
            return None
        future = client.call_async(request)
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        if not done.wait(timeout):
            client.remove_pending_request(future)
            return None
        return future.result()

    def _run(self, request, response):
        core, loop = self.core, self.loop
        timeout = float(request.timeout) or float(self.get_parameter('iteration_timeout').value)
        if not math.isfinite(timeout) or timeout <= 0:
            response.success, response.message = False, f'bad timeout {request.timeout}'
            return response
        if core.task is None:
            response.success = False
            response.message = 'no task loaded: call servo/set_trajectory first'
            return response
        if request.gains:          # set_gains in the same request (no iteration runs meanwhile)
            try:
                joints = self._set_gains(request.gains)
            except ValueError as exc:
                response.success, response.message = False, f'gains refused: {exc}'
                response.result.status = 'refused'
                self.get_logger().warn(response.message)
                return response
            self.get_logger().info(f'gains set for {", ".join(sorted(joints))} (run_iteration)')
        # the robot must be streaming to this loop now (a robot that just started or restarted
        # may still be in discovery): else the reset below would release its brakes with
        # nobody answering, and its lockstep timeout would brake it again
        deadline = time.monotonic() + 10.0
        n0 = loop.samples

        def streaming():      # a sample since the request: not the last ones of a dead robot
            return loop.samples > n0 and time.monotonic() - loop.last_sample_wall < 0.2
        while not streaming() and time.monotonic() < deadline:
            time.sleep(0.0002)     # a sample takes ~0.1 ms in lockstep, 0.5 ms in real time
        if not streaming():
            response.success = False
            response.message = ('no encoder samples from the robot in the last 10 s (is the sim '
                                'running?)')
            return response
        # the robot in this node's view of the graph too: in the servo process the loop is a
        # DDS participant of its own (main), so the samples reaching it do not say that this
        # one has discovered the robot (and its sim/reset) yet, as after a start or a restart
        topic = loop.encoders_topic
        while topic and self.count_publishers(topic) == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        start = core.start_posture()
        # the start a holding servo produces: the motor at F1 of the start posture, the load
        # sagging under gravity by tau_g/k (not the load exactly on the posture with the motor
        # deflected by N tau_g/k, which the first samples of every iteration would pay for)
        reset = Reset.Request(position=[float(x) for x in start], reseed=True,
                              seed=int(self.get_parameter('seed').value), brakes=False,
                              hold_motor=True)
        self.message = f'running {core.task.name}'
        t_wall = time.monotonic()
        with loop.lock:
            loop.finished.clear()
            loop.task_wall[:] = [math.nan, math.nan]
            core.start_stamp_ns = None
            core.arm(wait_for_stamp=True)
        # the settle: settle_samples at rest under the start's feedforward (core.arm), stepped
        # by the sim inside its reset (Reset.rest_samples: no lockstep round trip per sample)
        # but for a margin that covers the reply's latency over DDS; in the composed stack the
        # reset runs on the sample loop's thread and the start is set before the first sample
        # of the new state is answered, so no margin (flexbot_sim.rest)
        settle_n = int(self.get_parameter('settle_samples').value)
        torque = core.start_torque()
        direct = getattr(loop, 'direct_robot', None)
        if direct is not None:
            reply = self._reset_direct(direct, reset, settle_n, torque)
            have_sim = True
        else:
            margin = min(settle_n, int(self.get_parameter('settle_margin_samples').value))
            reset.rest_samples = settle_n - margin
            reset.rest_effort = [float(x) for x in torque] if reset.rest_samples else []
            reply = self._reset_over_dds(reset, margin * loop.dt_ns)
            have_sim = reply is not False
            if reply is False:
                reply = None
        if reply is None or not reply.success:
            if reply is not None:
                with loop.lock:
                    core.abort('aborted', f'sim/reset refused: {reply.message}')
                return self._respond(response, request, t_wall)
            if have_sim:
                with loop.lock:
                    core.abort('aborted', 'sim/reset did not answer within reset_timeout '
                               f'({self.get_parameter("reset_timeout").value:g} s)')
                return self._respond(response, request, t_wall)
            else:
                with loop.lock:
                    core.abort('aborted', 'no sim/reset: driving to the start')
                status = self._drive_to(start, timeout)
                if status != 'ok':
                    return self._respond(response, request, t_wall)
                with loop.lock:
                    loop.finished.clear()
                    core.arm()
        if not loop.finished.wait(timeout):
            with loop.lock:
                core.abort('timeout', f'no end within {timeout:g} s (wall clock)')
        return self._respond(response, request, t_wall)

    def _reset_direct(self, robot, request, settle_n, torque):
        """The reset with the whole settle as its rest, run by the in-process sim on its
        sample loop's thread (SimNode.post_reset); the start is set there, right after it
        and before the first sample of the new state goes to this loop. The reply, or None
        when it did not come within reset_timeout."""
        import concurrent.futures
        request.rest_samples = settle_n
        request.rest_effort = [float(x) for x in torque]
        loop = self.loop

        def start(reply):
            loop.start_at(reply.stamp.sec * 1_000_000_000 + reply.stamp.nanosec, late_ok=True)
        future = robot.post_reset(request, then=start)
        try:
            return future.result(float(self.get_parameter('reset_timeout').value))
        except concurrent.futures.TimeoutError:
            future.cancel()               # not run later, under a running iteration
            return None

    def _reset_over_dds(self, request, margin_ns):
        """sim/reset over DDS, the start planned ``margin_ns`` after the reply's stamp; False
        when there is no sim/reset service, None when it did not answer."""
        if not self.c_reset.wait_for_service(timeout_sec=2.0):
            return False
        loop, attempts = self.loop, 5
        reply = None
        for attempt in range(1, attempts + 1):
            # a busy machine can delay the reply by seconds: wait for it (a reset that lands
            # after we gave up would move the robot under a running iteration)
            reply = self._call(self.c_reset, request, float(
                self.get_parameter('reset_timeout').value))
            if reply is None and attempt < attempts:
                # no answer at all: a request or its reply lost in DDS (it happens around
                # rediscovery and on a starved machine); resetting again is safe, the sim
                # serves requests in order and the start is planned from the reply we get
                self.get_logger().warn(f'sim/reset did not answer (attempt {attempt}): '
                                       'asking again')
                continue
            if reply is None or not reply.success:
                return reply
            # start a fixed number of samples after the reset: the same count every time, so
            # the iteration is repeatable whatever the reply's latency; a reply later than the
            # margin (a busy machine) resets again rather than start late
            first = reply.stamp.sec * 1_000_000_000 + reply.stamp.nanosec
            if loop.start_at(first + margin_ns, late_ok=attempt == attempts):
                return reply
            self.get_logger().warn(f'sim/reset replied after the planned start (attempt '
                                   f'{attempt}): resetting again')
        return reply

    def _drive_to(self, q_goal, timeout):
        """Bring the robot to q_goal with a smooth move (no sim/reset, e.g. a real robot)."""
        core, loop = self.core, self.loop
        with loop.lock:
            q_now = np.asarray(loop.last_theta, dtype=float) / core.N
        dist = np.abs(q_goal - q_now)
        T = max(1.0, float(np.max(2.0 * dist / (0.25 * core.params.velocity_limit))))
        n = int(round(T / loop.dt)) + 1
        s = np.linspace(0.0, 1.0, n)
        blend = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5          # minimum-jerk blend
        q = q_now + np.outer(blend, q_goal - q_now)
        traj = from_dense(q, loop.dt)
        saved = core.task
        try:
            move = core.prepare_trajectory(traj, 'move_to_start')
        except ValueError as exc:           # e.g. identification mode: say so, end the run
            self.get_logger().warn(f'cannot drive to the start: {exc}')
            return 'aborted'
        with loop.lock:
            core.task = None
            core.install_task(move)
            loop.finished.clear()
            core.arm()
        ok = loop.finished.wait(timeout)
        with loop.lock:
            if not ok:
                core.abort('timeout', 'moving to the start timed out')
            status = core.status
            core.task = saved
        return status

    def _respond(self, response, request, t_wall):
        core = self.core
        # the ground truth of the last samples arrives after their encoders: wait for it
        deadline = time.monotonic() + 1.0
        while (self.loop.receiving_ground_truth() and not core.load_complete()
               and time.monotonic() < deadline):
            time.sleep(0.002)
        # the signals (9 arrays of samples x 6, 2 MB for the 2.5 s arc) only when the request
        # wants them or someone listens on iteration_signals (the recorder): an ESC run with
        # no record would otherwise copy and serialise them every iteration for nobody
        want_signals = bool(request.return_signals) or self.p_signals.get_subscription_count() > 0
        with self.loop.lock:
            res = core.result(include_signals=want_signals)
        if res['status'] in ('unstable', 'limit'):
            self._call(self.c_brakes, SetBool.Request(data=True), 1.0)
        msg = IterationResult()
        t0 = getattr(core, 'start_stamp_ns', None)
        if t0 is not None and res['samples'] > 0:
            t1 = t0 + (res['samples'] - 1) * self.loop.dt_ns
            msg.start_time = TimeMsg(sec=t0 // 1_000_000_000, nanosec=t0 % 1_000_000_000)
            msg.end_time = TimeMsg(sec=t1 // 1_000_000_000, nanosec=t1 % 1_000_000_000)
            msg.header.stamp = msg.end_time
        else:
            msg.header.stamp = self.get_clock().now().to_msg()     # honours use_sim_time
        msg.iteration = res['iteration']
        msg.task = res['task']
        msg.mode = res['mode']
        msg.status = res['status']
        msg.message = res['message']
        msg.samples = res['samples']
        msg.sample_time = self.loop.dt
        msg.joint_names = list(JOINT_NAMES)
        m = res['metrics']
        if m is not None:
            msg.cost = float(m['cost'])
            msg.w1, msg.w2 = float(np.mean(m['w1'])), float(np.mean(m['w2']))
            msg.joint_cost = [float(x) for x in m['cost_per_joint']]
            msg.motor_error_rms = [float(x) for x in m['motor_rms']]
            msg.motor_error_max = [float(x) for x in m['motor_max']]
            msg.motor_velocity_error_rms = [float(x) for x in m['motor_vel_rms']]
            msg.load_error_rms = [float(x) for x in m['load_rms']]
            msg.load_error_max = [float(x) for x in m['load_max']]
            msg.load_cost = float(m['load_cost'])
            msg.load_joint_cost = [float(x) for x in m['load_cost_per_joint']]
            msg.peak_torque = [float(x) for x in m['peak_torque']]
            msg.saturation_count = [int(x) for x in m['saturation_count']]
        else:
            msg.cost = msg.load_cost = float('nan')
        gains = core.task.gains if core.task.gains is not None else self._current_gains()
        msg.gains = self._gains_msgs(gains)
        self.p_result.publish(msg)
        response.result = msg
        if 'signals' in res:
            s = res['signals']
            sig = IterationSignals(joint_names=list(JOINT_NAMES))
            # array('d') is the generated setters' fast path (a copy, no per-element checks:
            # 7 ms instead of 41 ms for a 10 s iteration, time the loop thread gets back)
            sig.time = array.array('d', np.ascontiguousarray(s['time'], dtype=float).tobytes())
            for k in ('motor_position_ref', 'motor_velocity_ref', 'motor_position',
                      'motor_velocity', 'load_position_ref', 'load_position', 'torque',
                      'feedforward', 'excitation'):
                setattr(sig, k, array.array(
                    'd', np.ascontiguousarray(s[k], dtype=float).ravel().tobytes()))
            self.p_signals.publish(sig)        # for the record: bag plot draws the errors
            if request.return_signals:
                response.signals = sig
        response.success = res['status'] == 'ok'
        t0, t1 = self.loop.task_wall
        loop_wall = f' (sample loop {t1 - t0:.3f} s)' if t1 >= t0 else ''     # not NaN
        response.message = (f'{res["task"]} {res["status"]}: {res["message"]}; cost '
                            f'{msg.cost:.6g} in {time.monotonic() - t_wall:.2f} s wall'
                            f'{loop_wall}')
        self.message = response.message
        if response.success:
            self.get_logger().info(response.message)
        else:
            self.get_logger().warn(response.message)
        return response

    def publish_status(self):
        core = self.core
        s = ServoStatus()
        s.header.stamp = self.get_clock().now().to_msg()             # honours use_sim_time
        s.state = {'armed': 'moving_to_start'}.get(core.state, core.state)
        if self.loop.samples == 0:
            s.state = 'waiting_for_robot'
        s.mode = core.mode
        if core.task is not None:
            s.task = core.task.name
            s.trajectory_samples = len(core.task.traj)
            s.trajectory_duration = float(core.task.traj.duration)
            s.progress = core.i / max(1, len(core.task.traj)) if core.state == 'running' else 0.0
        s.iterations = core.iterations
        s.gains = self._gains_msgs(self._current_gains())
        s.message = self.message
        self.p_status.publish(s)


def spin_supervisor(supervisor, context=None, num_threads=3, name='servo-supervisor'):
    """Spin the supervisor on its own MultiThreadedExecutor in a daemon thread.

    The loop thread runs Python flat out in lockstep; the supervisor's work (stability checks,
    feedforward of a new trajectory) drops and retakes the GIL at every numpy/pinocchio call
    and would wait the default 5 ms switch interval each time (seconds for a 100 ms check).
    A 0.5 ms interval costs nothing while the supervisor sleeps: it only matters when a second
    thread asks for the GIL."""
    import sys
    sys.setswitchinterval(5e-4)
    executor = MultiThreadedExecutor(num_threads=num_threads, context=context)
    executor.add_node(supervisor)
    thread = threading.Thread(target=_spin_quietly, args=(executor,), daemon=True,
                              name=name)
    thread.start()
    return executor, thread


def _spin_quietly(executor):
    try:
        executor.spin()
    except (ExternalShutdownException, KeyboardInterrupt):
        pass


def spin_loop_process(loop_nodes, supervisor, ready_message=None, side_nodes=(),
                      per_sample_topics=True, loop_context=None):
    """The body of the servo and stack processes: the supervisor on its own executor thread,
    `loop_nodes` on one loop executor in this thread until the context shuts down (Ctrl-C,
    SIGTERM), then everything torn down: an EventsExecutor when the samples arrive as topics,
    a SingleThreadedExecutor when they are handed over in process (``per_sample_topics``
    False; see flexbot_runtime.spinning.make_loop_executor). ``side_nodes`` (the tuning nodes
    composed with ``stack --with-tuning``) each get a MultiThreadedExecutor thread of their
    own: their long actions block a thread while they wait for the supervisor's services.
    ``loop_context``: the Context the loop nodes were made on when it is not the default one
    (the servo's own participant, see :func:`main`); it is shut down with the default one.
    Returns 0."""
    sup_exec = None
    side_execs = []
    try:
        if loop_context is not None:       # one process: either context down ends both
            rclpy.get_default_context().on_shutdown(loop_context.try_shutdown)
        sup_exec, _ = spin_supervisor(supervisor)
        for n in side_nodes:
            side_execs.append(spin_supervisor(n, num_threads=4, name=n.get_name())[0])
        executor = make_loop_executor(context=loop_context, per_sample_topics=per_sample_topics)
        for n in loop_nodes:
            executor.add_node(n)
        if ready_message:
            loop_nodes[0].get_logger().info(ready_message)
        spin_until_shutdown(executor, context=loop_context)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for ex in side_execs:
            ex.shutdown(timeout_sec=1.0)
        if sup_exec is not None:
            sup_exec.shutdown(timeout_sec=1.0)
        for n in list(side_nodes) + [supervisor] + list(reversed(loop_nodes)):
            try:
                n.destroy_node()
            except Exception:  # noqa: BLE001 - shutting down
                pass
        rclpy.try_shutdown()
        if loop_context is not None:
            loop_context.try_shutdown()
    return 0


def main(args=None):
    rclpy.init(args=args)
    # the loop's own participant (module docstring): the encoders it reads and the commands it
    # writes go through a shared-memory segment that the supervisor's replies and the
    # trajectories it is sent never fill. Same arguments (parameters, remapping) and domain.
    loop_context = rclpy.Context()
    rclpy.init(args=args, context=loop_context)

    def build(built):
        built.append(ServoLoop(context=loop_context))
        built.append(ServoSupervisor(built[0]))
        return built
    # SIGTERM or Ctrl-C while starting: exit 0, as stack does; a bad parameter: say which, 2
    nodes, code = start_or_exit_code(build, 'servo')
    from flexbot_runtime.orphans import end_despite_stuck_callbacks
    if nodes is None:
        loop_context.try_shutdown()
        return end_despite_stuck_callbacks(code, logger=rclpy.logging.get_logger('servo'))
    loop, supervisor = nodes
    code = spin_loop_process([loop], supervisor, loop_context=loop_context)
    # a run_iteration still waiting for the sim (gone, or cut off by SIGTERM) must not keep
    # the process alive for its timeout (as in stack)
    return end_despite_stuck_callbacks(code, logger=rclpy.logging.get_logger('servo'))


if __name__ == '__main__':
    sys.exit(main())
