"""`ros2 run flexbot_sim sim` in its own process, driven through ROS only (issue 3, 5f and 7)."""
import threading

import numpy as np
import pytest
from flexbot_msgs.msg import MotorCommand, SimStatus
from flexbot_msgs.srv import Reset, SetPayload
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import String
from std_srvs.srv import SetBool

from harness import wait_for

NAMES = [f'joint_{i}' for i in range(1, 7)]


class Driver:
    """Answers every encoder sample with a command (lockstep), with a settable torque."""

    def __init__(self, graph):
        self.node = graph.create_node('driver')
        qos = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.node.create_publisher(MotorCommand, '/flexbot/motor/command', qos)
        self.lock = threading.Lock()
        self.enc = []
        self.imu = []
        self.status = []
        self.torque = [0.0] * 6
        self.answer = False
        # deep reader queues: on a busy machine this Python driver may fall a second behind
        # the 2 kHz stream, and a shallow KEEP_LAST queue would drop samples on its side
        deep = QoSProfile(depth=4000, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(JointState, '/flexbot/motor/encoders', self.on_enc, deep)
        self.node.create_subscription(Imu, '/flexbot/imu', lambda m: self.imu.append(m), deep)
        self.node.create_subscription(SimStatus, '/flexbot/sim/status',
                                      lambda m: self.status.append(m), 10)

    def on_enc(self, msg):
        with self.lock:
            self.enc.append(msg)
        if self.answer:
            c = MotorCommand()
            c.header.stamp = msg.header.stamp
            c.name = NAMES
            c.torque = list(self.torque)
            self.pub.publish(c)

    def send(self, stamp, torque, names=NAMES):
        c = MotorCommand()
        c.header.stamp = stamp
        c.name = names
        c.torque = torque
        self.pub.publish(c)


def _t(stamp):
    return stamp.sec + stamp.nanosec * 1e-9


@pytest.fixture
def sim_process(processes, graph):
    proc = processes.start(['ros2', 'run', 'flexbot_sim', 'sim', '--ros-args',
                            '-p', 'lockstep_timeout:=2.0', '-p', 'seed:=3'])
    driver = Driver(graph)
    try:
        wait_for(lambda: len(driver.enc) > 20, 40, what='encoder samples from the sim')
    except TimeoutError:
        raise AssertionError('sim did not stream: ' + processes.output(proc)) from None
    return proc, driver


def test_streams_encoders_and_imu_at_the_sample_rate(sim_process, graph):
    _, d = sim_process
    wait_for(lambda: len(d.enc) > 600 and len(d.imu) > 600, 20, what='600 samples')
    stamps = np.array([_t(m.header.stamp) for m in d.enc[-500:]])
    assert np.allclose(np.diff(stamps), 0.5e-3, atol=1e-9), 'samples are not 0.5 ms apart'
    m = d.enc[-1]
    assert list(m.name) == NAMES and len(m.position) == 6 and len(m.velocity) == 6
    assert d.imu[-1].header.frame_id == 'tool0'
    acc = np.array([[i.linear_acceleration.x, i.linear_acceleration.y, i.linear_acceleration.z]
                    for i in d.imu[-500:]]).mean(axis=0)   # average out the sensor noise
    assert np.linalg.norm(acc) == pytest.approx(9.81, abs=0.15), 'at rest the IMU reads gravity'
    # the first status period includes the start-up burst: judge a later one
    wait_for(lambda: len(d.status) >= 3, 10, what='three sim status messages')
    st = d.status[-1]
    assert all(st.brakes), 'the sim starts with its brakes on'
    # streaming in real time when nobody commands: the stamps advance with the wall clock
    assert 0.5 < st.real_time_factor < 1.5, st.real_time_factor
    # /robot_description is latched
    got = []
    graph.nodes[-1].create_subscription(
        String, '/robot_description', lambda s: got.append(s.data),
        QoSProfile(depth=1, durability=1, reliability=ReliabilityPolicy.RELIABLE))
    wait_for(lambda: got, 10, what='/robot_description')
    assert '<robot' in got[0] and 'joint_6' in got[0] and 'tool0' in got[0]


def test_lockstep_torque_brakes_and_reset(sim_process, graph):
    _, d = sim_process
    brakes = d.node.create_client(SetBool, '/flexbot/sim/set_brakes')
    reset = d.node.create_client(Reset, '/flexbot/sim/reset')
    # a servo answers before the brakes are released (after a lockstep reset the sim waits
    # for the command of its first sample; with nobody answering it would brake again)
    d.torque = [2.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    d.answer = True
    r = graph.call(reset, Reset.Request(position=[0.0, 0.0, 0.0, 0.0, -1.5708, 0.0],
                                        reseed=True, seed=3, brakes=False))
    assert r.success, r.message
    wait_for(lambda: d.status and d.status[-1].state in ('running', 'waiting')
             and not any(d.status[-1].brakes), 10, what='lockstep with brakes off')
    n0 = len(d.enc)
    wait_for(lambda: len(d.enc) > n0 + 1500, 30, what='1500 lockstep samples')
    d.answer = False
    with d.lock:
        window = list(d.enc[n0:])
    stamps = np.array([_t(m.header.stamp) for m in window])
    assert np.allclose(np.diff(stamps), 0.5e-3, atol=1e-9), 'lockstep skipped a sample'
    v1 = np.array([m.velocity[0] for m in window])
    assert v1[-1] > 1.0, f'joint_1 motor did not accelerate under +2 N m (v={v1[-1]:.3f})'
    # without commands the sim times out, brakes and keeps streaming
    wait_for(lambda: d.status and 'timeout' in d.status[-1].message and all(d.status[-1].brakes),
             10, what='lockstep timeout with brakes on')
    n1 = len(d.enc)
    wait_for(lambda: len(d.enc) > n1 + 100, 5, what='streaming after the timeout')
    # brakes service
    r = graph.call(brakes, SetBool.Request(data=True))
    assert r.success
    # reset refused outside the limits / wrong length / unknown joint, accepted otherwise
    for req in (Reset.Request(position=[0.0, 0.0, 0.0, 0.0, 0.0, 9.0]),
                Reset.Request(position=[0.0, 0.0]),
                Reset.Request(name=['joint_1', 'joint_2', 'joint_3', 'joint_4', 'joint_5',
                                    'joint_9'], position=[0.0] * 6),
                Reset.Request(position=[float('nan')] * 6)):
        r = graph.call(reset, req)
        assert not r.success and 'refused' in r.message, r.message
    r = graph.call(reset, Reset.Request(position=[0.3, 0.0, 0.0, 0.0, -1.5708, 0.0],
                                        brakes=True))
    assert r.success, r.message
    # load side within the transmission error and deflection of the reset posture
    wait_for(lambda: abs(d.enc[-1].position[0] / _ratio(d) - 0.3) < 2e-3, 10,
             what='encoder at the reset posture')


def _ratio(d):
    # gear ratio of joint_1 from the parameter file
    from flexbot_description.params import load_robot_params
    return float(load_robot_params().gear_ratio[0])


def test_bad_commands_are_rejected_and_counted(sim_process, graph):
    _, d = sim_process
    wait_for(lambda: d.status, 5, what='status')
    before = d.status[-1].rejected_commands
    stamp = d.enc[-1].header.stamp
    d.send(stamp, [float('nan')] * 6)
    d.send(stamp, [0.0] * 5)
    d.send(stamp, [0.0] * 6, names=['joint_1', 'joint_2', 'joint_3', 'joint_4', 'joint_5',
                                    'wrist'])
    wait_for(lambda: d.status[-1].rejected_commands >= before + 3, 5,
             what='three rejected commands in the status')
    assert d.status[-1].last_rejection
    pay = d.node.create_client(SetPayload, '/flexbot/sim/set_payload')
    req = SetPayload.Request(mass=50.0)
    r = graph.call(pay, req)
    assert not r.success and '20' in r.message
    req = SetPayload.Request(mass=10.0)
    req.com.z = 0.1
    r = graph.call(pay, req)
    assert r.success, r.message
    wait_for(lambda: d.status[-1].payload_mass == pytest.approx(10.0), 5, what='payload status')
    n = len(d.enc)
    wait_for(lambda: len(d.enc) > n + 100, 5, what='the sim still streaming')
