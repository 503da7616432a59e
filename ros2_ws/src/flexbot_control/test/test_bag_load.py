"""flexbot_control.bag.load: signals of a bag into numpy arrays, iteration windows, plots."""
import os
from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from flexbot_control.bag import BagError, schema
from flexbot_control.bag.cli import main as cli_main
from flexbot_control.bag.load import (BagReader, load_iteration, load_joint_states,
                                      load_topic)
from flexbot_control.bag.writer import BagWriter

SRC = Path(__file__).resolve().parents[2]  # ros2_ws/src
MSG_DIR = SRC / 'flexbot_msgs' / 'msg'
RATE = 1000.0
NAMES = [f'joint_{j}' for j in range(1, 7)]
# (iteration, start, end [s, sim time], samples, sim time the result is sent [s]). Iterations
# 3 and 4 carry no start/end (zero Times) and a wall-clock header stamp, as a servo might; 3
# says how many samples it ran, 4 does not.
ITERATIONS = [(1, 0.5, 1.0, 501, 1.01), (2, 2.0, 2.5, 501, 2.51), (3, None, None, 200, 2.91),
              (4, None, None, 0, 2.96)]
WALL = 1.7e9
T_END = 3.0

pytestmark = pytest.mark.skipif(not (MSG_DIR / 'IterationResult.msg').exists(),
                                reason='flexbot_msgs sources not present')


def _motor(t):
    return np.outer(np.sin(2 * np.pi * t), np.ones(6)) + np.arange(6)


def _load(t):
    return 0.01 * _motor(t)


def _torque(t):
    return np.outer(np.cos(t), np.arange(1, 7))


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    root = tmp_path_factory.mktemp('prefix')
    # flexbot_msgs installed into a prefix the way colcon does, found via AMENT_PREFIX_PATH
    marker = root / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'flexbot_msgs'
    marker.parent.mkdir(parents=True)
    marker.write_text('')
    (root / 'share' / 'flexbot_msgs' / 'msg').mkdir(parents=True)
    for p in MSG_DIR.glob('*.msg'):
        (root / 'share' / 'flexbot_msgs' / 'msg' / p.name).write_text(p.read_text())
    old = os.environ.get('AMENT_PREFIX_PATH')
    prefixes = [str(root)] + list(schema.search_prefixes())
    os.environ['AMENT_PREFIX_PATH'] = os.pathsep.join(prefixes)
    schema.clear_cache()
    try:
        store = get_typestore(Stores.ROS2_JAZZY)
        for name in ('JointGains', 'IterationResult', 'MotorCommand', 'IterationSignals'):
            store.register(get_types_from_msg((MSG_DIR / f'{name}.msg').read_text(),
                                              f'flexbot_msgs/msg/{name}'))
        T = store.types
        time_cls, header_cls = T['builtin_interfaces/msg/Time'], T['std_msgs/msg/Header']

        def stamp(t):
            sec = int(np.floor(t))
            return time_cls(sec=sec, nanosec=int(round((t - sec) * 1e9)))

        def js(t, pos):
            return T['sensor_msgs/msg/JointState'](
                header=header_cls(stamp=stamp(t), frame_id=''), name=NAMES, position=pos,
                velocity=np.zeros(6), effort=_torque(np.array([t]))[0])

        path = tmp_path_factory.mktemp('bags') / 'run.mcap'
        t = np.arange(int(T_END * RATE)) / RATE
        motor, load, torque = _motor(t), _load(t), _torque(t)
        ser = store.serialize_cdr
        with BagWriter(str(path), chunk_size=64 * 1024) as w:
            enc = w.add_topic('/flexbot/motor/encoders', 'sensor_msgs/msg/JointState')
            lod = w.add_topic('/flexbot/load/joint_states', 'sensor_msgs/msg/JointState')
            cmd = w.add_topic('/flexbot/motor/command', 'flexbot_msgs/msg/MotorCommand')
            res = w.add_topic('/flexbot/servo/iteration', 'flexbot_msgs/msg/IterationResult')
            sig = w.add_topic('/flexbot/servo/iteration_signals',
                              'flexbot_msgs/msg/IterationSignals')
            pending = list(ITERATIONS)
            for k, tk in enumerate(t):
                ns = 10**9 + int(tk * 1e9)
                w.write(enc, bytes(ser(js(tk, motor[k]), 'sensor_msgs/msg/JointState')), ns, ns)
                w.write(lod, bytes(ser(js(tk, load[k]), 'sensor_msgs/msg/JointState')), ns, ns)
                m = T['flexbot_msgs/msg/MotorCommand'](
                    header=header_cls(stamp=stamp(tk), frame_id=''), name=NAMES,
                    torque=torque[k])
                w.write(cmd, bytes(ser(m, 'flexbot_msgs/msg/MotorCommand')), ns + 1, ns + 1)
                # a result is published just after its iteration's end (iteration 3 at 2.9 s)
                if pending and tk >= pending[0][4] - 1e-9:
                    n, t0, t1, samples, _ = pending.pop(0)
                    r = _result(T, header_cls, time_cls, stamp, n, t0, t1, samples,
                                tk if t0 is not None else WALL + tk)
                    w.write(res, bytes(ser(r, 'flexbot_msgs/msg/IterationResult')), ns + 2,
                            ns + 2)
                    if n == 2:
                        w.write(sig, bytes(ser(_signals(T, t0, t1),
                                               'flexbot_msgs/msg/IterationSignals')),
                                ns + 3, ns + 3)
        yield path
    finally:
        if old is None:
            os.environ.pop('AMENT_PREFIX_PATH', None)
        else:
            os.environ['AMENT_PREFIX_PATH'] = old
        schema.clear_cache()


def _result(T, header_cls, time_cls, stamp, n, t0, t1, samples, t_pub):
    zero = time_cls(sec=0, nanosec=0)
    return T['flexbot_msgs/msg/IterationResult'](
        header=header_cls(stamp=stamp(t_pub), frame_id=''), iteration=n, task='arc:joint_1',
        mode='pid', status='ok', message='', start_time=stamp(t0) if t0 is not None else zero,
        end_time=stamp(t1) if t1 is not None else zero, samples=samples, sample_time=1 / RATE,
        cost=float(n), w1=1.0, w2=0.3, joint_names=NAMES, joint_cost=np.zeros(6),
        motor_error_rms=np.zeros(6), motor_error_max=np.zeros(6),
        motor_velocity_error_rms=np.zeros(6), load_error_rms=np.zeros(6),
        load_error_max=np.zeros(6), load_cost=0.0, load_joint_cost=np.zeros(6),
        peak_torque=np.zeros(6), saturation_count=np.zeros(6, dtype=np.uint32), gains=[])


def _signals(T, t0, t1):
    tt = np.arange(0, t1 - t0, 1 / RATE)
    n = len(tt)
    ref = _motor(tt + t0)
    return T['flexbot_msgs/msg/IterationSignals'](
        joint_names=NAMES, time=tt, motor_position_ref=(ref + 0.001).ravel(),
        motor_velocity_ref=np.zeros(n * 6), motor_position=ref.ravel(),
        motor_velocity=np.zeros(n * 6), load_position_ref=(0.01 * ref).ravel(),
        load_position=(0.01 * ref - 0.002).ravel(), torque=_torque(tt + t0).ravel(),
        feedforward=np.zeros(n * 6), excitation=np.zeros(n * 6),
        tool_acceleration=np.zeros(n * 3))


def test_load_joint_states_values(bag):
    data = load_joint_states(bag, '/flexbot/motor/encoders')
    n = int(T_END * RATE)
    t = np.arange(n) / RATE
    assert data['name'] == NAMES
    assert data['position'].shape == (n, 6)
    np.testing.assert_allclose(data['t'], t, atol=1e-9)
    np.testing.assert_allclose(data['position'], _motor(t), atol=1e-12)
    np.testing.assert_allclose(data['effort'], _torque(t), atol=1e-12)
    assert np.all(np.diff(data['log_time']) > 0)
    part = load_joint_states(bag, '/flexbot/load/joint_states', t_start=1.0, t_end=1.5)
    assert part['t'][0] == pytest.approx(1.0) and part['t'][-1] == pytest.approx(1.5)
    np.testing.assert_allclose(part['position'], _load(part['t']), atol=1e-12)


def test_load_iteration_windows(bag):
    # iteration 3: no start/end, wall-clock stamp: its 200 samples received before the result
    it3 = load_iteration(bag, iteration=3)
    assert len(it3['encoders']['t']) == 200
    assert it3['encoders']['t'][-1] == pytest.approx(2.91)
    np.testing.assert_allclose(it3['encoders']['position'], _motor(it3['encoders']['t']),
                               atol=1e-12)
    # iteration 4 (the last): not even samples -> what was received since the previous result
    last = load_iteration(bag)
    assert last['result'].iteration == 4
    t0, t1 = last['window']
    assert t0 == pytest.approx(2.911) and t1 == pytest.approx(2.96)
    it1 = load_iteration(bag, iteration=1)
    assert it1['window'] == (pytest.approx(0.5), pytest.approx(1.0))
    enc = it1['encoders']
    assert enc['t'][0] == pytest.approx(0.5) and enc['t'][-1] == pytest.approx(1.0)
    assert len(enc['t']) == 501
    np.testing.assert_allclose(enc['position'], _motor(enc['t']), atol=1e-12)
    np.testing.assert_allclose(it1['load']['position'], _load(it1['load']['t']), atol=1e-12)
    cmd = it1['command']
    assert cmd['name'] == NAMES and cmd['torque'].shape == (501, 6)
    np.testing.assert_allclose(cmd['torque'], _torque(cmd['t']), atol=1e-12)
    assert it1['signals'] is None  # iteration 2's signals are not iteration 1's
    it2 = load_iteration(bag, iteration=2)
    sig = it2['signals']
    assert load_iteration(bag, iteration=3)['signals'] is None
    assert sig['motor_position'].shape == (500, 6)
    np.testing.assert_allclose(sig['motor_position_ref'] - sig['motor_position'], 0.001,
                               atol=1e-12)
    np.testing.assert_allclose(sig['t'][0], 2.0)
    by_time = load_iteration(bag, t_start=0.25, t_end=0.75)
    assert by_time['result'] is None and len(by_time['encoders']['t']) == 501


def test_load_iteration_bad_requests(bag):
    with pytest.raises(BagError, match=r'no iteration 7 .*\[1, 2, 3, 4\]'):
        load_iteration(bag, iteration=7)
    with pytest.raises(ValueError, match='before t_start'):
        load_iteration(bag, t_start=2.0, t_end=1.0)
    with pytest.raises(ValueError, match='finite'):
        load_iteration(bag, t_start=float('nan'))
    with pytest.raises(ValueError, match='integer'):
        load_iteration(bag, iteration=1.5)
    with pytest.raises(BagError, match='no topic /nope'):
        load_topic(bag, '/nope')


def test_custom_types_decoded_from_stored_schemas_alone(bag, monkeypatch):
    """Without flexbot_msgs anywhere on the search path the bag still decodes."""
    monkeypatch.setenv('AMENT_PREFIX_PATH', '/nonexistent')
    schema.clear_cache()
    with BagReader(bag) as reader:
        assert reader.topics['/flexbot/servo/iteration'] == 'flexbot_msgs/msg/IterationResult'
        results = [m for _, _, m in reader.messages(['/flexbot/servo/iteration'])]
    assert [r.iteration for r in results] == [1, 2, 3, 4]
    assert [r.cost for r in results] == [1.0, 2.0, 3.0, 4.0]


def test_plot_command_writes_one_png_per_iteration(bag, tmp_path, capsys):
    out = tmp_path / 'plots'
    assert cli_main(['plot', str(bag), '--out', str(out)]) == 0
    pngs = sorted(p.name for p in out.glob('*.png'))
    assert pngs == [f'iteration_00{n}.png' for n in (1, 2, 3, 4)]
    assert all((out / p).stat().st_size > 10_000 for p in pngs)
    assert cli_main(['plot', str(bag), '--out', str(out), '--iteration', '9']) == 1
    assert 'no iteration 9' in capsys.readouterr().err
