"""`ros2 run flexbot_sim sim`: the simulated robot as a ROS 2 node (DESIGN.md sections 1-3).

Thin shell around :mod:`flexbot_sim.dynamics` and :mod:`flexbot_sim.sensors`. Per servo sample
it publishes /flexbot/motor/encoders, /flexbot/imu, /flexbot/load/joint_states,
/flexbot/load/tool_pose and /clock, then steps the physics with the motor command:

* ``lockstep``: it steps when the command whose header.stamp equals the last published sample
  arrives (as fast as the graph allows, deterministic for a fixed seed). If none arrives within
  ``lockstep_timeout`` it engages the brakes, says so in the status and streams on the wall
  clock until a matching command arrives again: a missing servo never deadlocks the graph.
* ``realtime``: it steps on the wall clock, applying the newest command (zero-order hold), and
  counts late and missing commands.

It starts with the brakes on, streaming in real time. Commands that are non-finite, of the wrong
length, name unknown joints or carry a stale stamp are rejected and counted; the last good
command (or the brakes) holds.
"""
import collections
import math
import sys
import time

import numpy as np
import pinocchio as pin
import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from flexbot_msgs.msg import MotorCommand, SimStatus
from flexbot_msgs.srv import Reset, SetPayload
from geometry_msgs.msg import PoseStamped
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import String
from std_srvs.srv import SetBool

from flexbot_description.joints import JOINT_NAMES
from flexbot_description.model import robot_description
from flexbot_runtime.codecs import (ClockCodec, ImuCodec, JointStateCodec, MotorCommandCodec,
                                    PoseStampedCodec)
from flexbot_runtime.qos import STREAM_QOS
from flexbot_runtime.params import describe
from flexbot_runtime.sample_publisher import SamplePublisher
from flexbot_sim.dynamics import FlexibleJointRobot
from flexbot_sim.rest import RestCache
from flexbot_sim.sensors import MotorEncoders, ToolImu
from flexbot_sim.truth import load_truth_params
from flexbot_runtime.spinning import (apply_cpu_affinity_parameter, make_loop_executor,
                                  quiet_at_shutdown, spin_until_shutdown, start_or_exit_code)

__all__ = ['SimNode', 'STREAM_QOS', 'main']     # STREAM_QOS: flexbot_runtime.qos, the contract
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


_desc = describe          # flexbot_runtime.params: a descriptor, with a range when given
MAX_REST_S = 10.0         # longest rest a reset takes (its callback steps every sample of it)


class SimNode(Node):
    """The simulated robot. See the module docstring and README for topics and services."""

    def __init__(self, **kwargs):
        super().__init__('sim', **kwargs)
        dp = self.declare_parameter
        dp('rate', 2000.0, _desc('servo sample rate [Hz]; encoders, IMU and ground truth are '
                                 'published once per sample', 10.0, 20000.0, read_only=True))
        dp('mode', 'lockstep', _desc('lockstep (step when the command for the last sample '
                                     'arrives) or realtime (step on the wall clock, zero-order '
                                     'hold of the newest command)', read_only=True))
        dp('substeps', 0, _desc('physics substeps per servo sample; 0 = from the stiffest mode '
                                '(see flexbot_sim.dynamics.default_substeps)', 0, 10000,
                                read_only=True))
        dp('seed', 0, _desc('seed of the IMU noise; same seed + same commands = same stream'))
        dp('initial_posture', 'home', _desc('named posture of the parameter file to start in '
                                            '(home, identification, ...)', read_only=True))
        dp('initial_positions', [0.0], _desc('load-side start posture [rad] (6 values); '
                                             'overrides initial_posture when 6 are given',
                                             read_only=True))
        dp('params_file', '', _desc('the plant\'s truth (parameter file); empty = flexbot_sim '
                                    'config/m16ib20_truth.yaml', read_only=True))
        dp('lockstep_timeout', 1.0, _desc('lockstep: seconds without the awaited command '
                                          'before brakes engage and the sim streams on the '
                                          'wall clock', 0.01, 3600.0))
        dp('max_real_time_factor', 0.0, _desc('lockstep: cap on sim seconds per wall second; '
                                              '0 = as fast as the graph allows', 0.0, 1e6))
        dp('status_rate', 5.0, _desc('rate of /flexbot/sim/status [Hz]', 0.1, 1000.0,
                                      read_only=True))
        dp('publish_clock', True, _desc('publish /clock every sample', read_only=True))
        dp('publish_ground_truth', True, _desc('publish load joint states and tool pose every '
                                               'sample', read_only=True))
        dp('publish_imu', True, _desc('publish the tool IMU every sample', read_only=True))
        dp('brakes_on_start', True, _desc('engage all brakes at start', read_only=True))
        dp('cpu_affinity', [-1], _desc('CPUs to pin this process to (all its threads), e.g. '
                                       '[0]; [-1] or [] = no pinning (see '
                                       'flexbot_runtime.spinning.set_cpu_affinity)', read_only=True))
        dp('coupled_slice', 0.004, _desc('in-process coupling (the composed stack), lockstep: '
                                         'wall seconds of samples stepped per executor turn '
                                         'before services, timers and observers run '
                                         '(0 < value <= 1)', read_only=True))

        gp = self.get_parameter
        self.cpus = apply_cpu_affinity_parameter(self)
        self.rate = float(gp('rate').value)
        self.mode = str(gp('mode').value)
        if self.mode not in ('lockstep', 'realtime'):
            raise ValueError(f"parameter mode must be 'lockstep' or 'realtime', not {self.mode!r}")
        if not (math.isfinite(self.rate) and 10.0 <= self.rate <= 20000.0):
            raise ValueError(f'parameter rate must be within 10..20000 Hz, not {self.rate}')
        self.dt = 1.0 / self.rate
        self.dt_ns = int(round(1e9 / self.rate))
        self.params = load_truth_params(gp('params_file').value or None)
        substeps = int(gp('substeps').value) or None
        q0 = self._initial_posture()
        self.robot = FlexibleJointRobot(self.params, substeps=substeps, dt=self.dt, q0=q0)
        self.q0 = q0
        names = list(JOINT_NAMES)
        self.c_enc = JointStateCodec(names)
        # the encoders read straight into the message's position and velocity fields
        self.encoders = MotorEncoders(self.params, position_out=self.c_enc.position,
                                      velocity_out=self.c_enc.velocity)
        self.imu = ToolImu(self.params, self.robot.model, int(gp('seed').value))
        self.encoders.reset(self.robot.theta)
        self.lockstep_timeout = float(gp('lockstep_timeout').value)
        self.max_rtf = float(gp('max_real_time_factor').value)
        self.pub_clock = bool(gp('publish_clock').value)
        self.pub_truth = bool(gp('publish_ground_truth').value)
        self.pub_imu = bool(gp('publish_imu').value)
        self._gear_ratio = self.params.gear_ratio
        if gp('brakes_on_start').value:
            self.robot.set_brakes(np.ones(6, dtype=bool))

        # --- state of the sample protocol
        self.k = 0                       # index of the last published sample
        self.awaiting = True             # lockstep: waiting for the command of sample k
        self.free_running = True         # streaming on the wall clock (start, timeout, realtime)
        self.tau = np.zeros(6)           # command applied (last good one)
        self._fresh = False              # realtime: a new command since the last step
        self.last_sample_wall = time.monotonic()
        self.late = self.missing = self.rejected = 0
        self.last_rejection = ''
        self.message = 'started with brakes on' if self.robot.brakes.all() else 'started'
        self._status_k = 0
        self._status_wall = time.monotonic()
        self.rtf = 0.0
        self._wall_origin = time.monotonic()
        self._k_origin = 0
        self._cmd_buf = np.zeros(6)
        self._controller = None          # in-process controller (attach_controller)
        self._rest_cache = RestCache()   # states after a reset's rest (flexbot_sim.rest)
        self._rest_span = None           # stamps [ns] of the last rest's samples
        self._pending_resets = collections.deque()     # post_reset: (request, then, future)
        self._enc_pos = self._enc_vel = None

        # --- the per-sample messages: codecs writing the wire bytes in place
        # (flexbot_runtime.codecs); the IMU's covariance is the white-noise variance per sample
        # of the IMU model (ADIS16400 figures of the parameter file), diagonal as sensor_msgs/Imu
        # asks for; no orientation estimate
        self.c_load = JointStateCodec(names)
        self.c_imu = ImuCodec(
            'tool0', angular_velocity_covariance=np.diag([self.imu.gyro_sigma ** 2] * 3).ravel(),
            linear_acceleration_covariance=np.diag([self.imu.accel_sigma ** 2] * 3).ravel())
        self.c_pose = PoseStampedCodec('base_link')
        self.c_clock = ClockCodec()
        self.c_cmd = MotorCommandCodec(names)
        self._decode_cmd = self.c_cmd.decoder(self._cmd_buf)     # into _cmd_buf

        # --- ROS interfaces
        # the per-sample topics: bytes through the rcl handle, in-process taps by add_tap
        # (flexbot_runtime.sample_publisher; the stack's recorder taps them)
        self.p_enc = SamplePublisher(self, JointState, '/flexbot/motor/encoders', STREAM_QOS)
        self.p_imu = SamplePublisher(self, Imu, '/flexbot/imu', STREAM_QOS)
        self.p_load = SamplePublisher(self, JointState, '/flexbot/load/joint_states', STREAM_QOS)
        self.p_pose = SamplePublisher(self, PoseStamped, '/flexbot/load/tool_pose', STREAM_QOS)
        self.p_clock = SamplePublisher(self, Clock, '/clock', STREAM_QOS)
        self.sample_publishers = (self.p_enc, self.p_imu, self.p_load, self.p_pose,
                                  self.p_clock)
        self.p_status = self.create_publisher(SimStatus, '/flexbot/sim/status', 10)
        self._stamp = (0, 0)              # stamp of the last published sample
        self.p_desc = self.create_publisher(String, '/robot_description', LATCHED_QOS)
        self.p_desc.publish(String(data=robot_description()))
        self.s_cmd = self.create_subscription(MotorCommand, '/flexbot/motor/command',
                                              self.on_command, STREAM_QOS, raw=True)
        self.create_service(Reset, '/flexbot/sim/reset', self.on_reset)
        self.create_service(SetBool, '/flexbot/sim/set_brakes', self.on_set_brakes)
        self.create_service(SetPayload, '/flexbot/sim/set_payload', self.on_set_payload)
        self.create_timer(1.0 / float(gp('status_rate').value), self.publish_status)
        # Wall-clock stepping (start, realtime mode, lockstep after a timeout); it catches up
        # in bursts when the timer runs late.
        self.create_timer(max(self.dt, 1e-3), self.on_wall_tick)

        self.publish_sample()
        self.get_logger().info(
            f'sim ready: {self.mode} at {self.rate:g} Hz, {self.robot.substeps} substeps/sample '
            f'(fastest mode {self.robot.omega_max / 2 / math.pi:.0f} Hz), posture '
            f'{np.array2string(self.q0, precision=3)}, brakes '
            f'{"on" if self.robot.brakes.all() else "off"}')

    # ------------------------------------------------------------------ setup helpers
    def _initial_posture(self):
        pos = list(self.get_parameter('initial_positions').value)
        if len(pos) == 6:
            return self._checked_posture(pos)
        if len(pos) not in (0, 1):
            raise ValueError(f'initial_positions needs 6 values, got {len(pos)}')
        return self.params.posture(str(self.get_parameter('initial_posture').value))

    def _checked_posture(self, values):
        q = np.asarray(values, dtype=float)
        if q.shape != (6,):
            raise ValueError(f'a posture needs 6 joint positions, got {q.size}')
        if not np.all(np.isfinite(q)):
            raise ValueError('the posture has non-finite values')
        lo, hi = self.params.position_lower, self.params.position_upper
        bad = [f'{JOINT_NAMES[i]}={q[i]:.4f} not in [{lo[i]:.4f}, {hi[i]:.4f}]'
               for i in range(6) if not lo[i] <= q[i] <= hi[i]]
        if bad:
            raise ValueError('posture outside the joint limits: ' + ', '.join(bad))
        return q

    # ------------------------------------------------------------------ the sample loop
    def stamp_of(self, k):
        ns = k * self.dt_ns
        return ns // 1_000_000_000, ns % 1_000_000_000

    def publish_sample(self):
        """Publish every sensor for sample self.k (the robot's current state).

        Order: the encoders first (a servo's cue to answer, in lockstep), then the ground truth,
        the IMU and /clock, which the sim packs and sends while a separate servo process
        answers on the other core (the servo records the ground truth by its stamp).
        Hot path (once per sample): every field is written into its message's buffer in place
        (the encoders read straight into theirs; flexbot_runtime.codecs views), the stamp
        packed, the buffer sent; the tool pose comes from the IMU's kinematics in one
        pinocchio call."""
        self._stamp = sec, nsec = divmod(self.k * self.dt_ns, 1_000_000_000)   # stamp_of(k)
        r = self.robot
        pos, vel = self.encoders.read(r.theta, self.dt)     # into c_enc.position, .velocity
        self._enc_pos, self._enc_vel = pos, vel
        c = self.c_enc
        c.effort[:] = r.tau_applied
        c.pack_stamp(sec, nsec)
        self.p_enc.publish(c.buf)
        self.last_sample_wall = time.monotonic()
        self.awaiting = True
        truth = self.pub_truth
        if truth:
            c = self.c_load
            np.multiply(r.tau_applied, self._gear_ratio, out=c.effort)   # load side
            c.position[:] = r.q
            c.velocity[:] = r.dq
            c.pack_stamp(sec, nsec)
            self.p_load.publish(c.buf)
        if self.pub_imu or truth:
            gyro, acc = self.imu.read(r.q, r.dq, r.ddq)
            if self.pub_imu:
                c = self.c_imu
                c.angular_velocity[:] = gyro
                c.linear_acceleration[:] = acc
                c.pack_stamp(sec, nsec)
                self.p_imu.publish(c.buf)
            if truth:
                # tool0 from the IMU's kinematics: position and quaternion (x y z w) at once
                c = self.c_pose
                c.pose[:] = pin.SE3ToXYZQUAT(self.imu.placement)
                c.pack_stamp(sec, nsec)
                self.p_pose.publish(c.buf)
        if self.pub_clock:
            c = self.c_clock
            c.pack_stamp(sec, nsec)
            self.p_clock.publish(c.buf)

    def advance(self):
        """Step the physics one sample with the applied command, then publish the new sample."""
        self.robot.step(self.tau, self.dt)
        self.k += 1
        self.publish_sample()

    # ------------------------------------------------------------------ in-process coupling
    def attach_controller(self, controller):
        """Couple a controller in the same process, as ros2_control couples its controllers to
        a hardware interface: per sample the sim publishes every topic as before (observers and
        the recorder see the same stream), then calls ``controller.answer(sec, nanosec,
        motor_position, motor_velocity, load_position)`` (the encoder readings of the sample
        and the ground truth, arrays it must not keep) for the motor torque, instead of waiting
        for /flexbot/motor/command (the subscription is dropped: the controller publishes the
        command itself). In lockstep, samples are stepped in slices of ``coupled_slice`` wall
        seconds inside the wall-clock timer, so services, timers and observers run between
        slices; in realtime the answer is the command of each sample, never late.
        The composed stack (flexbot_control.stack) uses this; a separate servo cannot."""
        if not callable(getattr(controller, 'answer', None)):
            raise TypeError('the controller needs an answer(sec, nanosec, position, velocity, '
                            'load_position) method')
        slice_s = float(self.get_parameter('coupled_slice').value)
        if not 0.0 < slice_s <= 1.0:                      # NaN fails too
            raise ValueError(f'parameter coupled_slice must be in (0, 1] s, not {slice_s}')
        if self.s_cmd is not None:
            self.destroy_subscription(self.s_cmd)
            self.s_cmd = None
        self._controller = controller
        self.coupled_slice = slice_s
        if self.mode == 'lockstep':
            self.free_running = False
            self.awaiting = True
        self._wall_origin, self._k_origin = time.monotonic(), self.k
        self.message = 'controller coupled in process'

    def post_reset(self, request, then=None):
        """A sim/reset (a Reset.Request) run on the sample loop's thread at its next sample
        boundary, for a coupled controller in this process (the composed stack's servo: no DDS
        round trip, no wait for the executor between slices). ``then(response)`` runs on that
        thread right after a successful reset, before the first sample of the new state is
        handed to the controller (the servo sets its start there). Returns a
        concurrent.futures.Future of the Reset.Response; a future cancelled before it ran is
        dropped, so a caller that gave up never has the robot reset under it later."""
        import concurrent.futures
        future = concurrent.futures.Future()
        self._pending_resets.append((request, then, future))
        return future

    def _serve_pending_resets(self):
        while self._pending_resets:
            request, then, future = self._pending_resets.popleft()
            if not future.set_running_or_notify_cancel():
                continue
            try:
                response = self.on_reset(request, Reset.Response())
                if then is not None and response.success:
                    then(response)
            except Exception as exc:  # noqa: BLE001 - the caller gets it
                future.set_exception(exc)
            else:
                future.set_result(response)

    def _ask_controller(self):
        """The coupled controller's torque for the current sample into self.tau; False (and
        the brakes on) when it gives none or a non-finite one."""
        sec, nsec = self._stamp                    # of the sample publish_sample just sent
        u = self._controller.answer(sec, nsec, self._enc_pos, self._enc_vel, self.robot.q)
        # finite: a NaN or inf makes the sum non-finite (on a list: cheaper than a reduction)
        if u is None or not math.isfinite(sum(u.tolist() if hasattr(u, 'tolist') else u)):
            self.robot.set_brakes(np.ones(6, dtype=bool))     # brakes first, then report
            self._reject('the coupled controller gave no finite torque')
            self.tau[:] = 0.0
            return False
        self.tau[:] = u
        self._fresh = True
        return True

    def _run_coupled_slice(self):
        """Lockstep with a coupled controller: read/update/write sample after sample until
        the slice's wall time is used (the hot path of the composed stack)."""
        now = time.monotonic()
        end = now + self.coupled_slice
        max_rtf = self.max_rtf
        if max_rtf > 0.0 and now - self.last_sample_wall > 0.1:
            self._wall_origin, self._k_origin = now, self.k     # resume pacing after a pause
        pending = self._pending_resets
        while True:
            if pending:                          # a reset posted by the controller's servo
                self._serve_pending_resets()
            self._ask_controller()
            if max_rtf > 0.0:
                ahead = (self.k - self._k_origin) * self.dt / max_rtf - (
                    time.monotonic() - self._wall_origin)
                if ahead > 0:
                    time.sleep(min(ahead, 0.1))
            self.advance()
            if self.last_sample_wall >= end:     # advance() stamped the wall clock
                return

    def decode_command(self, data):
        """(sec, nanosec, torques) of a raw MotorCommand (torques in joint_1..6 order, an array
        the next command overwrites), or raise ValueError with the reason (CodecError is one)."""
        sec, nsec = self._decode_cmd(data)             # into self._cmd_buf
        if not math.isfinite(np.add.reduce(self._cmd_buf)):      # NaN/inf propagate
            raise ValueError('command has non-finite torques')
        return sec, nsec, self._cmd_buf

    @quiet_at_shutdown
    def on_command(self, data):
        try:
            sec, nsec, torque = self.decode_command(data)
        except ValueError as exc:
            self._reject(str(exc))
            return
        span = self._rest_span
        if span is not None and span[0] <= sec * 1_000_000_000 + nsec <= span[1]:
            return              # a servo's answer to a sample of a rest: the rest's torque held
        want = self.stamp_of(self.k)
        if self.mode == 'realtime' and (sec, nsec) < want:
            # zero-order hold of the newest command, counted as late
            self.late += 1
            self.tau[:] = torque
            self._fresh = True
            return
        if (sec, nsec) != want:
            if (sec, nsec) < want and self.mode == 'lockstep' and self.free_running:
                # a servo answers, but behind the wall-clock stream: stop streaming and wait
                # for its command for the current sample (the timeout still protects)
                self.free_running = False
                self.awaiting = True
                self.last_sample_wall = time.monotonic()
                self.message = f'commands arrive: waiting for the command of sample {self.k}'
                return
            if (sec, nsec) < want:
                self.late += 1
                self._reject(f'stale command stamp {sec}.{nsec:09d} (sample is '
                             f'{want[0]}.{want[1]:09d})', count=False)
            else:
                self._reject(f'command stamp {sec}.{nsec:09d} is ahead of the sample '
                             f'{want[0]}.{want[1]:09d}')
            return
        self.tau[:] = torque
        self._fresh = True
        if self.mode == 'lockstep':
            if self.free_running:
                self.free_running = False
                self.message = 'lockstep resumed: commands arrive'
                self._wall_origin, self._k_origin = time.monotonic(), self.k
            if self.max_rtf > 0.0:
                ahead = (self.k - self._k_origin) * self.dt / self.max_rtf - (
                    time.monotonic() - self._wall_origin)
                if ahead > 0:
                    time.sleep(min(ahead, 0.1))
            self.advance()

    def _reject(self, reason, count=True):
        if count:
            self.rejected += 1
        self.last_rejection = reason
        if self.rejected + self.late < 20 or (self.rejected + self.late) % 1000 == 0:
            self.get_logger().warn(f'command rejected: {reason}')

    @quiet_at_shutdown
    def on_wall_tick(self):
        if self._pending_resets:
            self._serve_pending_resets()
        if self._controller is not None and self.mode == 'lockstep':
            self._run_coupled_slice()
            return
        now = time.monotonic()
        if self.mode == 'lockstep' and not self.free_running:
            if self.awaiting and now - self.last_sample_wall > self.lockstep_timeout:
                self.free_running = True
                self.missing += 1
                self.robot.set_brakes(np.ones(6, dtype=bool))
                self.message = (f'lockstep timeout: no command for sample {self.k} within '
                                f'{self.lockstep_timeout:g} s; brakes on, streaming in real time')
                self.get_logger().warn(self.message)
                self._wall_origin, self._k_origin = now, self.k
            return
        # free-running on the wall clock: step as many samples as wall time has passed
        due = self._k_origin + int((now - self._wall_origin) / self.dt)
        burst = 0
        while self.k < due and burst < 200:
            if self._controller is not None:
                self._ask_controller()
            if not self._fresh:
                self.missing += 1
            self._fresh = False
            self.advance()
            burst += 1
        if self.k < due:   # far behind (suspended process): do not try to catch up
            self._wall_origin, self._k_origin = now, self.k

    # ------------------------------------------------------------------ services
    def on_reset(self, request, response):
        try:
            if len(request.position) == 0:
                q = self.q0.copy()
            else:
                names = list(request.name) or list(JOINT_NAMES)
                if len(names) != len(request.position):
                    raise ValueError(f'{len(names)} names but {len(request.position)} positions')
                unknown = [n for n in names if n not in JOINT_NAMES]
                if unknown:
                    raise ValueError(f'unknown joints {unknown}; known: {list(JOINT_NAMES)}')
                if len(set(names)) != len(names) or len(names) != 6:
                    raise ValueError('a reset needs each of the 6 joints exactly once')
                q = np.empty(6)
                for n, v in zip(names, request.position):
                    q[JOINT_NAMES.index(n)] = v
                q = self._checked_posture(q)
            n_rest, tau_rest = self._rest_request(request)
            # the state after a rest repeats for the same request (a tuning run resets to the
            # same start before every iteration): from the cache (flexbot_sim.rest)
            key = None
            if n_rest and request.reseed:
                key = (q.tobytes(), bool(request.hold_motor), int(request.seed),
                       bool(request.brakes), tau_rest.tobytes(), n_rest, self.dt,
                       self.pub_imu or self.pub_truth, self.robot.configuration_key())
            objs = (self.robot, self.encoders, self.imu)
            entry = self._rest_cache.lookup(key) if key is not None else None
            cached = entry is not None
            if not cached:
                if request.hold_motor:
                    q_load, theta = self._holding_equilibrium(q)
                    self.robot.reset(q_load, theta=theta)
                else:
                    self.robot.reset(q)
                if request.reseed:
                    self.imu.reset(int(request.seed))
                self.encoders.reset(self.robot.theta)
                self.robot.set_brakes(np.full(6, bool(request.brakes)))
            self.tau[:] = tau_rest if n_rest else 0.0
        except ValueError as exc:
            response.success, response.message = False, f'reset refused: {exc}'
            return response
        # the samples of the new state; the command pending for the old one is now stale
        self.k += 1
        if n_rest:
            # the rest: each sample published as in lockstep, stepped under the rest's torque
            # without a round trip (or sent again from the cache, then the state after it put
            # back); a separate servo's answers to them are dropped (on_command)
            self._rest_span = (self.k * self.dt_ns, (self.k + n_rest - 1) * self.dt_ns)
            if cached:
                self._rest_replayed(entry[1])
                self._rest_cache.restore(entry, objs)
            else:
                record = self._rest_stepped(tau_rest, n_rest)
                if key is not None:
                    self._rest_cache.put(key, objs, record)
        self.publish_sample()
        sec, nsec = self.stamp_of(self.k)
        response.stamp = TimeMsg(sec=int(sec), nanosec=int(nsec))
        if self.mode == 'lockstep':
            # the first step of the new state waits for its command (the timeout still
            # protects): no sample of it is stepped on the wall clock with a stale torque
            self.free_running = False
        if self.mode == 'realtime' or self.free_running:
            self._wall_origin, self._k_origin = time.monotonic(), self.k
        response.success = True
        held = ' (the motor held there, the load in equilibrium)' if request.hold_motor else ''
        rested = (f' after {n_rest} samples at rest under the given torques'
                  f'{" (cached)" if cached else ""}') if n_rest else ''
        response.message = (f'reset to {np.array2string(q, precision=4)}{held} at sample {self.k}'
                            f'{rested}{", reseeded" if request.reseed else ""}, brakes '
                            f'{"on" if request.brakes else "off"}')
        self.message = response.message
        self.get_logger().info(response.message)
        return response

    # what a sample publishes, in the columns of a rest's record (flexbot_sim.rest.RestCache)
    _REST_FIELDS = (('c_enc', 'position', 6), ('c_enc', 'velocity', 6), ('c_enc', 'effort', 6),
                    ('c_load', 'position', 6), ('c_load', 'velocity', 6),
                    ('c_load', 'effort', 6), ('c_imu', 'angular_velocity', 3),
                    ('c_imu', 'linear_acceleration', 3), ('c_pose', 'pose', 7))

    def _rest_columns(self):
        cols, k = [], 0
        for codec, field, n in self._REST_FIELDS:
            cols.append((getattr(getattr(self, codec), field), slice(k, k + n)))
            k += n
        return cols, k

    def _rest_stepped(self, tau, n):
        """The rest's n samples from sample self.k on: published as the lockstep loop does
        (publish_sample reads the sensors), each stepped under ``tau``; returns what they
        published, one row per sample."""
        cols, width = self._rest_columns()
        record = np.empty((n, width))
        step, dt = self.robot.step, self.dt
        for i in range(n):
            self.publish_sample()
            row = record[i]
            for arr, sl in cols:
                row[sl] = arr
            step(tau, dt)
            self.k += 1
        return record

    def _rest_replayed(self, record):
        """The rest's samples sent again from a record of :meth:`_rest_stepped`, stamped from
        sample self.k on, in publish_sample's order and with its topics."""
        cols, _ = self._rest_columns()
        truth = self.pub_truth
        sends = tuple((c, p) for c, p, on in (
            (self.c_enc, self.p_enc, True), (self.c_load, self.p_load, truth),
            (self.c_imu, self.p_imu, self.pub_imu), (self.c_pose, self.p_pose, truth),
            (self.c_clock, self.p_clock, self.pub_clock)) if on)
        for row in record:
            sec, nsec = divmod(self.k * self.dt_ns, 1_000_000_000)
            for arr, sl in cols:
                arr[:] = row[sl]
            for codec, pub in sends:
                codec.pack_stamp(sec, nsec)
                pub.publish(codec.buf)
            self.k += 1
        self._stamp = divmod((self.k - 1) * self.dt_ns, 1_000_000_000)
        self.last_sample_wall = time.monotonic()

    def _rest_request(self, request):
        """(samples, torques in joint order) of a reset's rest; ValueError for a bad one."""
        n = int(request.rest_samples)
        effort = list(request.rest_effort)
        if n == 0:
            if effort:
                raise ValueError('rest_effort given without rest_samples')
            return 0, None
        limit = int(round(MAX_REST_S * self.rate))
        if n > limit:
            raise ValueError(f'rest_samples {n} is more than {MAX_REST_S:g} s ({limit} samples)')
        names = list(request.name) or list(JOINT_NAMES)
        if sorted(names) != sorted(JOINT_NAMES):
            raise ValueError(f'rest_effort needs each of the 6 joints once in name, got {names}')
        if len(effort) != 6:
            raise ValueError(f'rest_samples needs rest_effort with 6 torques, got {len(effort)}')
        tau = np.empty(6)
        for name, v in zip(names, effort):
            tau[JOINT_NAMES.index(name)] = v
        if not np.all(np.isfinite(tau)):
            raise ValueError(f'rest_effort has non-finite torques: {tau.tolist()}')
        lim = self.params.torque_limit
        over = [f'{JOINT_NAMES[i]}={tau[i]:g}' for i in range(6) if abs(tau[i]) > lim[i]]
        if over:
            raise ValueError('rest_effort beyond the torque limits: ' + ', '.join(over))
        return n, tau

    def _holding_equilibrium(self, q_hold):
        """(load posture, motor angles) of a servo holding q_hold: the motor at N q_hold and the
        load where the reducer spring carries gravity, K (theta/N - q - q~) = G(q), solved by
        fixed-point iteration (a contraction: G changes little over the tiny deflection)."""
        N = self.params.gear_ratio
        k = self.params.joint_stiffness
        theta = N * q_hold
        base = q_hold - self.robot.transmission_error_of(theta)
        q = base.copy()
        for _ in range(50):
            new = base - self.robot.gravity_torque(q) / k
            done = np.max(np.abs(new - q)) < 1e-14
            q = new
            if done:
                break
        return self._checked_posture(q), theta

    def on_set_brakes(self, request, response):
        self.robot.set_brakes(np.full(6, bool(request.data)))
        response.success = True
        response.message = f'brakes {"on" if request.data else "off"} on all joints'
        self.message = response.message
        self.get_logger().info(response.message)
        return response

    def on_set_payload(self, request, response):
        try:
            mass = float(request.mass)
            com = np.array([request.com.x, request.com.y, request.com.z])
            if not (math.isfinite(mass) and np.all(np.isfinite(com))):
                raise ValueError('non-finite mass or centre of mass')
            if not 0.0 <= mass <= 20.0:
                raise ValueError(f'mass {mass} kg outside 0..20 kg (rated payload)')
            if np.linalg.norm(com) > 0.5:
                raise ValueError(f'centre of mass {com} more than 0.5 m from the flange')
            self.robot.set_payload(mass, com)
        except ValueError as exc:
            response.success, response.message = False, f'payload refused: {exc}'
            return response
        response.success = True
        response.message = f'payload {mass:g} kg at {com} m (flange)'
        self.message = response.message
        self.get_logger().info(response.message)
        return response

    # ------------------------------------------------------------------ status
    @quiet_at_shutdown
    def publish_status(self):
        now = time.monotonic()
        if now > self._status_wall:
            self.rtf = (self.k - self._status_k) * self.dt / (now - self._status_wall)
        self._status_k, self._status_wall = self.k, now
        s = SimStatus()
        sec, nsec = self.stamp_of(self.k)
        s.header.stamp = TimeMsg(sec=int(sec), nanosec=int(nsec))
        s.mode = self.mode
        if self.robot.brakes.all() and self.free_running:
            s.state = 'timeout' if 'timeout' in self.message else 'braked'
        elif self.free_running or self._controller is not None:
            s.state = 'running'          # (a coupled controller answers every sample at once)
        else:
            s.state = 'waiting' if self.awaiting else 'running'
        s.sim_time = self.k * self.dt
        s.step = self.k
        s.rate = self.rate
        s.substeps = self.robot.substeps
        s.real_time_factor = self.rtf
        s.late_commands = self.late
        s.missing_commands = self.missing
        s.rejected_commands = self.rejected
        s.last_rejection = self.last_rejection
        s.joint_names = list(JOINT_NAMES)
        s.brakes = [bool(b) for b in self.robot.brakes]
        s.limit_hits = [int(h) for h in self.robot.limit_hits]
        s.payload_mass = float(self.robot.payload_mass)
        s.message = self.message
        self.p_status.publish(s)


def main(args=None):
    rclpy.init(args=args)

    def build(built):
        built.append(SimNode())
        return built[-1]
    # SIGTERM / Ctrl-C while starting: exit 0; a bad parameter: say which, exit 2
    node, code = start_or_exit_code(build, 'sim')
    if node is None:
        return code
    try:
        executor = make_loop_executor()
        executor.add_node(node)
        spin_until_shutdown(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: BLE001 - a callback racing the shutdown (context invalid)
        if rclpy.ok():
            raise
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
