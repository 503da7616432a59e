"""The nominal model differs from the truth the way a catalogue differs from a robot
(DESIGN.md section 7, issue 9): per joint reducer stiffness off by 10-25 %, reducer damping by a
factor 1.5-3, link inertias by 3-10 %; no transmission error; the rest as the manufacturer
states it. Both files are read here only to judge the difference."""
import numpy as np
import pytest

from flexbot_description import linearize as lin
from flexbot_description.params import load_robot_params
from flexbot_sim.truth import load_truth_params


@pytest.fixture(scope='module')
def both():
    return load_truth_params(), load_robot_params()


def test_files_are_distinct(both):
    truth, nominal = both
    assert truth.source_path != nominal.source_path
    assert 'truth' in truth.source_path and 'nominal' in nominal.source_path


def test_stiffness_off_by_10_to_25_percent(both):
    truth, nominal = both
    rel = np.abs(nominal.joint_stiffness / truth.joint_stiffness - 1.0)
    assert np.all((rel >= 0.10 - 1e-12) & (rel <= 0.25 + 1e-12)), rel


def test_damping_off_by_a_factor_1_5_to_3(both):
    truth, nominal = both
    ratio = nominal.joint_damping / truth.joint_damping
    factor = np.maximum(ratio, 1.0 / ratio)
    assert np.all((factor >= 1.5 - 1e-12) & (factor <= 3.0 + 1e-12)), factor


def test_link_inertias_off_by_3_to_10_percent(both):
    truth, nominal = both
    for name in [f'link_{i}' for i in range(1, 7)]:
        t, n = truth.links[name], nominal.links[name]
        rel_m = abs(n.mass / t.mass - 1.0)
        rel_i = np.abs(np.diag(n.inertia) / np.diag(t.inertia) - 1.0)
        assert 0.03 - 1e-9 <= rel_m <= 0.10 + 1e-9, (name, rel_m)
        assert np.all((rel_i >= 0.03 - 1e-9) & (rel_i <= 0.10 + 1e-9)), (name, rel_i)
    # so the load inertias the servo computes are off too, by a few percent
    for i in range(6):
        jt = lin.two_mass_parameters(truth, i, 'identification').Jl
        jn = lin.two_mass_parameters(nominal, i, 'identification').Jl
        assert 0.0 < abs(jn / jt - 1.0) < 0.12, (i, jn, jt)


def test_no_transmission_error_and_exact_catalogue_numbers(both):
    truth, nominal = both
    assert np.all(nominal.te_amplitude == 0.0) and np.all(truth.te_amplitude > 0.0)
    for key in ('gear_ratio', 'torque_limit', 'encoder_counts', 'position_lower',
                'position_upper', 'velocity_limit'):
        np.testing.assert_array_equal(getattr(nominal, key), getattr(truth, key), err_msg=key)
    np.testing.assert_array_equal(nominal.joint_origin_xyz, truth.joint_origin_xyz)
    np.testing.assert_array_equal(nominal.joint_axis, truth.joint_axis)


def test_modes_the_servo_predicts_are_off(both):
    """What the nominal model predicts for the J1-J3 modes differs from the plant by several
    percent: identification has something to find."""
    truth, nominal = both
    for i in range(3):
        ft = lin.antiresonance_resonance(lin.two_mass_parameters(truth, i, 'identification'))
        fn = lin.antiresonance_resonance(lin.two_mass_parameters(nominal, i, 'identification'))
        assert abs(fn[0] / ft[0] - 1.0) > 0.03, (i, fn, ft)
