"""dob_range (Table 4.1): the simulated verdict's definition on synthetic signals, the grid and
intervals, the command line (analysis only), and parallel stacks giving the serial results."""
import numpy as np
import pytest

from flexbot_tuning import dob_range as dr
from harness import allocate_domain_id

DT = 5e-4
LIM = np.array([1000.0, 1000.0, 500.0, 5.0, 5.0, 2.0])


def _signals(extra=None, T=5001):
    t = np.arange(T) * DT
    tau = np.zeros((T, 6))
    tau[:, 3] = 0.5 * np.sin(2 * np.pi * 1.0 * t) * (t < 2.0)      # the motion, 1 Hz
    err = 1e-5 * np.sin(2 * np.pi * 3.0 * t)
    if extra is not None:
        extra(t, tau, err)
    return tau, err


def test_judge_ok_chatter_growing_and_the_servo_status():
    tau, err = _signals()
    v = dr.judge('ok', '', tau, err, 3, DT, LIM, 12.0)
    assert v.stable and v.verdict == 'ok'

    def chatter(t, tau, err):                 # 300 Hz at 3 % of the limit, whole run
        tau[:, 3] += 0.03 * LIM[3] * np.sin(2 * np.pi * 300.0 * t)
    v = dr.judge('ok', '', *_signals(chatter), 3, DT, LIM)
    assert not v.stable and v.verdict == 'chatter'

    def rest_chatter(t, tau, err):            # only after the motion, 0.4 s: below the 0.1 s
        tau[:, 3] += (t > 2.1) * 0.03 * LIM[3] * np.sin(2 * np.pi * 300.0 * t)
    v = dr.judge('ok', '', *_signals(rest_chatter), 3, DT, LIM)
    assert v.verdict == 'chatter'

    def growing(t, tau, err):                 # a 6 Hz oscillation doubling every 0.1 s at rest
        err += (t > 2.0) * 1e-5 * np.exp((t - 2.0) * np.log(2) / 0.1) * np.sin(
            2 * np.pi * 6 * t)
    v = dr.judge('ok', '', *_signals(growing), 3, DT, LIM)
    assert v.verdict == 'growing', v
    for status in ('unstable', 'limit'):
        v = dr.judge(status, 'aborted', tau[:300], err[:300], 3, DT, LIM)
        assert not v.stable and v.verdict == status and v.detail == 'aborted'
    v = dr.judge('timeout', 'no end', tau, err, 3, DT, LIM)
    assert v.verdict == 'error'


def test_grid_and_interval():
    g = dr.gain_grid(20.0, 'kp', (-1, 1), 1)
    np.testing.assert_allclose(g, [0.0, 2.0, 20.0, 200.0])
    assert dr.gain_grid(0.056, 'kv', (-1, 0), 2)[0] == pytest.approx(0.0056)
    vals = np.array([0.0, 1, 10, 100, 1000])
    iv = dr.stable_interval(vals, [True, True, True, False, True], 10.0)
    assert iv == (0.0, 10.0, True, False, None, 100.0)
    assert dr.stable_interval(vals, [True, True, False, True, True], 10.0) is None
    assert '10 (fails at 100)' in dr.format_interval(iv)


def test_cli_analysis_only_prints_the_table_and_saves_the_plot(tmp_path, capsys):
    out = tmp_path / 'fig.png'
    assert dr.main(['--joint', 'joint_4', '--no-sim', '--per-decade', '1', '--out', str(out),
                    '--quiet']) == 0
    text = capsys.readouterr().out
    assert 'Table 4.1 layout, joint_4' in text and 'Kp' in text and 'Ki' in text
    assert out.stat().st_size > 1000
    with pytest.raises(SystemExit) as exc:
        dr.main(['--joint', 'joint_9'])
    assert exc.value.code == 2
    assert 'unknown joint' in capsys.readouterr().err
    for bad in (['--axes', 'kx'], ['--workers', '0'], ['--q-bandwidth', '600']):
        with pytest.raises(SystemExit):
            dr.main(bad + ['--no-sim'])


def test_two_parallel_stacks_give_the_serial_results(ros_env):
    """Independent iterations on two stacks (separate processes, ROS domains) give the same
    verdicts and costs as one stack running them in order."""
    c = dr.c_gains_of_table_3_1()
    jobs = [dr.Job('pid', 'kv', 0.056), dr.Job('dob', 'kp', 300.0), dr.Job('pid', 'kv', 1.2),
            dr.Job('dob', 'kv', 1.2)]
    serial = dr.simulate(jobs, 'joint_4', c, 'arc:joint_4', workers=1,
                         domain_id=allocate_domain_id())
    parallel = dr.simulate(jobs, 'joint_4', c, 'arc:joint_4', workers=2,
                           domain_id=allocate_domain_id())
    for j, a, b in zip(jobs, serial, parallel):
        assert a.verdict == b.verdict, (j, a, b)
        assert a.samples == b.samples and a.status == b.status
        if a.status == 'ok':
            assert a.cost == b.cost, (j, a.cost, b.cost)
    assert [v.stable for v in serial] == [True, True, False, True]


def test_a_study_refuses_domains_where_flexbot_nodes_live(ros_env, processes, capsys):
    """A stack no study started (a killed run's) on one of the study's domains would answer its
    jobs' calls: dob_range refuses to start there (exit 2, naming the domain and the nodes)."""
    import sys

    from flexbot_runtime.orphans import flexbot_nodes_on
    from harness import wait_for
    domain = int(ros_env['ROS_DOMAIN_ID'])
    processes.start([sys.executable, '-c', 'import rclpy; rclpy.init(); '
                     "rclpy.spin(rclpy.create_node('servo_supervisor'))"], name='foreign')
    wait_for(lambda: '/servo_supervisor' in flexbot_nodes_on(domain, wait=0.5).get(domain, ()),
             60.0, what='the foreign node on the graph', period=0.2)
    capsys.readouterr()
    assert dr.main(['--joint', 'joint_4', '--per-decade', '1', '--workers', '1', '--quiet',
                    '--no-confirm', '--refine', '0']) == 2
    err = capsys.readouterr().err
    assert f'ROS domain(s) {domain}' in err and 'servo_supervisor' in err, err
