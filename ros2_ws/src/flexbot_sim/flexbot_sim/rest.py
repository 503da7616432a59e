"""The rest after a reset: samples a holding servo would spend, stepped inside the reset (no rclpy).

A task iteration starts a fixed number of samples after the sim's reset, with the servo
commanding one constant torque (the start's feedforward) to every sample meanwhile, so that
every iteration begins from the same state (flexbot_control.servo_node, ``settle_samples``).
Those samples carry no feedback: the torque does not depend on what the sensors read. The sim
can therefore step them itself, in the reset's callback, instead of one lockstep round trip
with the servo per sample (:func:`rest`): the same physics step, operation for operation, the
encoders read per sample (their velocity is a difference with the previous reading), the IMU's
noise advanced by one row per sample (:meth:`flexbot_sim.sensors.ToolImu.skip`). The state
after the rest is bit for bit the state the lockstep samples reach (tests/test_rest.py of this
package compares the streams that follow).

A tuning run resets to the same start under the same torque before every iteration, so the
state after the rest repeats; :class:`RestCache` keeps it (:func:`snapshot` of every array and
scalar attribute of the robot and its sensors) and :func:`restore` puts it back, ~0.1 ms
instead of ~11 ms of physics for 400 samples. Python objects have no generic deep "state"
copy that keeps the views between their arrays (the robot's q, dq, theta... are views of one
state vector), hence the copy attribute by attribute into the existing arrays, written here.
"""
from __future__ import annotations

import copy
from collections import OrderedDict

import numpy as np

_SCALARS = (bool, int, float, complex, str, bytes, type(None), np.bool_, np.integer,
            np.floating)


def rest(robot, encoders, imu, tau, n: int, dt: float, read_imu: bool = True) -> None:
    """Step ``robot`` ``n`` samples of ``dt`` under the motor torques ``tau``, as the lockstep
    sim does with a servo answering ``tau`` to every sample: per sample the encoders are read at
    the current motor angle, then the physics stepped (:meth:`FlexibleJointRobot.step`); the
    IMU's noise is advanced ``n`` rows when the sim reads the IMU every sample (``read_imu``).
    ValueError (nothing stepped) for a bad ``tau``; ``n`` must be >= 0."""
    n = int(n)
    if n < 0:
        raise ValueError(f'rest samples must be >= 0, got {n}')
    tau = np.asarray(tau, dtype=float)
    if tau.shape != (6,) or not np.all(np.isfinite(tau)):
        raise ValueError(f'rest torques must be 6 finite values, got {tau.tolist()}')
    read, step = encoders.read, robot.step
    for _ in range(n):
        read(robot.theta, dt)
        step(tau, dt)
    if read_imu:
        imu.skip(n)


def snapshot(obj) -> dict:
    """Copies of every array and scalar attribute of ``obj`` (and the state of a numpy
    Generator attribute): what :func:`restore` puts back."""
    out = {}
    for name, v in vars(obj).items():
        if isinstance(v, np.ndarray):
            out[name] = v.copy()
        elif isinstance(v, _SCALARS):
            out[name] = v
        elif isinstance(v, np.random.Generator):
            out[name] = _Rng(copy.deepcopy(v.bit_generator.state))
    return out


def restore(obj, state: dict) -> None:
    """Put a :func:`snapshot` back: arrays copied into the existing ones (views of them stay
    views), scalars set, a Generator's state set."""
    for name, v in state.items():
        cur = getattr(obj, name, None)
        if isinstance(v, _Rng):
            cur.bit_generator.state = copy.deepcopy(v.state)
        elif isinstance(v, np.ndarray):
            if (isinstance(cur, np.ndarray) and cur.shape == v.shape and cur.dtype == v.dtype
                    and cur.flags.writeable):
                np.copyto(cur, v)
            else:
                setattr(obj, name, v.copy())
        else:
            setattr(obj, name, v)


class _Rng:
    __slots__ = ('state',)

    def __init__(self, state):
        self.state = state


class RestCache:
    """The states after a reset and its rest, by the request that made them (least recently
    used first out). A key must name everything the state depends on (posture, torque,
    samples, seed, the robot's brakes, payload and switches: the sim node builds it)."""

    def __init__(self, size: int = 4):
        if int(size) < 1:
            raise ValueError(f'cache size must be >= 1, got {size}')
        self.size = int(size)
        self._states: OrderedDict = OrderedDict()
        self.hits = self.misses = 0

    def get(self, key, objs) -> bool:
        """Restore the state of ``key`` into ``objs`` (the objects it was taken from, in the
        same order); False when there is none."""
        states = self._states.get(key)
        if states is None:
            self.misses += 1
            return False
        self._states.move_to_end(key)
        for obj, st in zip(objs, states):
            restore(obj, st)
        self.hits += 1
        return True

    def put(self, key, objs) -> None:
        self._states[key] = tuple(snapshot(o) for o in objs)
        self._states.move_to_end(key)
        while len(self._states) > self.size:
            self._states.popitem(last=False)

    def clear(self) -> None:
        self._states.clear()
