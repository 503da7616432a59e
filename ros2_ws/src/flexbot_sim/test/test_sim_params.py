"""The parameter files: validation, and the constraints of DESIGN.md sec. 4 checked on the
two-mass model of each joint (eqs. 2.3, 2.7, 2.12, 3.17) at the identification posture, on the
plant's truth (flexbot_sim) AND on the nominal model the servo and the tuners use
(flexbot_description): both must look like the robot of the dissertation."""
import copy

import numpy as np
import pytest
import yaml

from flexbot_description import linearize as lin
from flexbot_description.params import load_robot_params, params_from_dict
from flexbot_sim.truth import load_truth_params

DT = 5e-4


@pytest.fixture(scope='module', params=['truth', 'nominal'])
def params(request):
    """Each test runs on the truth file and on the nominal file."""
    return load_truth_params() if request.param == 'truth' else load_robot_params()


@pytest.fixture(scope='module')
def raw(params):
    with open(params.source_path, encoding='utf-8') as fh:
        return yaml.safe_load(fh)


@pytest.fixture(scope='module')
def two_mass(params):
    return [lin.two_mass_parameters(params, i, 'identification') for i in range(6)]


def test_file_loads_with_expected_shapes(params):
    assert list(params.joint_names) == [f'joint_{i}' for i in range(1, 7)]
    for key in ('gear_ratio', 'motor_inertia', 'motor_damping', 'motor_coulomb',
                'joint_stiffness', 'joint_damping', 'load_damping', 'load_coulomb',
                'torque_limit', 'te_amplitude', 'te_harmonic', 'te_phase', 'encoder_counts',
                'position_lower', 'position_upper', 'velocity_limit', 'coulomb_velocity'):
        arr = getattr(params, key)
        assert arr.shape == (6,) and arr.dtype == float, key
    assert list(params.te_harmonic) == [8, 8, 8, 2, 2, 2]          # RV 8x, harmonic drive 2x
    assert np.all(params.encoder_counts == 2 ** 20)
    assert set(params.postures) >= {'home', 'identification'}


def test_every_number_has_a_comment(params):
    """Each numeric line of the file carries a source/why comment (on the line or in the
    comment block directly above it)."""
    lines = open(params.source_path, encoding='utf-8').read().splitlines()
    missing = []
    for n, line in enumerate(lines):
        body = line.split('#', 1)[0]
        if not any(ch.isdigit() for ch in body):
            continue
        if '#' in line:
            continue
        k = n - 1          # allow a comment block above (a key followed by its list)
        while k >= 0 and lines[k].strip() and not lines[k].strip().startswith('#') \
                and not any(ch.isdigit() for ch in lines[k].split('#', 1)[0]) \
                and '#' not in lines[k]:
            k -= 1
        if k < 0 or '#' not in lines[k]:
            missing.append(f'{n + 1}: {line}')
    assert not missing, 'numbers without a source comment:\n' + '\n'.join(missing)


def test_total_mass_and_kinematics(params):
    total = sum(link.mass for link in params.links.values())
    assert abs(total - 220.0) < 5.0                      # catalogue mechanical mass
    reach = 0.150 + 0.770 + 0.100 + 0.740 + 0.100        # fully stretched, from the J1 axis
    assert abs(np.linalg.norm(params.joint_origin_xyz[1:], axis=1).sum() - reach) < 1e-12


@pytest.mark.parametrize('mutate, needle', [
    (lambda r: r['joints'].pop('joint_stiffness'), 'joints.joint_stiffness'),
    (lambda r: r['joints'].__setitem__('gear_ratio', [1, 2, 3]), 'joints.gear_ratio'),
    (lambda r: r['joints'].__setitem__('motor_inertia', [1e-3] * 5 + [float('nan')]),
     'joints.motor_inertia'),
    (lambda r: r['joints'].__setitem__('joint_stiffness', [1e5] * 5 + [-1.0]),
     'joints.joint_stiffness'),
    (lambda r: r['joints'].__setitem__('torque_limit', [0.0] * 6), 'joints.torque_limit'),
    (lambda r: r['links']['link_3'].__setitem__('mass', 0.0), 'links.link_3.mass'),
    (lambda r: r['links'].pop('link_5'), 'links.link_5'),
    (lambda r: r['imu'].pop('bandwidth_hz'), 'imu.bandwidth_hz'),
    (lambda r: r['postures'].__setitem__('home', [0, 0, 0, 0, 9.0, 0]), 'postures.home'),
    (lambda r: r['postures'].pop('identification'), 'postures.identification'),
    (lambda r: r['joints'].__setitem__('motor_damping', ['a'] * 6), 'joints.motor_damping'),
    (lambda r: r['links']['link_2'].__setitem__('inertia', [1, 1, 5, 0, 0, 0]),
     'links.link_2.inertia'),
])
def test_bad_files_raise_naming_the_key(raw, mutate, needle):
    bad = copy.deepcopy(raw)
    mutate(bad)
    with pytest.raises(ValueError, match=needle.replace('.', r'\.')):
        params_from_dict(bad)


def test_missing_file_raises(tmp_path):
    with pytest.raises(ValueError, match='not found'):
        load_truth_params(str(tmp_path / 'nope.yaml'))
    p = tmp_path / 'bad.yaml'
    p.write_text('joints: [1, 2\n')
    with pytest.raises(ValueError, match='invalid YAML'):
        load_truth_params(str(p))


def test_j1_j3_flexible_near_10_hz(two_mass):
    """Clear antiresonance and resonance near 10 Hz in u -> dtheta_m (eq. 2.7)."""
    for i in range(3):
        tm = two_mass[i]
        f_ar, f_r = lin.antiresonance_resonance(tm)
        assert 5.0 < f_ar < f_r < 20.0, (i, f_ar, f_r)
        assert f_r / f_ar > 1.15, 'resonance well separated from the antiresonance'
        # a clear notch and peak: the magnitude of eq. 2.7 dips and rises by > 10 dB
        g = lin.two_mass_tf(tm, 'dtheta_m/u')
        f_notch, f_peak = lin.response_extrema(g, 0.5 * f_ar, 1.5 * f_r)
        low = np.abs(g(2j * np.pi * 0.5 * f_ar))
        assert 20 * np.log10(low / np.abs(g(2j * np.pi * f_notch))) > 10
        assert 20 * np.log10(np.abs(g(2j * np.pi * f_peak)) / np.abs(g(2j * np.pi * f_notch))) \
            > 10
        assert abs(f_notch / f_ar - 1) < 0.02 and abs(f_peak / f_r - 1) < 0.02


def test_j2_much_stiffer(two_mass, params):
    k = params.joint_stiffness
    assert k[1] > 3 * k[0] and k[1] > 3 * k[2]
    f_nat = [np.sqrt(tm.kj / tm.Jl) / (2 * np.pi) for tm in two_mass[:3]]
    assert f_nat[1] > 1.4 * f_nat[0] and f_nat[1] > 1.4 * f_nat[2]


def test_wrist_behaves_like_damped_inertia_below_10_hz(two_mass):
    """Eq. 2.7 within 3 dB of eq. 3.17 up to 10 Hz; reducer modes between 25 and 70 Hz."""
    f = np.geomspace(0.5, 10.0, 200)
    s = 2j * np.pi * f
    for i in range(3, 6):
        tm = two_mass[i]
        full = lin.two_mass_tf(tm, 'dtheta_m/u')
        approx = lin.two_mass_tf(tm, 'damped_inertia')
        err_db = 20 * np.log10(np.abs(full(s)) / np.abs(approx(s)))
        assert np.max(np.abs(err_db)) < 3.0, (i, np.max(np.abs(err_db)))
        f_ar, f_r = lin.antiresonance_resonance(tm)
        assert 25.0 < f_ar < f_r < 70.0, (i, f_ar, f_r)
    # and J1-J3 do NOT: their modes are inside the band
    for i in range(3):
        tm = two_mass[i]
        full = lin.two_mass_tf(tm, 'dtheta_m/u')
        approx = lin.two_mass_tf(tm, 'damped_inertia')
        f2 = np.geomspace(0.5, 20.0, 400)
        err_db = 20 * np.log10(np.abs(full(2j * np.pi * f2)) / np.abs(approx(2j * np.pi * f2)))
        assert np.max(np.abs(err_db)) > 10.0


def test_j1_velocity_loop_bandwidth_few_hz(two_mass):
    """Kv = 0.23 (Table 3.1) on J = J_m + J_l/N^2 gives a velocity loop of a few Hz."""
    J = two_mass[0].reduced_inertia
    assert 0.005 <= J <= 0.01
    f_v = 0.23 / J / (2 * np.pi)
    assert 2.0 < f_v < 10.0


def _assert_stable(tm, kp, kv, ki, label):
    assert lin.closed_loop_stable(tm, kp, kv, ki), f'{label}: continuous loop unstable'
    assert lin.closed_loop_stable(tm, kp, kv, ki, dt=DT), f'{label}: sampled loop unstable'
    assert lin.closed_loop_stable(tm, kp, kv, ki, dt=DT, delay_samples=1), \
        f'{label}: sampled loop with one-sample delay unstable'


@pytest.mark.parametrize('posture', ['identification', 'home'])
def test_table_2_1_gains_stabilise(params, table_2_1, posture):
    kp_rows, kv_rows = table_2_1
    tms = [lin.two_mass_parameters(params, i, posture) for i in range(6)]
    for row in range(6):
        for i in range(6):
            kp, kv = kp_rows[row][i], kv_rows[row][i]
            if kp == 0 and kv == 0:
                # open loop during identification: eq. 2.7 itself must be stable (velocity),
                # the position keeps its integrator (one pole at s = 0 of eq. 2.3)
                poles = lin.two_mass_tf(tms[i], 'dtheta_m/u').poles()
                assert np.all(poles.real < 0)
                continue
            _assert_stable(tms[i], kp, kv, 0.0, f'Table 2.1 row J{row + 1} joint J{i + 1}')


@pytest.mark.parametrize('posture', ['identification', 'home'])
def test_table_3_1_gains_stabilise(params, table_3_1, posture):
    for i, (initial, final) in enumerate(table_3_1):
        tm = lin.two_mass_parameters(params, i, posture)
        _assert_stable(tm, *initial, f'Table 3.1 J{i + 1} initial')
        _assert_stable(tm, *final, f'Table 3.1 J{i + 1} final')


def test_stability_check_can_fail(two_mass):
    """The check is not vacuous: a large Kv with the sample delay destabilises the wrist
    (the J4/J6 'chatter' of sec. 3.7), a large Ki the slow loop (Routh)."""
    tm4 = two_mass[3]
    assert not lin.closed_loop_stable(tm4, 20, 2.0, 0.0, dt=DT, delay_samples=1)
    tm5 = two_mass[4]
    assert not lin.closed_loop_stable(tm5, 15, 0.0005, 0.5)
