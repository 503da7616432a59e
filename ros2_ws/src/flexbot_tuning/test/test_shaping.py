"""The shaping procedure (flexbot_tuning.shaping) on a linear stand-in servo whose load is the
single-mass model of eq 5.8 and whose motor error is e0 - P u (P: a closed loop of the ILC tests):
identification finds k_j, d_j, the modification removes the vibration, ZV/ZVD add their delay,
bad goals / limits / a diverging ILC are refused with the reason and the original task comes back.
The real robot (simulator through the servo's services) is tests/test_shaper.py's."""
import control
import numpy as np
import pytest
from scipy.signal import lfilter

from flexbot_control.tasks import step_task
from flexbot_description.model import build_model
from flexbot_description.params import load_robot_params
from flexbot_tuning.ilc import ILC, InverseLearning, QFilter, convergence_number
from flexbot_tuning.shaping import Goal, Load, Run, ServoPort, ShapingError, shape, task_windows
from flexbot_tuning.trajectory_modification import SingleMass, load_response

DT = 5e-4
PARAMS = load_robot_params()
MODEL = build_model(PARAMS)
LOOP = control.c2d(control.tf([(2 * np.pi * 20) ** 2],
                              [1, 2 * 0.3 * 2 * np.pi * 20, (2 * np.pi * 20) ** 2]), DT, 'zoh')
B = np.concatenate([[0.0], np.ravel(LOOP.num[0][0])])
A = np.ravel(LOOP.den[0][0])


def _nominal_loop():
    """The nominal closed loop from added torque to motor position that the procedure's ILC
    inverts (joint 1 at home, Table 3.1 initial gains) as (b, a) in z^-1."""
    from flexbot_description.linearize import two_mass_parameters
    from flexbot_tuning.ilc import nominal_plant
    tm = two_mass_parameters(PARAMS, 0, PARAMS.posture('home'))
    tf = control.ss2tf(nominal_plant(tm, 10.0, 0.23, 0.1, DT))
    num, den = np.ravel(tf.num[0][0]), np.ravel(tf.den[0][0])
    return np.r_[np.zeros(len(den) - len(num)), num] / den[0], den / den[0]


PB, PA = _nominal_loop()


class LinearPort(ServoPort):
    """Load of every joint = eq 5.8 of ``truth`` driven by its motor; motor = reference - (e0 - P
    u) with e0 a lag error of the reference and u the added feedforward (sign -1: diverges)."""
    dt = DT

    def __init__(self, kj=1.3e5, dj=380.0, sign=1.0, imu=True):
        self.kj, self.dj, self.sign, self.imu = kj, dj, sign, imu
        self.loads = []
        self.calls = 0
        self.imu_runs = 0

    def load(self, what: Load):
        self.loads.append(what)
        return 0

    def run(self):
        self.calls += 1
        w = self.loads[-1]
        if w.task:
            tr = step_task(w.task.split(':')[1], PARAMS.posture('home'), DT,
                           position_lower=PARAMS.position_lower,
                           position_upper=PARAMS.position_upper,
                           velocity_limit=PARAMS.velocity_limit)
            q = tr.q
        else:
            q = w.q
        N = PARAMS.gear_ratio
        ref = q * N
        for j, (th, _, _) in w.motor_reference.items():
            ref[:, j] = th
        motor = ref.copy()
        load = q.copy()
        import pinocchio as pin
        Jl = pin.crba(MODEL, MODEL.createData(), q[0])[0, 0]
        m = SingleMass(Jl, self.kj, self.dj, N[0])
        e0 = 0.002 * np.gradient(ref[:, 0], DT)           # a lag error [motor rad]
        u = w.feedforward.get(0, np.zeros(len(q)))
        motor[:, 0] = ref[:, 0] - (e0 - self.sign * lfilter(PB, PA, u))
        load[:, 0] = load_response(m, motor[:, 0], DT)
        imu = None
        if self.imu and self.record_imu:
            # the tool's specific force: J1's load acceleration along its lever (the column
            # of the tool0 Jacobian does not depend on J1's angle) plus a constant gravity
            self.imu_runs += 1
            from flexbot_tuning.identification import imu_direction
            u, r = imu_direction(MODEL, PARAMS.posture('home'), 0)
            acc = np.gradient(np.gradient(load[:, 0], DT), DT)
            imu = np.outer(acc, u * r) + np.array([0.0, 0.0, 9.81])
        return Run('ok', f'{len(q)} samples', DT, ref, motor, q, load, imu=imu)

    def gains(self):
        return {'kp': np.full(6, 10.0), 'kv': np.full(6, 0.23), 'ki': np.full(6, 0.1)}


def test_model_inverse_learning_converges_in_a_few_iterations():
    q = QFilter(40.0, DT, 2)
    L = InverseLearning((B, A), DT, 1.0, 1e-4)
    assert convergence_number((B, A), q, L).rho < 0.1
    e0 = 0.01 * np.exp(-((np.arange(3000) * DT - 0.5) / 0.08) ** 2)
    ilc = ILC(q, L, n=3000)
    for _ in range(4):
        ilc.update(e0 - lfilter(B, A, ilc.u))
    assert ilc.error_norms[-1] < 1e-3 * ilc.error_norms[0]


def test_identified_on_the_step_and_the_modification_removes_the_vibration():
    port = LinearPort()
    fb = []
    out = shape(port, PARAMS, MODEL, Goal(['joint_1'], task='step:joint_1', ilc_iterations=6),
                feedback=fb.append)
    # k_j, d_j from the IMU (the default load source), the load position's beside them
    ident = out.identified[0]
    assert ident.source == 'imu' and ident.step is ident.step_imu and port.imu_runs >= 6
    assert out.kj[0] == pytest.approx(1.3e5, rel=0.01)
    # the port's load has no load-side viscous friction; the estimate takes the nominal
    # model's D_l off the decay's damping (step_id: the decay holds d_j + D_l)
    assert ident.step.d_decay == pytest.approx(380.0, rel=0.05)
    assert out.dj[0] == pytest.approx(380.0 - PARAMS.load_damping[0], rel=0.05)
    assert ident.step_position.kj == pytest.approx(1.3e5, rel=0.01)
    assert [f.phase for f in fb].count('ilc') == 6 and fb[-1].phase == 'evaluate'
    assert out.identified[0].ilc_norms[-1] < 0.05 * out.identified[0].ilc_norms[0]
    # the motor's own lag error (no ILC on the shaped task) limits what the modification does
    assert out.reduction[0] > 25.0
    assert len(out.windows) == 2 and all(w[4] < 0 for w in out.windows)
    assert out.added_delay == 0.0
    assert port.loads[-1].task == 'step:joint_1' and not port.loads[-1].motor_reference
    # with the feedforward learned on the shaped task the model's vibration is gone
    both = shape(port, PARAMS, MODEL, Goal(['joint_1'], task='step:joint_1', k_j=out.kj,
                                           d_j=out.dj, ilc_iterations=6,
                                           learn_feedforward=True, apply=True))
    assert both.reduction[0] > 90.0
    assert port.loads[-1].motor_reference and port.loads[-1].feedforward     # applied


def test_zv_and_zvd_add_their_delay_and_are_judged_against_the_desired_trajectory():
    port = LinearPort()
    res = {}
    for method in ('zv', 'zvd'):
        res[method] = shape(port, PARAMS, MODEL, Goal(['joint_1'], task='step:joint_1',
                                                      k_j=[1.3e5], d_j=[380.0], method=method))
    assert res['zvd'].added_delay == pytest.approx(2 * res['zv'].added_delay, rel=1e-9)
    assert 0.03 < res['zv'].added_delay < 0.04          # half a period of ~14 Hz
    for out in res.values():
        # the error against their own (delayed) reference is smaller (the stand-in's motor lag
        # dominates it)...
        assert out.load_error_after_own[0] < out.load_error_before[0]
        # ...but against what the user wanted the delay counts
        assert out.load_error_after[0] > out.load_error_after_own[0]


def test_bad_goals_are_refused_before_the_servo_is_touched():
    port = LinearPort()
    bad = [(Goal([]), 'no joints'),
           (Goal(['joint_9'], task='step:joint_1'), 'unknown joint'),
           (Goal(['joint_1', 'joint_1'], task='square'), 'named twice'),
           (Goal(['joint_1'], task='step:joint_1', method='zvdd'), 'unknown method'),
           (Goal(['joint_1'], task='step:joint_1', k_j=[-1.0], d_j=[300.0]), 'k_j of joint_1'),
           (Goal(['joint_1'], task='step:joint_1', k_j=[1e5], d_j=[float('nan')]), 'd_j'),
           (Goal(['joint_1'], task='step:joint_1', k_j=[1e5], d_j=[0.0]), 'both'),
           (Goal(['joint_1'], task='step:joint_1', k_j=[1e5, 1e5], d_j=[1.0, 1.0]),
            'one value per joint'),
           (Goal(['joint_1'], task='step:joint_1', ilc_iterations=0), 'ilc_iterations'),
           (Goal(['joint_1'], task='step:joint_1', start_positions=[0.0] * 5),
            'start_positions')]
    for goal, msg in bad:
        with pytest.raises(ShapingError, match=msg):
            shape(port, PARAMS, MODEL, goal)
    assert port.calls == 0 and port.loads == []


def test_a_modification_beyond_the_velocity_limit_is_refused_by_how_much_and_restored():
    port = LinearPort()
    tr = step_task('joint_1', PARAMS.posture('home'), DT, rise_time=0.131,
                   velocity_limit=PARAMS.velocity_limit)
    with pytest.raises(ShapingError, match=r'velocity .* exceeds 2.879800 by [0-9.]+ rad/s'):
        shape(port, PARAMS, MODEL, Goal(['joint_1'], q=tr.q, dq=tr.dq, ddq=tr.ddq,
                                        k_j=[2e4], d_j=[50.0]))
    assert port.calls == 1                        # the unshaped run only
    assert port.loads[-1] is port.loads[0] and not port.loads[-1].motor_reference


def test_a_diverging_ilc_stops_and_the_original_task_comes_back():
    port = LinearPort(sign=-1.0)
    with pytest.raises(ShapingError, match='diverged.*original feedforward'):
        shape(port, PARAMS, MODEL, Goal(['joint_1'], task='step:joint_1', ilc_iterations=20))
    assert port.calls < 12
    assert port.loads[-1].task == 'step:joint_1' and not port.loads[-1].feedforward


def test_windows_split_at_each_start_of_a_move():
    dq = np.zeros((100, 6))
    dq[10:20, 0] = 1.0
    dq[50:60, 2] = 1.0
    assert task_windows(dq, [0, 2], 1.0) == [(0, 50), (50, 100)]
    assert task_windows(dq, [1], 1.0) == [(0, 100)]
    from flexbot_tuning.shaping import stop_windows
    assert stop_windows(dq, [0, 2], 1.0, min_length=5) == [(0, 10), (20, 50), (60, 100)]
    assert stop_windows(dq, [0], 0.01, min_length=0.3) == [(20, 100)]


def test_deflection_puts_the_motor_ahead_by_the_nominal_load_torque_over_k():
    # J2 and J3 at rest at the square's start, then a move of J3: the modified reference holds
    # the nominal gravity sag tau_g / k_j (+ the coupling torque of the move), nothing without
    import pinocchio as pin
    from flexbot_control.tasks import DEFAULT_SQUARE_START
    from flexbot_tuning.shaping import Procedure
    from flexbot_tuning.trajectory_modification import SingleMass
    tr = step_task('joint_3', DEFAULT_SQUARE_START, DT, position_lower=PARAMS.position_lower,
                   position_upper=PARAMS.position_upper, velocity_limit=PARAMS.velocity_limit)
    proc = Procedure(LinearPort(), PARAMS, MODEL)
    N = np.asarray(PARAMS.gear_ratio)
    k = {1: 5.4e5, 2: 3.3e4}
    models = {j: SingleMass(proc.jl(j, tr.q[0]), k[j], 200.0, N[j]) for j in k}
    with_d, *_ = proc.shaped_load('modification', [1, 2], models, tr.q, tr.dq, tr.ddq, True)
    plain, *_ = proc.shaped_load('modification', [1, 2], models, tr.q, tr.dq, tr.ddq, False)
    g0 = pin.computeGeneralizedGravity(MODEL, MODEL.createData(), tr.q[0])
    for j in k:
        offset = (with_d.motor_reference[j][0] - plain.motor_reference[j][0]) / N[j]
        assert offset[0] == pytest.approx(g0[j] / k[j], rel=1e-6)         # at rest: tau_g / k
        assert abs(g0[j] / k[j]) > 1e-4
        gl = pin.computeGeneralizedGravity(MODEL, MODEL.createData(), tr.q[-1])
        assert offset[-1] == pytest.approx(gl[j] / k[j], rel=1e-3)
    # the ZV/ZVD baselines are the shapers alone
    zv, *_ = proc.shaped_load('zv', [2], {2: models[2]}, tr.q, tr.dq, tr.ddq, True)
    assert not zv.motor_reference


def _ringing(t, t0, amp, f, zeta):
    x = np.clip(t - t0, 0.0, None)
    return np.where(t >= t0, amp * np.exp(-zeta * 2 * np.pi * f * x) * np.sin(2 * np.pi * f * x),
                    0.0)


def test_the_imu_shows_the_load_error_above_its_cut_off():
    # a load that rings behind a J1-J3 move (with a constant sag the IMU cannot see): the
    # specific force of tool0 at the true load motion, with an accelerometer bias, read back
    # as the load error of the three joints, equal to the true error above the cut-off
    import pinocchio as pin
    from flexbot_control.tasks import DEFAULT_SQUARE_START
    from flexbot_tuning.shaping import IMU_F_CUT, imu_load_error
    tr = step_task('joint_1', DEFAULT_SQUARE_START, DT, rise_time=0.3, hold=1.0, settle=2.0)
    qd, dqd, ddqd = tr.q, tr.dq, tr.ddq          # (the record ends at rest, as the tasks do)
    n = len(qd)
    t = np.arange(n) * DT
    e = np.zeros((n, 6))
    e[:, 0] = _ringing(t, 0.3, 2e-3, 10.0, 0.06) - _ringing(t, 1.6, 2e-3, 10.0, 0.06)
    e[:, 1] = 3e-4 * np.sin(2 * np.pi * 3.0 * t) * (t > 0.5) * (t < 2.5)
    e[:, 2] = _ringing(t, 0.3, -1e-3, 9.0, 0.05) + 3.4e-3          # + the sag
    de = np.gradient(e, DT, axis=0)
    dde = np.gradient(de, DT, axis=0)
    ql, dql, ddql = qd - e, dqd - de, ddqd - dde
    data = MODEL.createData()
    fid = MODEL.getFrameId('tool0')
    g = np.array(MODEL.gravity.linear)
    imu = np.empty((n, 3))
    for k in range(n):
        pin.forwardKinematics(MODEL, data, ql[k], dql[k], ddql[k])
        pin.updateFramePlacement(MODEL, data, fid)
        a = pin.getFrameClassicalAcceleration(MODEL, data, fid, pin.LOCAL).linear
        imu[k] = a - data.oMf[fid].rotation.T @ g
    imu += np.array([0.05, -0.03, 0.02])                            # bias [m/s^2]
    imu[3000:3003] = np.nan                                         # three samples lost
    tilt = qd.copy()
    tilt[:, 2] -= 3.4e-3                                 # the sag, as the procedure estimates it
    est = imu_load_error(MODEL, qd, dqd, ddqd, imu, [0, 1, 2], DT, q_tilt=tilt)
    assert est.shape == (n, 3) and np.all(np.isfinite(est))
    # the truth above the cut-off (same zero-phase weight, no sag)
    w = 2 * np.pi * np.fft.rfftfreq(n, DT)
    with np.errstate(divide='ignore'):
        wgt = np.where(w > 0, 1.0 / (1.0 + (2 * np.pi * IMU_F_CUT / w) ** 4), 0.0)
    hp = np.fft.irfft(np.fft.rfft(e[:, :3] - e[:1, :3], axis=0) * wgt[:, None], n=n, axis=0)
    for j in range(3):
        assert np.linalg.norm(est[:, j] - hp[:, j]) < 0.1 * np.linalg.norm(hp[:, j]), j
    # J1's ringing is all above the cut-off: the IMU's 2-norm is the truth's within 10 %
    assert np.linalg.norm(est[:, 0]) == pytest.approx(np.linalg.norm(e[:, 0]), rel=0.1)
    with pytest.raises(ValueError, match='imu must be'):
        imu_load_error(MODEL, qd, dqd, ddqd, imu[:, :2], [0], DT)
    with pytest.raises(ValueError, match='IMU samples'):
        imu_load_error(MODEL, qd, dqd, ddqd, np.full((n, 3), np.nan), [0], DT)


def test_above_cut_passes_the_band_and_removes_an_offset():
    # the reference the IMU's estimate is judged against: weight 1 / (1 + (f_c / f)^4)
    from flexbot_tuning.shaping import IMU_F_CUT, above_cut
    t = np.arange(40000) * DT                  # 20 s: whole periods of both sines
    x = np.column_stack([0.3 + np.sin(2 * np.pi * 10.0 * t), np.sin(2 * np.pi * 0.25 * t)])
    y = above_cut(x, DT)
    mid = slice(12000, 28000)                  # away from the padded ends
    assert np.std(y[mid, 0]) == pytest.approx(np.std(x[mid, 0]), rel=1e-3)
    assert abs(np.mean(y[mid, 0])) < 1e-3      # the offset is gone
    assert np.std(y[mid, 1]) == pytest.approx(np.std(x[mid, 1]) / (1 + (IMU_F_CUT / 0.25) ** 4),
                                              rel=0.05)
    with pytest.raises(ValueError, match='finite'):
        above_cut(np.full((10, 2), np.nan), DT)


def _specific_force(ql):
    """The tool IMU's noise-free specific force [m/s^2, tool frame] of the load motion ``ql``
    (T x 6) on the nominal model: the frame's classical acceleration minus gravity."""
    import pinocchio as pin
    dql = np.gradient(ql, DT, axis=0, edge_order=2)
    ddql = np.gradient(dql, DT, axis=0, edge_order=2)
    data = MODEL.createData()
    fid = MODEL.getFrameId('tool0')
    g = np.array(MODEL.gravity.linear)
    imu = np.empty((len(ql), 3))
    for k in range(len(ql)):
        pin.forwardKinematics(MODEL, data, ql[k], dql[k], ddql[k])
        pin.updateFramePlacement(MODEL, data, fid)
        imu[k] = (pin.getFrameClassicalAcceleration(MODEL, data, fid, pin.LOCAL).linear
                  - data.oMf[fid].rotation.T @ g)
    return imu


def test_the_imu_reads_j2_j3_on_the_square_with_the_wrist_lagging_its_reference():
    # the square (J1-J6 all move): every motor trails its reference (a first-order lag; J5's
    # 60 ms lag gives its motor error above 0.5 Hz ~2.5x J3's, as the sim's J5 at Table 3.1's
    # initial gains), the shaped joints' loads ring behind their motors (9.5 / 14 / 9 Hz modes)
    # and J3 sags.  The specific force of tool0 at that true load motion (pinocchio, noise-
    # free) read back with the encoders' theta_m / N: J1-J3 within 10 % of the true load error
    # above the cut-off.  Taking the wrist on its reference instead reads J5's acceleration as
    # J2 / J3 error (+65 / +28 % on this motion); counting the motor error twice in the
    # posture turns the specific force (with its 9.81 m/s^2 of gravity) by that error.
    from scipy.signal import cont2discrete
    from flexbot_control.tasks import DEFAULT_SQUARE_START, square_task
    from flexbot_tuning.shaping import above_cut, imu_load_error
    tr = square_task(MODEL, DEFAULT_SQUARE_START, DT)
    k0 = 200                                             # the procedure's lead-in at rest
    qd, dqd, ddqd = (np.vstack([np.repeat(a[:1], k0, axis=0) * w, a])
                     for a, w in ((tr.q, 1.0), (tr.dq, 0.0), (tr.ddq, 0.0)))
    n = len(qd)

    def lag(x, tau):                                     # backward-Euler first-order lag
        a = DT / (tau + DT)
        return lfilter([a], [1.0, a - 1.0], x - x[0]) + x[0]

    def mode(u, f, zeta):                                # 1 / (s^2 + 2 zeta w s + w^2)
        w = 2 * np.pi * f
        b, a, _ = cont2discrete(([1.0], [1.0, 2 * zeta * w, w * w]), DT, 'bilinear')
        return lfilter(np.ravel(b), np.ravel(a), u)

    qm = np.column_stack([lag(qd[:, j], tau) for j, tau in
                          enumerate((0.002, 0.002, 0.004, 0.01, 0.06, 0.01))])
    defl = np.zeros((n, 6))
    for j, (f, zeta) in enumerate(((9.5, 0.05), (14.0, 0.05), (9.0, 0.05))):
        defl[:, j] = mode(np.gradient(np.gradient(qm[:, j], DT), DT), f, zeta)
    sag = np.array([0.0, 0.0, 3.4e-3, 0.0, 0.0, 0.0])
    ql = qm - defl - sag
    imu = _specific_force(ql)
    truth = above_cut(qd - ql, DT)[:, :3]
    wrist = above_cut(qd - qm, DT)[:, 3:]
    assert np.linalg.norm(wrist[:, 1]) > 2 * np.linalg.norm(truth[:, 2])  # J5 lags most
    est = imu_load_error(MODEL, qd, dqd, ddqd, imu, [0, 1, 2], DT, q_tilt=qm - sag, q_motor=qm)
    for j in range(3):
        assert np.linalg.norm(est[:, j] - truth[:, j]) < 0.1 * np.linalg.norm(truth[:, j]), j
    # the same record without the encoders' motion (every joint on its reference): J2 and J3
    # read far too much; the motion above is one that tells the two apart
    old = imu_load_error(MODEL, qd, dqd, ddqd, imu, [0, 1, 2], DT, q_tilt=qm - sag)
    for j in (1, 2):
        assert np.linalg.norm(old[:, j]) > 1.2 * np.linalg.norm(truth[:, j]), j
    with pytest.raises(ValueError, match='q_motor'):
        imu_load_error(MODEL, qd, dqd, ddqd, imu, [0], DT, q_motor=qm[:, :5])


def test_a_j2_step_read_by_the_procedure_keeps_j3s_coupled_ringing_off_j2():
    # a J2 step at the square's start: J2's motor trails, J2's load rings at 14 Hz and J3's
    # load, its motor still, rings more at a coupled 9.5 Hz (as in the sim: J3 0.135 rad above
    # 0.5 Hz against J2's 0.055); the loads sag by the nominal tau_l / k_j.  The procedure's
    # IMU error of J2 (Procedure.imu_errors) within 10 % of J2's true error above the cut-off;
    # solved for J2 alone, J3's ringing is read as J2's (more than 1.5x).
    import pinocchio as pin
    from scipy.signal import cont2discrete
    from flexbot_control.feedforward import load_torques
    from flexbot_control.tasks import DEFAULT_SQUARE_START
    from flexbot_tuning.shaping import Procedure, above_cut, imu_load_error, imu_solved_joints
    assert imu_solved_joints([1]) == [1, 0, 2] and imu_solved_joints([0, 1, 2]) == [0, 1, 2]
    assert imu_solved_joints([4]) == [4]           # 4 unknowns on 3 axes: the shaped alone
    tr = step_task('joint_2', DEFAULT_SQUARE_START, DT, position_lower=PARAMS.position_lower,
                   position_upper=PARAMS.position_upper, velocity_limit=PARAMS.velocity_limit)
    k0 = 200
    qd, dqd, ddqd = (np.vstack([np.repeat(a[:1], k0, axis=0) * w, a])
                     for a, w in ((tr.q, 1.0), (tr.dq, 0.0), (tr.ddq, 0.0)))
    n = len(qd)

    def mode(u, f, zeta):
        w = 2 * np.pi * f
        b, a, _ = cont2discrete(([1.0], [1.0, 2 * zeta * w, w * w]), DT, 'bilinear')
        return lfilter(np.ravel(b), np.ravel(a), u)

    N = np.asarray(PARAMS.gear_ratio, float)
    k = np.asarray(PARAMS.joint_stiffness, float)
    qm = qd.copy()
    a = DT / (0.004 + DT)
    qm[:, 1] = lfilter([a], [1.0, a - 1.0], qd[:, 1] - qd[0, 1]) + qd[0, 1]
    acc = np.gradient(np.gradient(qm[:, 1], DT), DT)
    ql = qm - load_torques(MODEL, qd, dqd, ddqd) / k
    ql[:, 1] -= mode(acc, 14.0, 0.05)
    ql[:, 2] += 2.5 * mode(acc, 9.5, 0.05)
    imu = _specific_force(ql)
    truth = np.linalg.norm(above_cut(qd - ql, DT), axis=0)
    assert truth[2] > 2 * truth[1]                 # J3's coupled ringing is the larger
    run = Run('ok', '', DT, qd * N, qm * N, qd, ql, imu=imu)
    proc = Procedure(LinearPort(), PARAMS, MODEL)
    jl = pin.crba(MODEL, MODEL.createData(), qd[0])[1, 1]
    models = {1: SingleMass(jl, k[1], PARAMS.joint_damping[1], N[1])}
    before, after = proc.imu_errors([1], models, qd, dqd, ddqd, (run, run), n)
    assert before.shape == (1,) and before[0] == after[0]
    assert before[0] == pytest.approx(truth[1], rel=0.1)
    alone = imu_load_error(MODEL, qd, dqd, ddqd, imu, [1], DT,
                           q_tilt=qm - load_torques(MODEL, qd, dqd, ddqd) / k, q_motor=qm)
    assert np.linalg.norm(alone) > 1.5 * truth[1]


def test_the_step_load_source_decides_where_k_j_comes_from_and_a_missing_imu_is_an_error():
    """load_source 'imu' (default) on a port that records no IMU: refused, saying so (never
    the load position instead); 'load_position' then identifies from the load position."""
    port = LinearPort(imu=False)
    with pytest.raises(ShapingError, match='IMU'):
        shape(port, PARAMS, MODEL, Goal(['joint_1'], task='step:joint_1', ilc_iterations=3))
    out = shape(port, PARAMS, MODEL, Goal(['joint_1'], task='step:joint_1', ilc_iterations=6,
                                          load_source='load_position'))
    ident = out.identified[0]
    assert ident.source == 'load_position' and ident.step_imu is None and 'IMU' in \
        ident.imu_error
    assert out.kj[0] == pytest.approx(1.3e5, rel=0.01)
    with pytest.raises(ShapingError, match='load_source'):
        shape(port, PARAMS, MODEL, Goal(['joint_1'], task='step:joint_1', load_source='truth'))
