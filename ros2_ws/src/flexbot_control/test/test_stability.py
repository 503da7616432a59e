"""The servo's gain checks (flexbot_control.stability) on top of flexbot_description.linearize's closed
loop (whose poles are tested against the hand-expanded polynomial in flexbot_sim's
test_sim_closed_loop.py)."""

import numpy as np
import pytest

from flexbot_control.cascade import TABLE_3_1_FINAL, TABLE_3_1_INITIAL, identification_gains
from flexbot_control.stability import (TwoMassJoint, check_gains_stable, is_stable,
                                       sampled_loop_matrix, sampled_report)
from flexbot_description.model import build_model
from flexbot_description.linearize import (TwoMass, closed_loop_poles, stability_report,
                                           two_mass_parameters)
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


# ---- the fast sampled check (numpy matrix + caches) against the python-control reference ------
def _reference_check(p, model, kp, kv, ki, qs, dt, delay_samples=0, velocity='difference'):
    """check_gains_stable as it was before the numpy path: two_mass_parameters and
    linearize.stability_report (python-control c2d + feedback) per joint and posture."""
    reasons = []
    for j in range(6):
        checked = []
        for qq in np.atleast_2d(qs):
            tm = two_mass_parameters(p, j, qq, model=model)
            if any(abs(tm.Jl - jl) <= 1e-9 * jl for jl in checked):
                continue
            checked.append(tm.Jl)
            ok, _, reason = stability_report(tm, kp[j], kv[j], ki[j], dt=dt,
                                             delay_samples=delay_samples, velocity=velocity)
            if not ok:
                reasons.append((j, reason))
                break
    return not reasons, reasons


def test_fast_sampled_report_matches_stability_report_on_random_gains(robot):
    """Verdict, worst |z| and sentence of sampled_report equal linearize.stability_report's
    for random gains over four decades, Kp = 0, Ki = 0 and Kp = Ki = 0 included, for both
    velocity models with and without a torque delay; the poles agree too."""
    p, model = robot
    rng = np.random.default_rng(12)
    verdicts = set()
    for j in range(6):
        tm = two_mass_parameters(p, j, p.posture('home'), model=model)
        base = np.array([TABLE_3_1_INITIAL[k][j] for k in ('kp', 'kv', 'ki')])
        for trial in range(12):
            g = base * np.exp(rng.normal(0.0, [1.0, 1.5, 2.0]))
            if trial % 8 == 0:
                g[0] = 0.0
            elif trial % 8 == 1:
                g[2] = 0.0
            elif trial % 8 == 2:
                g[0] = g[2] = 0.0
            for velocity, delay in (('difference', 0), ('difference', 1), ('measured', 0),
                                    ('measured', 2)):
                ref = stability_report(tm, *g, dt=DT, delay_samples=delay, velocity=velocity)
                fast = sampled_report(tm, *map(float, g), DT, delay, velocity, 1e-9)
                assert fast[0] == ref[0] and fast[2] == ref[2], (j, g, velocity, delay)
                assert fast[1] == pytest.approx(ref[1], rel=1e-9)
                poles = np.sort_complex(np.linalg.eigvals(
                    sampled_loop_matrix(tm, *g, DT, delay, velocity)))
                ref_poles = closed_loop_poles(tm, *g, dt=DT, delay_samples=delay,
                                              velocity=velocity)
                assert poles.shape == ref_poles.shape
                assert np.allclose(np.sort(np.abs(poles)), np.sort(np.abs(ref_poles)),
                                   rtol=1e-8, atol=1e-10)
                verdicts.add(ref[0])
    assert verdicts == {True, False}          # both sides of the boundary were exercised


@pytest.mark.parametrize('j', [0, 3, 5])
def test_fast_check_agrees_next_to_the_stability_boundary(robot, j):
    """The Kv and Ki limits of a joint (the others Table 3.1 initial), found by bisection on
    the python-control reference to 1e-13: at 1 +- 1e-9 of each limit the numpy path gives the
    reference's verdict (a tie closer than that is decided by roundoff in either)."""
    p, model = robot
    tm = two_mass_parameters(p, j, p.posture('home'), model=model)
    base = [TABLE_3_1_INITIAL[k][j] for k in ('kp', 'kv', 'ki')]

    def ref_ok(g):
        return stability_report(tm, *g, dt=DT)[0]
    for idx in (1, 2):
        g = list(base)
        lo = hi = base[idx]
        assert ref_ok(g)
        while ref_ok(g):
            hi *= 2.0
            g[idx] = hi
        for _ in range(60):
            if hi - lo <= 1e-13 * hi:
                break
            g[idx] = mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ref_ok(g) else (lo, mid)
        for f in (1e-3, 1e-6, 1e-9):
            for side in (-1.0, 1.0):
                g[idx] = lo * (1.0 + side * f)
                fast = sampled_report(tm, *map(float, g), DT, 0, 'difference', 1e-9)[0]
                assert fast == ref_ok(g) == (side < 0), (idx, f, side)


def test_fast_check_gains_stable_matches_the_previous_implementation(robot):
    """check_gains_stable (numpy, cached) against the per-joint python-control loop it
    replaced, on random six-joint gains at three postures of a task: the same verdict and the
    same failing joints with the same sentences; a repeated call (cache hits) answers the
    same."""
    p, model = robot
    rng = np.random.default_rng(5)
    qs = np.array([p.posture(n) for n in ('home', 'identification', 'zero')])
    base = {k: np.asarray(v, dtype=float) for k, v in TABLE_3_1_INITIAL.items()}
    seen = set()
    for trial in range(12):
        g = {k: base[k] * np.exp(rng.normal(0.0, 2.0, 6)) for k in base}
        ok, reasons = check_gains_stable(p, model, g['kp'], g['kv'], g['ki'], qs, DT)
        ref_ok, ref = _reference_check(p, model, g['kp'], g['kv'], g['ki'], qs, DT)
        assert ok == ref_ok
        assert [r.split(' ')[0] for r in reasons] == [f'joint_{j + 1}' for j, _ in ref]
        assert all(r.endswith(why) for r, (_, why) in zip(reasons, ref))
        assert check_gains_stable(p, model, g['kp'], g['kv'], g['ki'], qs, DT) == (ok, reasons)
        seen.add(ok)
    assert seen == {True, False}
