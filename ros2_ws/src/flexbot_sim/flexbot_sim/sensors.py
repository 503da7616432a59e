"""Sensors of the simulated robot: motor encoders, the tool IMU and load-side ground truth.

* Motor encoders (the feedback of the servo, Fig. 2.6): the motor angle quantised to
  ``encoder_counts`` per motor revolution (floor to whole counts, as an incremental count of an
  absolute multi-turn encoder), velocity as a drive derives it: the backward difference of the
  quantised position over one servo sample, optionally through a first-order low-pass (off by
  default: FANUC-class drives use the raw one-sample difference; a filter adds phase lag the
  Table 2.1/3.1 gains were not tuned with), and the applied motor torque.
* IMU at tool0 (the ADIS16400 of sec. 2.4): angular velocity and specific force
  f = R^T (a - g) (linear acceleration minus gravity, in tool0 coordinates; at rest it reads +g
  along the upward direction), from pinocchio forward kinematics with the load-side q, dq and
  the accelerations ddq of the dynamics core (eq. 2.9), plus white noise of standard deviation
  density * sqrt(pi/2 * bandwidth) per sample (the noise-equivalent bandwidth of the sensor's
  ~first-order 330 Hz response) and a constant bias per axis drawn at reset; both from a seeded
  numpy Generator, so a seed and the same commands give a bit-identical stream.
* Ground truth (the stand-in for the CompuGauge 3D / PSD camera): load q, dq and the tool0 pose
  (position, quaternion x y z w) in the base_link frame.

No rclpy here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from flexbot_description.model import TOOL_FRAME
from flexbot_description.params import RobotParams

N_J = 6


class MotorEncoders:
    """Quantised motor positions and drive-style velocities.

    ``read(theta, dt)`` -> (position [motor rad], velocity [motor rad/s]); the arrays returned
    are internal buffers, overwritten by the next call (copy them to keep them)."""

    def __init__(self, params: RobotParams, velocity_filter_hz: float | None = None,
                 position_out: np.ndarray | None = None, velocity_out: np.ndarray | None = None):
        counts = params.encoder_counts
        self.counts_per_rad = counts / (2.0 * np.pi)
        self.rad_per_count = (2.0 * np.pi) / counts
        if velocity_filter_hz is not None and not (math.isfinite(velocity_filter_hz)
                                                   and velocity_filter_hz > 0):
            raise ValueError(f'velocity_filter_hz must be > 0 or None, got {velocity_filter_hz}')
        self.velocity_filter_hz = velocity_filter_hz
        # optional caller-owned output arrays (e.g. views of a sensor buffer)
        self.position = np.zeros(N_J) if position_out is None else position_out
        self.velocity = np.zeros(N_J) if velocity_out is None else velocity_out
        self._prev = np.zeros(N_J)
        self._raw = np.zeros(N_J)
        self._new = np.zeros(N_J)
        # the scale factors as arrays: a ufunc with a Python float operand converts it per call
        self._cpr = np.full(N_J, self.counts_per_rad)
        self._rpc = np.full(N_J, self.rad_per_count)
        self._inv_dt = np.zeros(N_J)
        self._inv_dt_of = None
        self._alpha_dt = None
        self._alpha = 1.0

    def quantize(self, theta, out=None) -> np.ndarray:
        """floor(theta * counts / 2pi) * 2pi / counts."""
        out = np.empty(N_J) if out is None else out
        np.multiply(theta, self._cpr, out=out)
        np.floor(out, out=out)
        np.multiply(out, self._rpc, out=out)
        return out

    def reset(self, theta) -> None:
        """Start at rest at motor angle theta (the first velocity is then a true difference)."""
        self.quantize(theta, out=self.position)
        np.copyto(self._prev, self.position)
        self.velocity[:] = 0.0

    def read(self, theta, dt: float):
        """Sample the encoders at motor angle theta, ``dt`` after the previous sample."""
        new, pos = self._new, self.position
        np.multiply(theta, self._cpr, out=new)           # quantize(theta), inlined
        np.floor(new, out=new)
        np.multiply(new, self._rpc, out=new)
        if dt != self._inv_dt_of:
            self._inv_dt.fill(1.0 / dt)
            self._inv_dt_of = dt
        np.subtract(new, pos, out=self._raw)
        pos[:] = new
        if self.velocity_filter_hz is None:
            # the raw one-sample difference straight into the velocity output
            np.multiply(self._raw, self._inv_dt, out=self.velocity)
        else:
            np.multiply(self._raw, self._inv_dt, out=self._raw)
            if dt != self._alpha_dt:
                self._alpha = 1.0 - math.exp(-2.0 * math.pi * self.velocity_filter_hz * dt)
                self._alpha_dt = dt
            # v += alpha (raw - v): first-order low-pass, exact for a ZOH input
            np.subtract(self._raw, self.velocity, out=self._raw)
            np.multiply(self._raw, self._alpha, out=self._raw)
            np.add(self.velocity, self._raw, out=self.velocity)
        return self.position, self.velocity


class ToolImu:
    """ADIS16400-class IMU on tool0: gyro [rad/s] and specific force [m/s^2] in tool0.

    ``true_values(q, dq, ddq)`` gives the noise-free readings; ``read`` adds bias and white
    noise.  The pinocchio model only provides kinematics here (its own Data)."""

    def __init__(self, params: RobotParams, model: pin.Model, seed: int | None = 0,
                 out: np.ndarray | None = None):
        self.params = params
        self.model = model
        self.data = model.createData()
        self.fid = model.getFrameId(TOOL_FRAME)
        imu = params.imu
        nb = math.sqrt(0.5 * math.pi * imu.bandwidth_hz)
        self.gyro_sigma = imu.gyro_noise_density * nb
        self.accel_sigma = imu.accel_noise_density * nb
        self._sigma = np.array([self.gyro_sigma] * 3 + [self.accel_sigma] * 3)
        self._g_world = np.array(model.gravity.linear, dtype=float)
        # gravity along the world z alone (pinocchio's default): R^T g is R's last row times
        # g_z, bit for bit (the other two products are exact zeros)
        self._g_z = np.full(3, self._g_world[2]) if not self._g_world[:2].any() else None
        self._g_t = np.zeros(3)
        # tool0's placement in the IMU's data: pinocchio hands out a reference into
        # data.oMf, updated by every read (the ground-truth pose reads it from here)
        self.placement = self.data.oMf[self.fid]
        self.bias = np.zeros(6)
        self._noise = np.zeros(6)
        self._out = np.zeros(6) if out is None else out   # [gyro, accel], caller-owned or own
        self.gyro = self._out[:3]
        self.accel = self._out[3:]
        self.reset(seed)

    def reset(self, seed: int | None) -> None:
        """Re-seed the noise generator and draw the constant biases."""
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))
                                 or seed < 0):
            raise ValueError(f'seed must be an integer >= 0 or None, got {seed!r}')
        self.rng = np.random.default_rng(seed)
        imu = self.params.imu
        self.bias[:3] = self.rng.normal(0.0, imu.gyro_bias_sigma, 3) if imu.gyro_bias_sigma \
            else 0.0
        self.bias[3:] = self.rng.normal(0.0, imu.accel_bias_sigma, 3) if imu.accel_bias_sigma \
            else 0.0
        self._block_next = self._NOISE_BLOCK      # draw a new block at the next read

    def true_values(self, q, dq, ddq):
        """(angular velocity, specific force) of tool0 in tool0 coordinates, noise-free."""
        m, d, fid = self.model, self.data, self.fid
        pin.forwardKinematics(m, d, q, dq, ddq)
        pin.updateFramePlacement(m, d, fid)
        omega = pin.getFrameVelocity(m, d, fid, pin.LOCAL).angular
        acc = pin.getFrameClassicalAcceleration(m, d, fid, pin.LOCAL).linear
        # f = a - R^T g_world
        acc -= d.oMf[fid].rotation.T @ self._g_world
        return omega, acc

    # white noise is drawn for this many samples at once (the same sequence as one draw per
    # sample: the generator fills row after row), scaled and biased in one vectorised step
    _NOISE_BLOCK = 1024

    def read(self, q, dq, ddq):
        """Noisy (gyro, accel): views of an internal buffer, overwritten by the next call.

        Hot path (once per sample): the readings go straight into the output buffer and the
        noise + bias of the sample is one row of a precomputed block."""
        m, d, fid = self.model, self.data, self.fid
        pin.forwardKinematics(m, d, q, dq, ddq)
        pin.updateFramePlacement(m, d, fid)
        out = self._out
        out[:3] = pin.getFrameVelocity(m, d, fid, pin.LOCAL).angular
        # f = a - R^T g_world (as true_values)
        R = self.placement.rotation
        gt = self._g_t
        if self._g_z is not None:
            np.multiply(R[2], self._g_z, out=gt)    # (g_z as a 3-array)
        else:
            np.dot(R.T, self._g_world, out=gt)
        np.subtract(pin.getFrameClassicalAcceleration(m, d, fid, pin.LOCAL).linear, gt,
                    out=self.accel)
        i = self._block_next
        if i >= self._NOISE_BLOCK:
            self._draw_block()
            i = 0
        np.add(out, self._block[i], out=out)
        self._block_next = i + 1
        return self.gyro, self.accel

    def _draw_block(self):
        block = self.rng.standard_normal((self._NOISE_BLOCK, 6))
        block *= self._sigma
        block += self.bias
        self._block = block


def tool_pose(model: pin.Model, data: pin.Data, q) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth tool0 pose in base_link: (position [m], quaternion x y z w)."""
    fid = model.getFrameId(TOOL_FRAME)
    pin.framesForwardKinematics(model, data, q)
    M = data.oMf[fid]
    return M.translation.copy(), pin.Quaternion(M.rotation).coeffs().copy()


@dataclass
class SensorSample:
    """One sample of every sensor (arrays are copies owned by this object)."""
    time: float
    encoder_position: np.ndarray
    encoder_velocity: np.ndarray
    effort: np.ndarray
    imu_gyro: np.ndarray
    imu_accel: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    tool_position: np.ndarray
    tool_quaternion: np.ndarray
    extras: dict = field(default_factory=dict)


FIELDS = (('encoder_position', 6), ('encoder_velocity', 6), ('effort', 6), ('imu_gyro', 3),
          ('imu_accel', 3), ('q', 6), ('dq', 6), ('tool_position', 3), ('tool_quaternion', 4))


class SensorSuite:
    """All sensors of a :class:`flexbot_sim.dynamics.FlexibleJointRobot`.

    ``SensorSuite(robot, seed=0, velocity_filter_hz=None)``; call :meth:`reset` after the
    robot's reset, then once per servo sample after ``robot.step`` either :meth:`read` (fast:
    fills ``self.buffer``, a flat float array whose named views ``self.encoder_position``,
    ``self.encoder_velocity``, ``self.effort`` [N m], ``self.imu_gyro`` [rad/s],
    ``self.imu_accel`` [m/s^2], ``self.q``, ``self.dq``, ``self.tool_position`` [m],
    ``self.tool_quaternion`` [x y z w] are overwritten by the next call) or :meth:`sample`
    (a :class:`SensorSample` of copies)."""

    def __init__(self, robot, seed: int | None = 0, velocity_filter_hz: float | None = None):
        self.robot = robot
        self.buffer = np.zeros(sum(n for _, n in FIELDS))
        k = 0
        for name, n in FIELDS:
            setattr(self, name, self.buffer[k:k + n])
            k += n
        self.encoders = MotorEncoders(robot.params, velocity_filter_hz,
                                      position_out=self.encoder_position,
                                      velocity_out=self.encoder_velocity)
        self.imu = ToolImu(robot.params, robot.model, seed, out=self.buffer[18:24])
        k = dict(zip((name for name, _ in FIELDS),
                     np.cumsum([0] + [n for _, n in FIELDS])))['tool_position']
        self._pose = self.buffer[k:k + 7]           # tool_position + tool_quaternion, adjacent
        self.time = 0.0
        self.reset(seed)

    def reset(self, seed: int | None = 0) -> None:
        """Re-seed the IMU noise and restart the encoders at the robot's current motor angle."""
        self.imu.reset(seed)
        self.encoders.reset(self.robot.theta)

    def read(self, dt: float) -> None:
        """Read every sensor at the robot's current state into ``self.buffer`` (``dt`` = time
        since the last sample, for the velocity difference)."""
        r = self.robot
        self.encoders.read(r.theta, dt)                   # into the buffer's views
        np.copyto(self.effort, r.tau_applied)
        self.imu.read(r.q, r.dq, r.ddq)                   # into the buffer's views
        np.copyto(self.q, r.q)
        np.copyto(self.dq, r.dq)
        # the IMU's forward kinematics left the tool placement in its data: position and
        # quaternion (x y z w) in one call, into the two adjacent views
        self._pose[:] = pin.SE3ToXYZQUAT(self.imu.placement)
        self.time = r.time

    def sample(self, dt: float) -> SensorSample:
        """:meth:`read`, returned as a :class:`SensorSample` of copies."""
        self.read(dt)
        b = self.buffer.copy()
        views = {}
        k = 0
        for name, n in FIELDS:
            views[name] = b[k:k + n]
            k += n
        return SensorSample(time=self.time, **views)
