"""flexbot_sim.rest: the state after a rest comes back from the cache bit for bit."""
import numpy as np
import pytest

from flexbot_sim.dynamics import FlexibleJointRobot
from flexbot_sim.rest import RestCache, restore, snapshot
from flexbot_sim.sensors import MotorEncoders, ToolImu

DT = 5e-4


def _setup(params, seed=7):
    robot = FlexibleJointRobot(params, dt=DT, q0=params.posture('home'))
    enc = MotorEncoders(params)
    imu = ToolImu(params, robot.model, seed)
    return robot, enc, imu


def _reset(params, robot, enc, imu, q, seed=7):
    """The sim node's reset with hold_motor: motor at N q, the load where it rests."""
    robot.reset(q, theta=params.gear_ratio * q)
    imu.reset(seed)
    enc.reset(robot.theta)
    robot.set_brakes(np.zeros(6, dtype=bool))


def _settle(robot, enc, imu, tau, n):
    """The settle as the sim steps it: every sample read, then stepped under tau."""
    for _ in range(n):
        enc.read(robot.theta, DT)
        imu.read(robot.q, robot.dq, robot.ddq)
        robot.step(tau, DT)


def _stream(robot, enc, imu, samples=300):
    """The samples that follow, as the sim reads and steps them under a varying torque."""
    out = []
    for k in range(samples):
        pos, vel = enc.read(robot.theta, DT)
        gyro, acc = imu.read(robot.q, robot.dq, robot.ddq)
        out.append(np.concatenate([pos, vel, gyro, acc, robot.q, robot.dq, robot.theta,
                                   robot.tau_applied]))
        u = 0.3 * np.sin(2 * np.pi * 5 * k * DT) * np.ones(6)
        robot.step(u, DT)
    return np.array(out)


@pytest.mark.parametrize('n', [400, 1500])      # 1500: across an IMU noise block
def test_cached_rest_restores_the_same_state(params, n):
    q = params.posture('home') + np.array([0.1, -0.2, 0.15, 0.0, 0.3, -0.1])
    robot, enc, imu = _setup(params)
    # a nominal-like feedforward that does not quite hold the robot: it creeps under it
    tau = 0.97 * robot.gravity_torque(q) / params.gear_ratio
    _reset(params, robot, enc, imu, q)
    _settle(robot, enc, imu, tau, n)
    assert np.max(np.abs(robot.q - q)) > 1e-6          # it moved: a state worth comparing
    cache = RestCache(size=2)
    cache.put('start', (robot, enc, imu), record='what it published')
    ref = _stream(robot, enc, imu)
    # elsewhere in between: another posture, other torques, other noise draws
    _reset(params, robot, enc, imu, q + 0.2, seed=3)
    _stream(robot, enc, imu, 1200)
    entry = cache.lookup('start')
    assert entry is not None and entry[1] == 'what it published'
    cache.restore(entry, (robot, enc, imu))
    assert _stream(robot, enc, imu).tobytes() == ref.tobytes()
    assert cache.lookup('other') is None
    assert (cache.hits, cache.misses) == (1, 1)


def test_cache_keeps_the_most_recent(params):
    robot, enc, imu = _setup(params)
    cache = RestCache(size=2)
    for key in 'abc':
        cache.put(key, (robot,))
    assert cache.lookup('a') is None
    assert cache.lookup('b') is not None and cache.lookup('c') is not None
    with pytest.raises(ValueError):
        RestCache(size=0)


def test_snapshot_restores_arrays_in_place_and_the_generator(params):
    robot, enc, imu = _setup(params)
    q_view = robot.q
    st_r, st_i = snapshot(robot), snapshot(imu)
    before = imu.rng.standard_normal(4)
    robot.step(np.ones(6), DT)
    restore(robot, st_r)
    restore(imu, st_i)
    assert robot.q is q_view                      # the same array: views of it stay views
    assert np.array_equal(imu.rng.standard_normal(4), before)
    after = snapshot(robot)
    assert all(np.array_equal(st_r[k], after[k], equal_nan=True)
               if isinstance(st_r[k], np.ndarray) else st_r[k] == after[k] for k in st_r)
