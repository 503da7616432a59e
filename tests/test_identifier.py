"""The identifier node (flexbot_tuning.identifier_node) on the composed stack, in process.

A short sweep and a step through the action /flexbot/identification/identify, judged against
the simulator's truth (eq 2.7 at the posture; allowed here, in a test); a recorded run
identified again from its bag gives the live numbers; bad goals end with the reason and leave
the servo as it was; cancel stops after the current block; a joint driven to its limit aborts
with the brakes on and the node stays up.
"""
import math
import threading
import time

import numpy as np
import pytest
from flexbot_msgs.action import Identify
from flexbot_msgs.srv import GetGains

from harness import InProcessGraph, allocate_domain_id


class IdStack:
    """Stack (sim, servo, recorder) + identifier node + an action client, in one context."""

    def __init__(self, tmp_path):
        import rclpy
        from rclpy.action import ActionClient
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.parameter import Parameter

        from flexbot_control.servo_node import spin_supervisor
        from flexbot_control.stack import build_stack
        from flexbot_tuning.identifier_node import ACTION, IdentifierNode
        self.graph = InProcessGraph(allocate_domain_id())
        self.sup_exec = self.exec = None
        try:
            nodes, self.sup = build_stack(self.graph.context, with_recorder=True)
            for n in nodes:
                self.graph.add(n)
            self.sup_exec, _ = spin_supervisor(self.sup, self.graph.context)
            self.graph.nodes.insert(0, self.sup)
            self.ident = IdentifierNode(context=self.graph.context, parameter_overrides=[
                Parameter('record_dir', value=str(tmp_path / 'rec')),
                Parameter('block_duration', value=5.0)])
            self.client_node = rclpy.create_node('id_test_client', context=self.graph.context)
            from flexbot_msgs.msg import SimStatus
            self.sim_status = []            # (monotonic time, SimStatus) as they arrive
            self.client_node.create_subscription(
                SimStatus, '/flexbot/sim/status',
                lambda m: self.sim_status.append((time.monotonic(), m)), 10)
            self.exec = MultiThreadedExecutor(num_threads=4, context=self.graph.context)
            self.exec.add_node(self.ident)
            self.exec.add_node(self.client_node)
            self._th = threading.Thread(target=self.exec.spin, daemon=True)
            self._th.start()
            self.action = ActionClient(self.client_node, Identify, ACTION)
            assert self.action.wait_for_server(timeout_sec=10.0)
        except Exception:
            self.close()
            raise

    def send(self, timeout=300.0, cancel_after_feedback=None, **fields):
        goal = Identify.Goal(**fields)
        feedback = []

        def on_fb(msg):
            feedback.append(msg.feedback)
        fut = self.action.send_goal_async(goal, feedback_callback=on_fb)
        end = time.monotonic() + 30
        while not fut.done():
            assert time.monotonic() < end, 'goal not answered'
            time.sleep(0.02)
        gh = fut.result()
        assert gh.accepted
        rf = gh.get_result_async()
        end = time.monotonic() + timeout
        cancelled = False
        while not rf.done():
            assert time.monotonic() < end, 'no result'
            if cancel_after_feedback is not None and not cancelled and \
                    len(feedback) >= cancel_after_feedback:
                gh.cancel_goal_async()
                cancelled = True
            time.sleep(0.02)
        return rf.result().result, rf.result().status, feedback

    def gains(self):
        cli = self.client_node.create_client(GetGains, '/flexbot/servo/get_gains')
        assert cli.wait_for_service(timeout_sec=5.0)
        f = cli.call_async(GetGains.Request())
        end = time.monotonic() + 10
        while not f.done():
            assert time.monotonic() < end
            time.sleep(0.01)
        return [(g.name, g.kp, g.kv, g.ki) for g in f.result().gains]

    def close(self):
        if self.exec is not None:
            self.exec.shutdown(timeout_sec=2.0)
            self.ident.destroy_node()
            self.client_node.destroy_node()
        if self.sup_exec is not None:
            self.sup_exec.shutdown(timeout_sec=2.0)
        self.graph.close()


@pytest.fixture(scope='module')
def idstack(tmp_path_factory):
    s = IdStack(tmp_path_factory.mktemp('ident'))
    yield s
    s.close()


def truth_two_mass(j):
    from flexbot_description.linearize import antiresonance_resonance, two_mass_parameters
    from flexbot_sim.truth import load_truth_params
    tm = two_mass_parameters(load_truth_params(), j)          # identification posture
    return tm, antiresonance_resonance(tm)


def test_bad_goals_are_refused_and_change_nothing(idstack):
    before = idstack.gains()
    cases = [
        (dict(joint='joint_9', method='sweep'), 'unknown joint'),
        (dict(joint='joint_1', method='wobble'), 'unknown method'),
        (dict(joint='joint_1', method='sweep', f_start=20.0, f_end=10.0), 'below f_end'),
        (dict(joint='joint_1', method='sweep', f_start=1.0, f_end=600.0), 'quarter'),
        (dict(joint='joint_4', method='sweep', amplitude=50.0), 'torque limit'),
        (dict(joint='joint_1', method='sweep', duration=-1.0), 'duration'),
        (dict(joint='joint_1', method='sine_by_sine', frequencies=[5.0], dwell=-1.0), 'dwell'),
        (dict(joint='joint_1', method='sine_by_sine'), 'frequency list is empty'),
        (dict(from_bag='/nonexistent/run.mcap'), 'bag refused'),
    ]
    for fields, why in cases:
        r, status, fb = idstack.send(**fields)
        assert not r.success, fields
        assert why in r.message, (fields, r.message)
        assert fb == []
    assert idstack.gains() == before


def test_short_sweep_matches_truth_and_bag(idstack, tmp_path):
    before = idstack.gains()
    r, status, fb = idstack.send(joint='joint_1', method='sweep', f_start=4.0, f_end=30.0,
                                 duration=10.0, record=True, plot_dir=str(tmp_path / 'plots'))
    assert r.success, r.message
    assert [f.block for f in fb] == [1, 2] and fb[-1].progress == pytest.approx(1.0)
    tm, (f_ar, f_r) = truth_two_mass(0)
    assert r.antiresonance[0] == pytest.approx(f_ar, rel=0.03)
    assert r.resonance[0] == pytest.approx(f_r, rel=0.03)
    kj = r.parameter_values[r.parameter_names.index('k_j')]
    assert kj == pytest.approx(tm.kj, rel=0.08)
    assert len(r.frequencies) == len(r.open_loop_magnitude) == len(r.coherence) > 50
    assert all(p.endswith('.png') for p in r.plot_paths) and r.plot_paths
    assert r.record_path.endswith('.mcap')
    assert idstack.gains() == before
    # offline: the same estimate from the record
    r2, _, _ = idstack.send(from_bag=r.record_path)
    assert r2.success, r2.message
    np.testing.assert_allclose(r2.frequencies, r.frequencies)
    np.testing.assert_allclose(r2.open_loop_magnitude, r.open_loop_magnitude, atol=1e-9)
    np.testing.assert_allclose(r2.parameter_values, r.parameter_values, rtol=1e-6)
    # the load side came from the IMU, not the ground truth: the record's transmissibility
    # from the IMU (as the node computes it) against the ground truth's (read here, in a test)
    assert 'motor+load' in r.message, r.message
    check_imu_transmissibility(r.record_path, 0, f_ar)


def check_imu_transmissibility(path, j, f_ar, db_tol=(0.1, 0.3), deg_tol=(2.0, 5.0)):
    """T = theta_l / theta_m from the IMU (identification.estimate_frf with imu_load at the
    posture the servo held) vs the H1 of the ground truth's theta_l over theta_m, per sweep
    block, below 0.8 x the antiresonance (the band it is fitted in) where both are coherent:
    median and 90th percentile of the error within ``db_tol`` and ``deg_tol``."""
    from flexbot_description.model import build_model
    from flexbot_description.params import load_robot_params
    from flexbot_tuning import frf
    from flexbot_tuning import identification as idf
    from flexbot_tuning.identification_bag import load_records
    recs, _, _ = load_records(path, idf.JOINT_NAMES[j], 'sweep')
    imu = idf.imu_load(build_model(load_robot_params()),
                       recs[0].signals['load_position_ref'][0], j)
    est = idf.estimate_frf(recs, j, 'sweep', imu=imu)
    assert est.T is not None
    f_gt, T_gt, c_gt = [], [], []
    for rec in recs:
        u = rec.signals['excitation'][:, j]
        lo, hi = idf._excited_band(u, rec.dt)
        nper = min(int(round(1.0 / (idf.DEFAULT_RESOLUTION * rec.dt))), u.size // 2)
        F = frf.h1_frf(u, np.column_stack([rec.signals['motor_position'][:, j],
                                           rec.signals['load_position'][:, j]]), rec.dt,
                       nperseg=nper, band=(lo, hi))
        f_gt.append(F.f)
        T_gt.append(F.H[:, 1] / F.H[:, 0])
        c_gt.append(F.coherence.min(axis=1))
    f_gt, T_gt, c_gt = map(np.concatenate, (f_gt, T_gt, c_gt))
    i = np.abs(f_gt[None, :] - est.f[:, None]).argmin(axis=1)
    m = (est.f <= 0.8 * f_ar) & (est.T_coherence >= 0.9) & (c_gt[i] >= 0.9)
    assert np.count_nonzero(m) >= 4, np.count_nonzero(m)
    ratio = est.T[m] / T_gt[i][m]
    e_db = np.abs(20 * np.log10(np.abs(ratio)))
    e_deg = np.abs(np.degrees(np.angle(ratio)))
    assert np.median(e_db) < db_tol[0] and np.percentile(e_db, 90) < db_tol[1], e_db
    assert np.median(e_deg) < deg_tol[0] and np.percentile(e_deg, 90) < deg_tol[1], e_deg
    return e_db, e_deg


def test_j2_sweep_load_side_from_the_imu(idstack):
    """J2 at its folded posture, where the tool0 origin is 0.037 m from J2's axis and 0.74 m
    from J3's: the IMU's transmissibility (J2 and J3 solved together) against the ground
    truth's, and k_2 with it within 5 % (motor side alone: -6.4 % on a 60 s sweep).  Tolerances
    from the 60 s sweep of the README (median 0.2 dB / 4.5 deg, p90 0.7 dB / 9 deg)."""
    r, _, _ = idstack.send(joint='joint_2', method='sweep', f_start=2.0, f_end=30.0,
                           duration=30.0, record=True)
    assert r.success, r.message
    assert 'motor+load' in r.message, r.message
    from flexbot_description.linearize import antiresonance_resonance, two_mass_parameters
    from flexbot_description.params import load_robot_params
    from flexbot_sim.truth import load_truth_params
    from flexbot_tuning.identification import default_posture
    q, _ = default_posture(load_robot_params(), 1)             # the folded posture
    tm = two_mass_parameters(load_truth_params(), 1, q)
    f_ar, _ = antiresonance_resonance(tm)
    v = dict(zip(r.parameter_names, r.parameter_values))
    e_db, e_deg = check_imu_transmissibility(r.record_path, 1, f_ar, db_tol=(0.4, 1.2),
                                             deg_tol=(8.0, 15.0))
    assert v['k_j'] == pytest.approx(tm.kj, rel=0.05), r.message


def test_step_log_decrement(idstack):
    """The plain step (ilc_iterations 0) runs through the action and both sources give an
    estimate.  Under the Table 3.1 pid gains the motor is not held (eqs 5.5-5.6 as printed:
    k_j +29 %, d_j x7.5 from the IMU); the fit with the motor's measured motion gives k_j
    (measured +0.4 %, ground truth -1.7 %) but not d_j (-27 % / -40 %): the ILC step below is
    the one to use."""
    r, status, fb = idstack.send(joint='joint_1', method='step', ilc_iterations=0)
    assert r.success, r.message
    tm, _ = truth_two_mass(0)
    assert r.k_j == pytest.approx(tm.kj, rel=0.1)
    assert math.isfinite(r.d_j) and r.d_j > 0
    assert 'k_j_imu' in r.parameter_names and 'k_j_load_position' in r.parameter_names, \
        r.message
    assert r.k_j == r.parameter_values[r.parameter_names.index('k_j_imu')], r.message


def test_step_with_ilc(idstack):
    """The step with ILC (the action's default, sec 5.4; the shaper's routine): feedback per
    ILC iteration, k_1 from the IMU (the result's) and from the ground truth within 5 % of the
    truth (measured +1.15 / +1.14 %), d_1 from both within the target of 25 % (measured -3.2 /
    -3.3 %: the load's ODE driven by the motor's measured motion, the nominal D_l taken off;
    eqs 5.5-5.6 as printed, beside it, +26 %), gains restored."""
    before = idstack.gains()
    r, status, fb = idstack.send(joint='joint_1', method='step', ilc_iterations=12)
    assert r.success, r.message
    assert 'with ILC' in r.message and len(fb) >= 2
    tm, _ = truth_two_mass(0)
    v = dict(zip(r.parameter_names, r.parameter_values))
    # k_j, d_j are the IMU's (step_load_source imu); the load position's (ground truth) beside
    assert 'from the tool IMU' in r.message and r.k_j == v['k_j_imu'], r.message
    assert r.k_j == pytest.approx(tm.kj, rel=0.05), r.message
    assert v['k_j_load_position'] == pytest.approx(tm.kj, rel=0.05), r.message
    assert r.d_j == pytest.approx(tm.dj, rel=0.25), r.message
    assert v['d_j_load_position'] == pytest.approx(tm.dj, rel=0.25), r.message
    assert v['d_j_decay'] == pytest.approx(r.d_j + v['D_l'], rel=1e-9), r.message
    assert 'd_j_single_mass_imu' in v, r.message
    assert idstack.gains() == before


def test_cancel_stops_after_the_current_block(idstack):
    before = idstack.gains()
    r, status, fb = idstack.send(joint='joint_2', method='sine_by_sine',
                                 frequencies=[5.0, 6.0, 7.0, 8.0], dwell=0.5, settle=0.2,
                                 cancel_after_feedback=1)
    assert not r.success and 'cancelled after block' in r.message, r.message
    assert len(fb) < 4
    assert idstack.gains() == before


def test_limit_aborts_with_brakes_and_node_stays_up(idstack):
    """An experiment that drives J1 past the servo's 0.2 rad load-side error limit: a 1.5 Hz
    tone of 4 N m starts in sine phase and J1 (Kp = Kv = 0 in Table 2.1) drifts (predicted
    about 0.5 rad on the nominal model); the identifier's tone cap, which would lower the
    torque to 1 N m, is widened for this test through its tone_excursion parameter.  The servo
    ends the iteration 'unstable' with the brakes on (read back from the simulator's status,
    not from the identifier's message); the identifier reports it, restores the gains and
    serves the next goal, whose reset releases the brakes."""
    from rclpy.parameter import Parameter
    before = idstack.gains()
    idstack.ident.set_parameters([Parameter('tone_excursion', value=5.0)])
    try:
        r, status, fb = idstack.send(joint='joint_1', method='sine_by_sine', amplitude=4.0,
                                     frequencies=[1.5], dwell=6.0, settle=0.5)
    finally:
        idstack.ident.set_parameters([Parameter('tone_excursion', value=0.1)])
    assert not r.success
    assert 'unstable' in r.message and 'exceeds 0.2 rad' in r.message, r.message
    t_result = time.monotonic()
    end = t_result + 30.0
    while not [m for t, m in idstack.sim_status if t > t_result] and time.monotonic() < end:
        time.sleep(0.05)
    after = [m for t, m in idstack.sim_status if t > t_result]
    assert after, (f'no /flexbot/sim/status after the result ({len(idstack.sim_status)} '
                   f'before, the last {t_result - idstack.sim_status[-1][0]:.1f} s earlier)'
                   if idstack.sim_status else 'no /flexbot/sim/status at all')
    assert all(after[-1].brakes), after[-1].brakes
    assert idstack.gains() == before
    r, _, _ = idstack.send(joint='joint_9')
    assert not r.success and 'unknown joint' in r.message
    # with the cap the same goal runs through (1 N m instead of 4)
    r, _, fb = idstack.send(joint='joint_1', method='sine_by_sine', amplitude=4.0,
                            frequencies=[1.5], dwell=6.0, settle=0.5)
    assert [f.status for f in fb] == ['ok'], r.message
