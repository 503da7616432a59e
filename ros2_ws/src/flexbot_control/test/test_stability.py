"""The servo's gain checks (flexbot_control.stability) on top of flexbot_description.linearize's closed
loop (whose poles are tested against the hand-expanded polynomial in flexbot_sim's
test_sim_closed_loop.py)."""

import numpy as np
import pytest

from flexbot_control.cascade import TABLE_3_1_FINAL, TABLE_3_1_INITIAL, identification_gains
from flexbot_control.stability import TwoMassJoint, check_gains_stable, is_stable
from flexbot_description.model import build_model
from flexbot_description.linearize import TwoMass, two_mass_parameters
from flexbot_description.params import load_robot_params

JM, JL, N, KJ, DJ, DM = 0.003, 60.0, 150.0, 1.5e5, 100.0, 0.01
JOINT = TwoMass(JM, JL, N, KJ, DJ, DM)
DT = 0.5e-3


@pytest.fixture(scope='module')
def robot():
    p = load_robot_params()
    return p, build_model(p)


def test_two_mass_joint_is_the_sim_model_positionally():
    j = TwoMassJoint(JM, JL, N, KJ, DJ, DM)          # the servo node's call
    assert j == JOINT and j.Jl == JL and j.dm == DM


@pytest.mark.parametrize('table', [TABLE_3_1_INITIAL, TABLE_3_1_FINAL])
@pytest.mark.parametrize('j', range(6))
def test_table_3_1_gains_are_stable(table, j):
    kp, kv, ki = table['kp'][j], table['kv'][j], table['ki'][j]
    ok, worst, reason = is_stable(kp, kv, ki, JOINT)
    assert ok and worst < 0 and reason.startswith('stable'), reason
    for delay in (0, 1):
        for velocity in ('difference', 'measured'):
            ok, worst, reason = is_stable(kp, kv, ki, JOINT, dt=DT, delay_samples=delay,
                                          velocity=velocity)
            assert ok and worst < 1.0, reason


def test_destabilising_gains_are_reported_with_the_pole():
    # a huge Kv cannot be realised at 2 kHz: Kv dt / Jm = 8 >> 2
    ok, worst, reason = is_stable(10.0, 50.0, 0.1, JOINT, dt=DT)
    assert not ok and worst > 1.0 and reason.startswith('unstable') and '|z|' in reason
    # a large Ki breaks the slow loop (Routh on J s^3 + (D+Kv) s^2 + (Kp Kv + Ki) s + Kp Ki)
    ok, worst, reason = is_stable(15.0, 0.0005, 0.5, JOINT)
    assert not ok and worst > 0 and 'Hz' in reason


def test_bad_input_gives_a_verdict_not_an_exception():
    for args, word in (((np.nan, 0.1, 0.1, JOINT), 'finite'),
                       ((10.0, -0.2, 0.1, JOINT), '>= 0'),
                       ((10.0, 0.2, 0.1, 'joint_1'), 'TwoMass')):
        ok, worst, reason = is_stable(*args)
        assert not ok and np.isnan(worst) and word in reason, reason
    ok, worst, reason = is_stable(10.0, 0.2, 0.1, JOINT, dt=DT, velocity='guess')
    assert not ok and 'velocity' in reason


def test_check_gains_stable_accepts_the_dissertation_gains(robot):
    p, model = robot
    qs = np.array([p.posture(n) for n in ('home', 'identification', 'zero')])
    for g in (TABLE_3_1_INITIAL, TABLE_3_1_FINAL):
        assert check_gains_stable(p, model, g['kp'], g['kv'], g['ki'], qs, DT) == (True, [])
    # Table 2.1 rows: the holding gains are stable; the joint under test (Kp = Ki = 0, and for
    # J1, J4-J6 also Kv = 0) leaves its position uncontrolled: marginal, refused with a note
    for row in range(6):
        g = identification_gains(row)
        ok, reasons = check_gains_stable(p, model, g['kp'], g['kv'], g['ki'],
                                         p.posture('identification'), DT)
        if g['kp'][row] == 0.0:
            assert not ok and len(reasons) == 1, reasons
            assert reasons[0].startswith(f'joint_{row + 1} ')
            assert 'marginally stable' in reasons[0] and 'Table 2.1' in reasons[0]
        else:                       # rows J2 (Kp 5) and J3 (Kp 2) keep a position loop
            assert ok, reasons


def test_check_gains_stable_names_the_joint_and_the_posture(robot):
    """Routh's criterion of the rigid slow loop, (D + Kv)(Kp Kv + Ki) > J Kp Ki with
    J = J_m + J_l/N^2 (eqs 2.12, 3.17), gives a Ki that joint 1 tolerates at 'home' (arm folded,
    small J_l) but not at 'identification' (arm stretched): only a check at both postures
    refuses it, and it names the posture."""
    p, model = robot
    home, ident = p.posture('home'), p.posture('identification')
    kp, kv = 10.0, 0.01

    def ki_crit(q):
        tm = two_mass_parameters(p, 0, q, model=model)
        J, D = tm.reduced_inertia, tm.dm
        return (D + kv) * kp * kv / (J * kp - (D + kv))

    lo, hi = ki_crit(ident), ki_crit(home)
    assert lo < 0.8 * hi
    g = {k: v.copy() for k, v in TABLE_3_1_INITIAL.items()}
    g['kp'][0], g['kv'][0], g['ki'][0] = kp, kv, 0.5 * (lo + hi)
    assert check_gains_stable(p, model, g['kp'], g['kv'], g['ki'], home, DT) == (True, [])
    ok, reasons = check_gains_stable(p, model, g['kp'], g['kv'], g['ki'],
                                     np.array([home, ident]), DT)
    assert not ok and len(reasons) == 1
    assert reasons[0].startswith('joint_1 ') and 'unstable' in reasons[0]
    assert np.array2string(ident, precision=3, separator=', ') in reasons[0]
    # and the other way round, beyond the limit at both postures
    g['ki'][0] = 2 * hi
    ok, reasons = check_gains_stable(p, model, g['kp'], g['kv'], g['ki'], home, DT)
    assert not ok and reasons[0].startswith('joint_1 ')


def test_lockstep_loop_model_is_zoh_without_delay(robot):
    """The default (delay 0) accepts a Kv the one-sample-delay model refuses: on the wrist the
    limits are ~2 J_m/dt and ~J_m/dt."""
    p, model = robot
    g = {k: v.copy() for k, v in TABLE_3_1_INITIAL.items()}
    g['kv'][3] = 1.5 * p.motor_inertia[3] / DT
    q = p.posture('home')
    assert check_gains_stable(p, model, g['kp'], g['kv'], g['ki'], q, DT)[0]
    ok, reasons = check_gains_stable(p, model, g['kp'], g['kv'], g['ki'], q, DT,
                                     delay_samples=1)
    assert not ok and reasons[0].startswith('joint_4 ')


def test_check_gains_stable_refuses_bad_input(robot):
    p, model = robot
    g = TABLE_3_1_INITIAL
    q = p.posture('home')
    cases = [((np.r_[np.nan, g['kp'][1:]], g['kv'], g['ki'], q, DT), 'finite'),
             ((g['kp'], -g['kv'], g['ki'], q, DT), '>= 0'),
             ((g['kp'][:5], g['kv'], g['ki'], q, DT), 'elements'),
             ((g['kp'], g['kv'], g['ki'], q[:5], DT), 'shape'),
             ((g['kp'], g['kv'], g['ki'], np.r_[q[:5], np.inf], DT), 'finite'),
             ((g['kp'], g['kv'], g['ki'], q, 0.0), 'dt')]
    for args, word in cases:
        with pytest.raises(ValueError, match=word):
            check_gains_stable(p, model, *args)
    with pytest.raises(ValueError, match='delay'):
        check_gains_stable(p, model, g['kp'], g['kv'], g['ki'], q, DT, delay_samples=-1)
    with pytest.raises(ValueError, match='velocity'):
        check_gains_stable(p, model, g['kp'], g['kv'], g['ki'], q, DT, velocity='guess')
