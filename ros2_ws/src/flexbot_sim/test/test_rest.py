"""flexbot_sim.rest: the rest stepped inside a reset is the lockstep settle, bit for bit."""
import numpy as np
import pytest

from flexbot_sim.dynamics import FlexibleJointRobot
from flexbot_sim.rest import RestCache, rest, restore, snapshot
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


def _hold_torque(params, robot, q):
    # a nominal-like feedforward that does not quite hold the robot: it creeps under it
    return 0.97 * robot.gravity_torque(q) / params.gear_ratio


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


def _lockstep_settle(robot, enc, imu, tau, n):
    """The settle as it was: every sample read (published) and stepped under tau."""
    for _ in range(n):
        enc.read(robot.theta, DT)
        imu.read(robot.q, robot.dq, robot.ddq)
        robot.step(tau, DT)


@pytest.mark.parametrize('n', [1, 400, 1500])      # 1500: across an IMU noise block
def test_rest_is_the_lockstep_settle_bit_for_bit(params, n):
    q = params.posture('home') + np.array([0.1, -0.2, 0.15, 0.0, 0.3, -0.1])
    a = _setup(params)
    _reset(params, *a, q)
    tau = _hold_torque(params, a[0], q)
    _lockstep_settle(*a, tau, n)
    ref = _stream(*a)
    b = _setup(params)
    _reset(params, *b, q)
    rest(*b, tau, n, DT)
    got = _stream(*b)
    assert got.tobytes() == ref.tobytes()
    # the rest moved the robot (the torque does not hold it): the test compares a motion
    if n >= 400:
        assert np.max(np.abs(ref[0, 24:30] - q)) > 1e-6


def test_cached_rest_restores_the_same_state(params):
    q = params.posture('home')
    robot, enc, imu = _setup(params)
    tau = _hold_torque(params, robot, q)
    _reset(params, robot, enc, imu, q)
    rest(robot, enc, imu, tau, 400, DT)
    cache = RestCache(size=2)
    cache.put('start', (robot, enc, imu))
    ref = _stream(robot, enc, imu)
    # elsewhere in between: another posture, other torques, other noise draws
    _reset(params, robot, enc, imu, q + 0.2, seed=3)
    _stream(robot, enc, imu, 1200)
    assert cache.get('start', (robot, enc, imu))
    assert _stream(robot, enc, imu).tobytes() == ref.tobytes()
    assert not cache.get('other', (robot, enc, imu))
    assert (cache.hits, cache.misses) == (1, 1)


def test_cache_keeps_the_most_recent(params):
    robot, enc, imu = _setup(params)
    cache = RestCache(size=2)
    for key in 'abc':
        cache.put(key, (robot,))
    assert not cache.get('a', (robot,))
    assert cache.get('b', (robot,)) and cache.get('c', (robot,))
    with pytest.raises(ValueError):
        RestCache(size=0)


def test_imu_skip_draws_what_reads_would(params):
    robot, _, a = _setup(params)
    b = ToolImu(params, robot.model, 7)
    for n in (0, 3, 1021, 1024, 2500):
        for _ in range(n):
            a.read(robot.q, robot.dq, robot.ddq)
        b.skip(n)
        ra = np.concatenate(a.read(robot.q, robot.dq, robot.ddq))
        rb = np.concatenate(b.read(robot.q, robot.dq, robot.ddq))
        assert ra.tobytes() == rb.tobytes()
    with pytest.raises(ValueError):
        b.skip(-1)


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


def test_bad_rest_changes_nothing(params):
    robot, enc, imu = _setup(params)
    st = snapshot(robot)
    for tau, n in ((np.ones(5), 3), (np.array([np.nan] + [0.0] * 5), 3), (np.zeros(6), -1)):
        with pytest.raises(ValueError):
            rest(robot, enc, imu, tau, n, DT)
    after = snapshot(robot)
    assert all(np.array_equal(st[k], after[k]) if isinstance(st[k], np.ndarray)
               else st[k] == after[k] for k in st)
