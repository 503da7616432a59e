"""ServoCore (the servo's per-sample logic) driving the flexbot_sim dynamics core directly, no ROS.

The loop is the lockstep one of the nodes: the encoders of sample k are read, the core answers
with u_k, the robot integrates u_k over [t_k, t_k+1].
"""
import dataclasses

import numpy as np
import pytest

from flexbot_control.cascade import TABLE_3_1_FINAL, TABLE_3_1_INITIAL, identification_gains
from flexbot_control.servo_core import GAIN_PRESETS, ServoCore
from flexbot_control.stability import check_gains_stable
from flexbot_control.tasks import make_task
from flexbot_description.model import build_model
from flexbot_sim.dynamics import FlexibleJointRobot
from flexbot_sim.truth import load_truth_params
from flexbot_sim.sensors import MotorEncoders, ToolImu

DT = 5e-4


@pytest.fixture(scope='module')
def setup():
    p = load_truth_params()
    model = build_model(p)
    traj = make_task('arc:joint_1', model=model, start_q=p.posture('home'), dt=DT,
                     position_lower=p.position_lower, position_upper=p.position_upper,
                     velocity_limit=p.velocity_limit)
    return p, model, traj


def zero_gains():
    return {'kp': np.zeros(6), 'kv': np.zeros(6), 'ki': np.zeros(6)}


def run_iteration(core, robot_params, imu_seed=None, robot=None, max_samples=40000,
                  on_sample=None):
    """Reset a robot at the task's start, arm the core and run the lockstep loop to the end.
    The robot is the two-mass plant of eqs 2.9-2.10 without the truth's drive dynamics
    (current loop, delay, wrist shafts: flexbot_sim.drive): these tests check the servo's
    control law and its sampled-loop theory, which model exactly that plant."""
    if robot is None:
        robot = FlexibleJointRobot(robot_params, dt=DT, q0=core.start_posture(), drive=False)
    enc = MotorEncoders(robot_params)
    enc.reset(robot.theta)
    imu = ToolImu(robot_params, robot.model, seed=imu_seed) if imu_seed is not None else None
    imu_stream = []
    core.arm()
    n = 0
    while n == 0 or core.state != 'idle':
        theta, dtheta = enc.read(robot.theta, DT)
        u = core.update(theta, dtheta, robot.q)
        if on_sample is not None:
            on_sample(core, n)
        robot.step(u, DT)
        if imu is not None:
            imu_stream.append(np.concatenate(imu.read(robot.q, robot.dq, robot.ddq)))
        n += 1
        assert n < max_samples, 'the iteration did not end'
    return core.result(include_signals=True), np.array(imu_stream)


def test_table_3_1_names_are_the_cascade_ones():
    assert GAIN_PRESETS['table_3_1_initial'] is TABLE_3_1_INITIAL
    assert GAIN_PRESETS['table_3_1_final'] is TABLE_3_1_FINAL


def test_feedforward_alone_tracks_a_rigid_robot(setup):
    """Reducer 1000x stiffer, no friction, no transmission error: the RNE feedforward (with the
    hold-interval mean) and zero feedback gains track the arc on the load side."""
    p, model, traj = setup
    rigid = dataclasses.replace(
        p, joint_stiffness=p.joint_stiffness * 1000.0, motor_coulomb=np.zeros(6),
        load_coulomb=np.zeros(6), load_damping=np.zeros(6), te_amplitude=np.zeros(6))
    core = ServoCore(p, model, DT, gains=zero_gains())
    core.load_trajectory(traj, 'arc:joint_1')
    robot = FlexibleJointRobot(rigid, dt=DT, q0=core.start_posture(),   # substeps from k_j
                               drive=False)       # an ideal torque source: the feedforward's timing
    robot.set_switches(friction=False, transmission_error=False)
    res, _ = run_iteration(core, rigid, robot=robot)
    assert res['status'] == 'ok', res['message']
    sig = res['signals']
    err = sig['load_position'] - sig['load_position_ref']
    rms = np.sqrt(np.mean(err ** 2, axis=0))
    # joint 1 moves 0.2+ rad; what is left is the static reducer deflection G/k_j of the others
    assert rms[0] < 1e-6, rms
    assert np.all(rms < 5e-6), rms
    # holding the torque sampled at t_k over the sample would lag by dt/2: an error of about
    # dt/2 * dq (the size measured without the interval mean); the result is 100x below that
    lag = 0.5 * DT * np.sqrt(np.mean(traj.dq[:, 0] ** 2))
    assert rms[0] < 0.01 * lag, (rms[0], lag)
    # the motor follows F1 = N q_ref as well (motor-side error in motor rad)
    assert res['metrics']['motor_rms'][0] < 1e-4


def test_same_gains_same_seed_give_bit_identical_iterations(setup):
    p, model, traj = setup
    core = ServoCore(p, model, DT, gains=TABLE_3_1_INITIAL)
    core.load_trajectory(traj, 'arc:joint_1')
    r1, imu1 = run_iteration(core, p, imu_seed=11)
    r2, imu2 = run_iteration(core, p, imu_seed=11)      # the same core, second iteration
    assert r1['status'] == r2['status'] == 'ok'
    assert r2['iteration'] == r1['iteration'] + 1
    assert r1['metrics']['cost'] == r2['metrics']['cost']
    for key in ('torque', 'motor_position', 'motor_velocity', 'load_position'):
        assert np.array_equal(r1['signals'][key], r2['signals'][key]), key
    assert imu1.shape == (len(traj), 6) and np.array_equal(imu1, imu2)
    # a different seed changes the IMU stream (and nothing the servo sees)
    r3, imu3 = run_iteration(core, p, imu_seed=12)
    assert not np.array_equal(imu1, imu3)
    assert r3['metrics']['cost'] == r1['metrics']['cost']


def kv_limit_joint_1(p, model, q, delay_samples):
    """Largest Kv of joint 1 (other gains Table 3.1) that check_gains_stable accepts."""
    g = TABLE_3_1_INITIAL
    lo, hi = g['kv'][0], 100.0 * g['kv'][0]
    for _ in range(16):                            # bracket / 2^16: < 0.02 % of the limit
        mid = 0.5 * (lo + hi)
        kv = g['kv'].copy()
        kv[0] = mid
        if check_gains_stable(p, model, g['kp'], kv, g['ki'], q, DT,
                              delay_samples=delay_samples)[0]:
            lo = mid
        else:
            hi = mid
    return lo


def test_stability_boundary_matches_the_simulated_loop(setup):
    """The sampled two-mass check (ZOH, no extra delay, differenced encoder velocity) puts the
    joint-1 Kv limit where the nonlinear simulated loop goes unstable, near 2 J_m / dt."""
    p, model, traj = setup
    q = p.posture('home')
    kv0 = kv_limit_joint_1(p, model, q, 0)
    kv1 = kv_limit_joint_1(p, model, q, 1)
    assert 0.9 * 2 * p.motor_inertia[0] / DT < kv0 < 1.1 * 2 * p.motor_inertia[0] / DT
    assert kv1 < 0.6 * kv0          # a sample of delay would halve the usable Kv
    g = TABLE_3_1_INITIAL
    status = {}
    for factor in (0.97, 1.03):
        # the chatter watch off: 3 % inside the boundary the loop rings for longer than the
        # watch's 0.1 s (practically marginal, which it rightly calls chatter); this test
        # checks the linear boundary itself
        core = ServoCore(p, model, DT, gains=g, chatter_level=0.0)
        core.load_trajectory(traj, 'arc:joint_1')
        kv = g['kv'].copy()
        kv[0] = factor * kv0
        core.set_gains(g['kp'], kv, g['ki'], force=True)
        res, _ = run_iteration(core, p)
        status[factor] = (res['status'], res['samples'])
    assert status[0.97] == ('ok', len(traj))
    # above the limit the iteration ends early as unstable; this Kv is > 2x the limit of a
    # loop with one sample of delay, so that loop model would be wrong for lockstep
    assert status[1.03][0] == 'unstable' and status[1.03][1] < len(traj)
    assert 0.97 * kv0 > 2 * kv1


def test_unstable_gain_aborts_and_the_core_recovers(setup):
    p, model, traj = setup
    g = TABLE_3_1_INITIAL
    core = ServoCore(p, model, DT, gains=g)
    core.load_trajectory(traj, 'arc:joint_1')
    kv = g['kv'].copy()
    kv[0] = 200 * g['kv'][0]                       # 46 N m s/rad, 3x the sampled-loop limit
    with pytest.raises(ValueError, match='joint_1.*unstable'):
        core.set_gains(g['kp'], kv, g['ki'])
    np.testing.assert_array_equal(core.gains()['kv'], g['kv'])      # refused: unchanged
    core.set_gains(g['kp'], kv, g['ki'], force=True)
    res, _ = run_iteration(core, p)
    assert res['status'] == 'unstable', res['message']
    assert 0 < res['samples'] < len(traj)
    assert 'joint_1' in res['message']
    assert core.state == 'idle'
    # the servo holds again and a new iteration with stable gains runs to the end
    core.set_gains(g['kp'], g['kv'], g['ki'])
    res2, _ = run_iteration(core, p)
    assert res2['status'] == 'ok' and res2['samples'] == len(traj), res2['message']


def test_identification_mode_uses_table_2_1_and_restores_gains(setup):
    p, model, _ = setup
    before = TABLE_3_1_FINAL
    core = ServoCore(p, model, DT, gains=before)
    amp, f0, f1, dur = 1.0, 1.0, 50.0, 4.0
    core.set_mode('identification', excitation={'type': 'sweep', 'joint': 'joint_1',
                                                'amplitude': amp, 'f_start': f0, 'f_end': f1,
                                                'duration': dur})
    np.testing.assert_allclose(core.start_posture(), p.posture('identification'))
    during = []

    def look(c, n):
        if c.state == 'running' and n in (10, 4000):
            during.append(c.gains())

    res, _ = run_iteration(core, p, on_sample=look)
    assert res['status'] == 'ok', res['message']
    assert res['samples'] == int(round(dur / DT))
    t21 = identification_gains(0)
    assert len(during) == 2
    for g in during:
        for k in ('kp', 'kv', 'ki'):
            np.testing.assert_array_equal(g[k], t21[k])
    for k in ('kp', 'kv', 'ki'):                       # restored after the iteration
        np.testing.assert_array_equal(core.gains()[k], before[k])
    sig = res['signals']
    ex = sig['excitation']
    assert np.all(ex[:, 1:] == 0.0)
    assert 0.99 * amp < np.max(np.abs(ex[:, 0])) <= amp
    # a linear sweep f0 -> f1 over dur has (f0 + f1)/2 * dur cycles: count its zero crossings
    crossings = np.count_nonzero(np.diff(np.signbit(ex[:, 0])))
    assert abs(crossings - (f0 + f1) * dur) <= 2
    # joint 1 has no feedback (Kp = Kv = 0) and no gravity (vertical axis): its torque is the
    # injected excitation at the feedforward point plus the (zero) gravity feedforward
    np.testing.assert_allclose(sig['feedforward'][:, 0], 0.0, atol=1e-9)
    np.testing.assert_allclose(sig['torque'][:, 0], ex[:, 0], atol=1e-9)
    # the joint moved: rms motor excursion of the order amp / (J w^2) at the low frequencies
    assert np.std(sig['motor_position'][:, 0]) > 1e-3
    # the other joints held the identification posture
    dev = np.abs(sig['load_position'][:, 1:] - p.posture('identification')[1:])
    assert np.max(dev) < 0.01


def test_dob_mode_runs_the_arc_and_equals_the_cascade_when_ct_is_c(setup):
    p, model, traj = setup
    g = TABLE_3_1_INITIAL
    pid = ServoCore(p, model, DT, gains=g)
    pid.load_trajectory(traj, 'arc:joint_1')
    r_pid, _ = run_iteration(pid, p)
    dob = ServoCore(p, model, DT, gains=g)
    dob.load_trajectory(traj, 'arc:joint_1')
    dob.set_mode('dob', q_bandwidth=20.0)           # C_t = C: C_ue* = C (eq 4.3)
    r_dob, _ = run_iteration(dob, p)
    assert r_pid['status'] == r_dob['status'] == 'ok'
    assert r_dob['mode'] == 'dob'
    # eq 4.3 with C_t = C is the cascade for zero initial conditions (test_dob checks the
    # responses agree within 0.02 %).  Here the iteration starts with a motor-side error (the
    # reducer deflection G/k_j of the static start, 0.47 rad on the motor of joint 3), which the
    # cascade integrates through the velocity error from zero and the DOB realisation through
    # the position error: the start transients differ, by 1.7 % of the cost (measured)
    assert r_dob['metrics']['cost'] == pytest.approx(r_pid['metrics']['cost'], rel=5e-2)
    d = r_dob['signals']['torque'] - r_pid['signals']['torque']
    rel = np.sqrt(np.mean(d ** 2, axis=0) / np.mean(r_pid['signals']['torque'] ** 2, axis=0))
    assert np.all(rel[:3] < 0.01), rel             # the big joints: torques within 1 % rms
    # a tuned C_t (Table 3.1 final) inside the framework also runs to the end
    f = TABLE_3_1_FINAL
    dob.set_gains(f['kp'], f['kv'], f['ki'])
    np.testing.assert_array_equal(dob.controller.gains['kv'], f['kv'])
    r_t, _ = run_iteration(dob, p)
    assert r_t['status'] == 'ok', r_t['message']
    assert r_t['metrics']['cost'] != r_dob['metrics']['cost']


def test_bad_input_raises_and_changes_nothing(setup):
    p, model, traj = setup
    g = TABLE_3_1_INITIAL
    core = ServoCore(p, model, DT, gains=g)
    core.load_trajectory(traj, 'arc:joint_1')

    def unchanged():
        for k in ('kp', 'kv', 'ki'):
            np.testing.assert_array_equal(core.gains()[k], g[k])

    bad = [(np.r_[np.nan, g['kp'][1:]], g['kv'], g['ki'], 'finite'),
           (g['kp'], np.r_[g['kv'][:5], np.inf], g['ki'], 'finite'),
           (g['kp'], g['kv'], np.r_[-0.1, g['ki'][1:]], '>= 0'),
           (g['kp'][:5], g['kv'], g['ki'], '6 elements')]
    for kp, kv, ki, msg in bad:
        with pytest.raises(ValueError, match=msg):
            core.set_gains(kp, kv, ki)
        with pytest.raises(ValueError, match=msg):
            core.set_gains(kp, kv, ki, force=True)
        unchanged()
    # Kp = Ki = 0 on joint 1 (the Table 2.1 row) is refused as marginally stable
    t21 = identification_gains(0)
    with pytest.raises(ValueError, match='marginally stable'):
        core.set_gains(t21['kp'], t21['kv'], t21['ki'])
    unchanged()
    with pytest.raises(ValueError, match='unknown mode'):
        core.set_mode('pd')
    assert core.mode == 'pid'
    with pytest.raises(ValueError, match='amplitude'):
        core.set_mode('identification', excitation={'type': 'sweep', 'joint': 'joint_1',
                                                    'amplitude': 1e6, 'f_start': 1,
                                                    'f_end': 50, 'duration': 1})
    with pytest.raises(ValueError, match='f_end'):
        core.set_mode('identification', excitation={'type': 'sweep', 'joint': 'joint_1',
                                                    'amplitude': 1.0, 'f_start': 1,
                                                    'duration': 1})
    with pytest.raises(ValueError, match='joint_7'):
        core.set_mode('identification', excitation={'type': 'sweep', 'joint': 'joint_7',
                                                    'amplitude': 1.0, 'f_start': 1,
                                                    'f_end': 50, 'duration': 1})
    assert core.mode == 'pid' and core.task.name == 'arc:joint_1'
    # while running: no trajectory, mode or gain change; the iteration goes on undisturbed
    robot = FlexibleJointRobot(p, dt=DT, q0=core.start_posture())
    enc = MotorEncoders(p)
    enc.reset(robot.theta)
    core.arm()
    for _ in range(5):
        robot.step(core.update(*enc.read(robot.theta, DT), robot.q), DT)
    assert core.state == 'running'
    with pytest.raises(ValueError, match='running'):
        core.load_trajectory(traj, 'again')
    with pytest.raises(ValueError, match='running'):
        core.set_mode('dob')
    with pytest.raises(ValueError, match='running'):
        core.set_gains(g['kp'], g['kv'], g['ki'])
    with pytest.raises(ValueError, match='already running'):
        core.arm()
    assert core.state == 'running' and core.mode == 'pid'
    unchanged()
    core.abort()
    assert core.state == 'idle' and core.result()['status'] == 'aborted'


def _feed(core, theta, q_load, n):
    """n samples of a fixed measurement (motor position theta, at rest, load position q_load)."""
    for _ in range(n):
        core.update(theta, np.zeros(6), q_load)
        if core.state == 'idle':
            break


def test_sustained_saturation_aborts_after_its_time(setup):
    p, model, traj = setup
    core = ServoCore(p, model, DT, abort_error=10.0, abort_saturation_time=0.05)
    core.load_trajectory(traj, 'arc:joint_1')
    core.arm()
    theta = core.task.theta_ref[0].copy()
    q = core.task.traj.q[0].copy()
    core.update(theta, np.zeros(6), q)                      # at the start: running
    assert core.state == 'running'
    theta[2] -= 0.5 * p.gear_ratio[2]                      # joint_3 0.5 rad behind: saturates
    n_sat = int(round(0.05 / DT))
    _feed(core, theta, q, n_sat - 2)
    assert core.state == 'running'                          # not yet: 0.05 s not reached
    _feed(core, theta, q, 10)
    assert core.status == 'unstable', core.message
    assert 'joint_3 torque saturated for 0.05 s' in core.message
    assert abs(core.n_run - n_sat) <= 2


def test_a_load_position_beyond_its_limit_aborts_as_limit(setup):
    p, model, traj = setup
    core = ServoCore(p, model, DT)
    core.load_trajectory(traj, 'arc:joint_1')
    core.arm()
    theta = core.task.theta_ref[0].copy()
    q = core.task.traj.q[0].copy()
    _feed(core, theta, q, 20)
    assert core.state == 'running'
    q[4] = p.position_lower[4] - 1e-6                       # joint_5 just past its lower stop
    _feed(core, theta, q, 1)
    assert core.status == 'limit', core.message
    assert core.n_run == 21


def test_a_load_held_exactly_on_its_stop_aborts_as_limit(setup):
    # the sim's hard stop clamps the load exactly at the limit: that is reaching it
    p, model, traj = setup
    core = ServoCore(p, model, DT)
    core.load_trajectory(traj, 'arc:joint_1')
    core.arm()
    theta = core.task.theta_ref[0].copy()
    q = core.task.traj.q[0].copy()
    _feed(core, theta, q, 20)
    q[0] = p.position_upper[0] - 1e-6                       # close, not on it: runs on
    _feed(core, theta, q, 1)
    assert core.state == 'running', core.message
    q[0] = p.position_upper[0]                              # on the stop
    _feed(core, theta, q, 1)
    assert core.status == 'limit', core.message


def test_ground_truth_arriving_on_its_own_is_recorded_by_stamp(setup):
    """The load joint states of a separate sim come after the encoders (record_load): the
    result equals that of the same samples handed over with the encoders."""
    p, model, traj = setup
    dt_ns = int(round(DT * 1e9))
    robot = FlexibleJointRobot(p, dt=DT, q0=traj.q[0])
    enc = MotorEncoders(p)
    enc.reset(robot.theta)
    stream = []                                   # (stamp, theta, dtheta, q) of each sample
    k = 0
    ref = ServoCore(p, model, DT)
    ref.load_trajectory(traj, 'arc:joint_1')
    ref.arm(wait_for_stamp=True)
    ref.start_at(5 * dt_ns)
    while k == 0 or ref.state != 'idle':
        theta, dtheta = enc.read(robot.theta, DT)
        stream.append((k * dt_ns, theta.copy(), dtheta.copy(), robot.q.copy()))
        u = ref.update(theta, dtheta, robot.q, k * dt_ns)
        robot.step(u, DT)
        k += 1
    expected = ref.result()
    assert expected['status'] == 'ok'
    # the same samples, ground truth apart: one sample late, the first ones early (while armed)
    core = ServoCore(p, model, DT)
    core.load_trajectory(traj, 'arc:joint_1')
    core.arm(wait_for_stamp=True)
    for stamp, _, _, q in stream[:8]:
        core.record_load(stamp, q)                # before their encoders: kept while armed
    core.start_at(5 * dt_ns)
    for n, (stamp, theta, dtheta, q) in enumerate(stream):
        core.update(theta, dtheta, None, stamp)
        if n - 1 >= 8:
            core.record_load(*stream[n - 1][::3])
    assert not core.load_complete()
    core.record_load(stream[-1][0], stream[-1][3])
    assert core.load_complete()
    got = core.result()
    assert got['status'] == 'ok' and got['samples'] == expected['samples']
    for key in ('cost', 'load_rms', 'load_max', 'motor_rms'):
        np.testing.assert_array_equal(got['metrics'][key], expected['metrics'][key])


def test_ground_truth_missing_gives_nan_load_norms_and_a_late_limit_aborts(setup):
    p, model, traj = setup
    dt_ns = int(round(DT * 1e9))
    core = ServoCore(p, model, DT)
    core.load_trajectory(traj, 'arc:joint_1')
    core.arm(wait_for_stamp=True)
    core.start_at(0)
    theta = core.task.theta_ref[0].copy()
    q = core.task.traj.q[0].copy()
    for k in range(30):
        core.update(theta, np.zeros(6), None, k * dt_ns)
    core.record_load(3 * dt_ns, q)
    core.record_load(3 * dt_ns + 1, q)            # not a sample stamp: ignored
    core.abort('aborted', 'test')
    m = core.result()['metrics']
    assert np.isnan(m['load_rms']).all() and np.isfinite(m['cost'])
    # a ground-truth sample beyond a limit ends a running iteration as 'limit'
    core.arm(wait_for_stamp=True)
    core.start_at(100 * dt_ns)
    for k in range(100, 110):
        core.update(theta, np.zeros(6), None, k * dt_ns)
    bad = q.copy()
    bad[2] = p.position_upper[2] + 1e-3
    core.record_load(104 * dt_ns, bad)
    assert core.status == 'limit' and 'joint_3' in core.message, core.message


# ---------------------------------------------------------------- servo inputs for shaping (ch. 5)
def _step(p, model, **kw):
    return make_task('step:joint_1', model=model, start_q=p.posture('home'), dt=DT,
                     position_lower=p.position_lower, position_upper=p.position_upper,
                     velocity_limit=p.velocity_limit, **kw)


def test_motor_reference_and_added_feedforward_are_validated_and_change_nothing(setup):
    from flexbot_control.servo_core import AddedFeedforward, MotorReference
    p, model, _ = setup
    core = ServoCore(p, model, DT)
    traj = _step(p, model)
    T = len(traj)
    good = core.load_trajectory(traj, 'step')
    th = traj.q[:, :1] * p.gear_ratio[0]
    bad = [
        (MotorReference(('joint_1',), th[:-1]), None, 'expected 5201 samples x 1'),
        (MotorReference(('joint_9',), th), None, 'unknown joint'),
        (MotorReference(('joint_1', 'joint_1'), np.c_[th, th]), None, 'named twice'),
        (MotorReference(('joint_1',), np.where(np.arange(T)[:, None] == 7, np.nan, th)), None,
         'not finite at sample 7'),
        (MotorReference(('joint_1',), th + p.gear_ratio[0] * 3.0), None,
         r'leaves \[-2.967100, 2.967100\] by'),
        (MotorReference(('joint_1',), th * 20), None, 'velocity .* exceeds 2.879800 rad/s by'),
        (None, AddedFeedforward(('joint_1',), np.full((T, 1), 1e4)), 'beyond its torque limit'),
        (None, AddedFeedforward(('joint_1',), np.full((T, 1), np.inf)), 'not finite'),
        (None, AddedFeedforward(('joint_2',), np.zeros(T - 1)), 'values, expected'),
    ]
    for mref, ff, msg in bad:
        with pytest.raises(ValueError, match=msg):
            core.install_task(core.prepare_trajectory(traj, 'bad', motor_reference=mref,
                                                      feedforward=ff))
        assert core.task is good
    # N q as the motor reference and zero added torque give the task as loaded without them
    same = core.prepare_trajectory(traj, 'same', motor_reference=MotorReference(
        (0,), th, traj.dq[:, :1] * p.gear_ratio[0], traj.ddq[:, :1] * p.gear_ratio[0]),
        feedforward=AddedFeedforward(('joint_1',), np.zeros((T, 1))))
    np.testing.assert_allclose(same.theta_ref, good.theta_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(same.u_ff, good.u_ff, rtol=0, atol=1e-9)
    # an added torque lands in u_ff as given (after the hold-interval mean of the RNE part)
    tau = np.sin(np.arange(T) * DT)[:, None]
    plus = core.prepare_trajectory(traj, 'plus', feedforward=AddedFeedforward((0,), tau))
    np.testing.assert_allclose(plus.u_ff[:, 0] - good.u_ff[:, 0], tau[:, 0], atol=1e-12)
    np.testing.assert_array_equal(plus.u_ff[:, 1:], good.u_ff[:, 1:])


def test_a_modified_motor_reference_is_run_and_judged_against_the_desired_load(setup):
    """theta*_m = N (q + J_l q'' / k): the feedforward follows from theta*/N; the result's load
    reference stays the desired q (so a shaped run is judged against what the user wanted)."""
    from flexbot_control.servo_core import MotorReference
    p, model, _ = setup
    core = ServoCore(p, model, DT)
    traj = _step(p, model)
    core.load_trajectory(traj, 'step')
    plain, _ = run_iteration(core, p)
    Jl, k, N = 16.6, p.joint_stiffness[0], p.gear_ratio[0]
    q_star = traj.q[:, 0] + Jl * traj.ddq[:, 0] / k
    core.install_task(core.prepare_trajectory(traj, 'shaped', motor_reference=MotorReference(
        ('joint_1',), (N * q_star)[:, None])))
    assert core.task.meta['motor_reference_joints'] == ['joint_1']
    np.testing.assert_allclose(core.task.theta_ref[:, 0], N * q_star)
    np.testing.assert_array_equal(core.task.theta_ref[:, 1:], traj.q[:, 1:] * p.gear_ratio[1:])
    shaped, _ = run_iteration(core, p)
    assert shaped['status'] == 'ok'
    s = shaped['signals']
    np.testing.assert_array_equal(s['load_position_ref'], traj.q)
    np.testing.assert_allclose(s['motor_position_ref'][:, 0], N * q_star)
    e0 = np.linalg.norm(plain['signals']['load_position'][:, 0] - traj.q[:, 0])
    e1 = np.linalg.norm(s['load_position'][:, 0] - traj.q[:, 0])
    assert shaped['metrics']['load_rms'][0] == pytest.approx(e1 / np.sqrt(len(traj)), rel=1e-6)
    assert e1 < 0.95 * e0, (e0, e1)         # the quasi-static deflection alone: -14 %
