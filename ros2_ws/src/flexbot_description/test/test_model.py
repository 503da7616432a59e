"""URDF and pinocchio model: kinematics equal DESIGN.md section 4, the committed URDF equals the
generated one, the payload enters as a rigid inertia on joint_6 at tool0."""
import os
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from flexbot_description.model import build_model, default_urdf_path, urdf_string

# DESIGN.md section 4, copied from the table (origin, axis, lower, upper, velocity)
DESIGN_TABLE = {
    'joint_1': ((0, 0, 0.525), (0, 0, 1), -2.9671, 2.9671, 2.8798),
    'joint_2': ((0.150, 0, 0), (0, 1, 0), -1.5708, 2.7925, 2.8798),
    'joint_3': ((0, 0, 0.770), (0, -1, 0), -2.9671, 5.0615, 3.0543),
    'joint_4': ((0, 0, 0.100), (-1, 0, 0), -3.4907, 3.4907, 6.1087),
    'joint_5': ((0.740, 0, 0), (0, -1, 0), -2.4435, 2.4435, 5.9341),
    'joint_6': ((0.100, 0, 0), (-1, 0, 0), -7.8540, 7.8540, 9.0757),
}


def test_committed_urdf_equals_generated(params):
    path = default_urdf_path()
    assert os.path.isfile(path), 'run: python -m flexbot_description.model'
    with open(path, encoding='utf-8') as fh:
        assert fh.read() == urdf_string(params)


def test_urdf_structure_matches_design(params):
    root = ET.fromstring(urdf_string(params))
    links = {e.get('name') for e in root.findall('link')}
    assert links == {'base_link', 'base', 'flange', 'tool0'} | {f'link_{i}' for i in range(1, 7)}
    joints = {e.get('name'): e for e in root.findall('joint')}
    for name, (xyz, axis, lo, hi, vel) in DESIGN_TABLE.items():
        j = joints[name]
        assert j.get('type') == 'revolute'
        assert np.allclose([float(v) for v in j.find('origin').get('xyz').split()], xyz)
        assert np.allclose([float(v) for v in j.find('origin').get('rpy').split()], 0)
        assert np.allclose([float(v) for v in j.find('axis').get('xyz').split()], axis)
        lim = j.find('limit')
        assert float(lim.get('lower')) == lo and float(lim.get('upper')) == hi
        assert float(lim.get('velocity')) == vel
    base = joints['base_link-base']
    assert base.get('type') == 'fixed'
    assert np.allclose([float(v) for v in base.find('origin').get('xyz').split()], [0, 0, 0.525])
    tool = joints['flange-tool0']
    assert tool.find('parent').get('link') == 'flange'
    assert np.allclose([float(v) for v in tool.find('origin').get('rpy').split()],
                       [np.pi, -np.pi / 2, 0])


def test_forward_kinematics_at_zero(params):
    """At q = 0 the flange sits at x = 0.15 + 0.74 + 0.1, z = 0.525 + 0.77 + 0.1 and tool0's z
    axis points along base x (out of the flange)."""
    model = build_model(params, payload_mass=0.0)
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.zeros(6))
    M = data.oMf[model.getFrameId('tool0')]
    assert np.allclose(M.translation, [0.99, 0.0, 1.395])
    assert np.allclose(M.rotation[:, 2], [1, 0, 0])
    # home: tool pointing down
    pin.framesForwardKinematics(model, data, params.posture('home'))
    assert np.allclose(data.oMf[model.getFrameId('tool0')].rotation[:, 2], [0, 0, -1],
                       atol=1e-4)


def test_model_mass_and_payload(params):
    moving = sum(params.links[f'link_{i}'].mass for i in range(1, 7))
    bare = build_model(params, payload_mass=0.0)
    assert abs(sum(i.mass for i in bare.inertias[1:]) - moving) < 1e-9
    loaded = build_model(params, payload_mass=20.0, payload_com=[0, 0, 0.1])
    assert abs(sum(i.mass for i in loaded.inertias[1:]) - moving - 20.0) < 1e-9
    # the payload's COM is 0.1 m along tool0 z = along link_6 x (out of the flange)
    j6 = loaded.getJointId('joint_6')
    both = loaded.inertias[j6]
    alone = bare.inertias[j6]
    com_payload = (both.mass * both.lever - alone.mass * alone.lever) / 20.0
    assert np.allclose(com_payload, [0.1, 0, 0])
    # gravity along -z of base_link
    assert np.allclose(loaded.gravity.linear, [0, 0, -params.gravity])
    # G(q) grows with the payload at the stretched posture (J2 carries it)
    q = params.posture('identification')
    g0 = pin.computeGeneralizedGravity(bare, bare.createData(), q)
    g1 = pin.computeGeneralizedGravity(loaded, loaded.createData(), q)
    assert abs(g1[1]) > abs(g0[1]) + 20.0 * params.gravity * 1.0


@pytest.mark.parametrize('mass, com', [(-1.0, [0, 0, 0]), (float('nan'), [0, 0, 0]),
                                       (1.0, [0, 0]), (1.0, [0, 0, float('inf')])])
def test_bad_payload_rejected(params, mass, com):
    with pytest.raises(ValueError, match='payload'):
        build_model(params, payload_mass=mass, payload_com=com)
