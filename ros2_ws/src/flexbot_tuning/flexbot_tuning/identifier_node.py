"""`ros2 run flexbot_tuning identifier`: node `identifier`, action /flexbot/identification/identify.

Thin shell around flexbot_tuning.identification (the experiment plan, the estimate, the fit)
and identification_bag (the same from a recorded MCAP).  It drives the servo only through its
services: /flexbot/servo/get_gains and set_gains (saved before, restored after), set_mode
(identification with an Excitation per block; pid for the step), set_trajectory (the step),
run_iteration (return_signals: each block's samples arrive in the response), and the recorder's
/recorder/start and /recorder/stop (goal.record, and always for the step: the IMU is read back
from the record, /flexbot/imu being recorded per sample); J1-J3's sweep and sine by sine capture
/flexbot/imu per sample on each iteration's grid (shaper_node.ImuCapture): the load side of the
transmissibility (identification.imu_load), never the sim's ground truth.  The mode it found (from
/flexbot/servo/status) is restored: pid as is; a DOB mode cannot be restored exactly (its C_t
and Q are not published) and is reported.  The nominal model (flexbot_description) gives N and
J_l; the simulator's truth is never read here.

The action runs on a MultiThreadedExecutor in a ReentrantCallbackGroup (DESIGN.md sec 2); the
execute callback is a plain function that waits on the service futures the other threads
complete.  Feedback after every servo iteration; cancel stops after the current one and
restores the servo; a bad goal ends with success false and the reason, nothing moved.
"""
import math
import os
import sys
import threading
import time

import numpy as np
import rclpy
import rclpy.duration
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node

from flexbot_runtime.params import describe
from flexbot_runtime.spinning import run_supervision_node
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from flexbot_control.cascade import identification_gains
from flexbot_description.linearize import two_mass_parameters
from flexbot_description.model import build_model
from flexbot_description.params import load_robot_params
from flexbot_msgs.action import Identify
from flexbot_msgs.msg import Excitation, JointGains, ServoStatus
from flexbot_msgs.srv import (GetGains, RunIteration, SetGains, SetMode, SetTrajectory,
                              StartRecording, StopRecording)
from flexbot_tuning import identification as idf
from flexbot_tuning.identification_bag import gains_to_arrays, load_records, signals_to_arrays

ACTION = '/flexbot/identification/identify'
SERVO = '/flexbot/servo'


_desc = describe          # flexbot_runtime.params: a descriptor, with a range when given


def goal_to_dict(goal):
    return {'joint': goal.joint, 'method': goal.method, 'amplitude': goal.amplitude,
            'f_start': goal.f_start, 'f_end': goal.f_end, 'duration': goal.duration,
            'frequencies': list(goal.frequencies), 'dwell': goal.dwell, 'settle': goal.settle,
            'posture': goal.posture, 'posture_positions': list(goal.posture_positions),
            'ilc_iterations': int(getattr(goal, 'ilc_iterations', 0))}


def _fill_result(result, res: idf.Result):
    result.frequencies = [float(x) for x in res.frequencies]
    result.closed_loop_magnitude = [float(x) for x in idf.db(res.closed_loop)]
    result.closed_loop_phase = [float(x) for x in idf.deg(res.closed_loop)]
    result.open_loop_magnitude = [float(x) for x in idf.db(res.open_loop)]
    result.open_loop_phase = [float(x) for x in idf.deg(res.open_loop)]
    result.coherence = [float(x) for x in res.coherence]
    result.model_name = res.model_name
    result.parameter_names = list(res.parameter_names)
    result.parameter_values = [float(x) for x in res.parameter_values]
    result.parameter_units = list(res.parameter_units)
    result.fit_residual = float(res.fit_residual)
    result.resonance = [float(x) for x in res.resonance]
    result.antiresonance = [float(x) for x in res.antiresonance]
    result.k_j, result.d_j = float(res.k_j), float(res.d_j)
    result.zeta, result.omega_d = float(res.zeta), float(res.omega_d)


class IdentifierNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs):
        super().__init__('identifier', **kwargs)
        dp = self.declare_parameter
        dp('params_file', '', _desc('nominal robot parameter file (default: '
                                    'flexbot_description m16ib20_nominal.yaml)'))
        dp('rate', 2000.0, _desc('servo sample rate [Hz] (validation of the band)', 10.0,
                                        20000.0))
        dp('block_duration', idf.DEFAULT_BLOCK, _desc('seconds of sweep per servo iteration',
                                                        0.5, 3600.0))
        dp('fade', idf.DEFAULT_FADE, _desc('raised-cosine fade at each end of a sweep block [s]',
                                                0.0, 60.0))
        dp('tone_excursion', idf.TONE_EXCURSION,
           _desc('bound [rad, load side] of the predicted excursion of a sine-by-sine tone; '
                 'each tone\'s torque is lowered to meet it (identification.tone_excursion)',
                 1e-4, 10.0))
        dp('resolution', idf.DEFAULT_RESOLUTION, _desc('bin width of the sweep H1 [Hz]', 1e-3,
                                                                100.0))
        dp('min_coherence', idf.MIN_COHERENCE, _desc('points below it are left out of the fit',
                                                             0.0, 1.0))
        dp('two_mass_band', list(idf.TWO_MASS_BAND), _desc('fit band of eq 2.7, J1-J3 [Hz]'))
        dp('inertia_band', list(idf.INERTIA_BAND), _desc('fit band of eq 3.17, J4-J6 [Hz]'))
        dp('record_dir', 'out/identification', _desc('where goal.record and the step\'s IMU '
                                                     'record go'))
        dp('service_timeout', 10.0, _desc('seconds to wait for a servo service', 0.1,
                                                    3600.0))
        dp('iteration_timeout', 600.0, _desc('wall-clock limit of one servo iteration [s]',
                                                     1.0, 86400.0))
        dp('step_load_source', 'imu',
           _desc("where the step method's k_j, d_j come from: 'imu' (the tool IMU, "
                 "/flexbot/imu, as sec 5.4 measured the robot) or 'load_position' "
                 "(/flexbot/load/joint_states: a real robot's load-side encoder; in the "
                 "simulator its ground truth, for sim studies only). The other is reported "
                 "beside it when there", read_only=True))
        for name in ('two_mass_band', 'inertia_band'):       # a bad start: exit 2
            band = list(self.get_parameter(name).value)
            if len(band) != 2 or not all(math.isfinite(x) for x in band) or \
                    not 0.0 < band[0] < band[1]:
                raise ValueError(f'{name} must be [low, high] with 0 < low < high Hz, got '
                                 f'{band}')
        self.step_source = self.get_parameter('step_load_source').value
        if self.step_source not in idf.STEP_SOURCES:
            raise ValueError(f'step_load_source must be one of {list(idf.STEP_SOURCES)}, '
                             f'not {self.step_source!r}')
        self.params = load_robot_params(self.get_parameter('params_file').value or None)
        self.model = build_model(self.params)
        self.dt = 1.0 / float(self.get_parameter('rate').value)
        self.group = ReentrantCallbackGroup()
        g = self.group
        self.c = {
            'get_gains': self.create_client(GetGains, f'{SERVO}/get_gains', callback_group=g),
            'set_gains': self.create_client(SetGains, f'{SERVO}/set_gains', callback_group=g),
            'set_mode': self.create_client(SetMode, f'{SERVO}/set_mode', callback_group=g),
            'set_trajectory': self.create_client(SetTrajectory, f'{SERVO}/set_trajectory',
                                                 callback_group=g),
            'run_iteration': self.create_client(RunIteration, f'{SERVO}/run_iteration',
                                                callback_group=g),
            'rec_start': self.create_client(StartRecording, '/recorder/start',
                                            callback_group=g),
            'rec_stop': self.create_client(StopRecording, '/recorder/stop', callback_group=g),
        }
        self.port = None              # the ILC step's servo port (made on first use)
        self.status = None
        self.create_subscription(ServoStatus, f'{SERVO}/status', self._on_status, 10,
                                 callback_group=g)
        self.busy = threading.Lock()
        self.server = ActionServer(self, Identify, ACTION, self.execute,
                                   goal_callback=self.on_goal,
                                   cancel_callback=lambda _g: CancelResponse.ACCEPT,
                                   callback_group=g)

    def _on_status(self, msg):
        self.status = msg

    # ------------------------------------------------------------------ services
    def _call(self, name, request, timeout=None, while_waiting=None):
        """Call a service and wait (the other executor threads complete the future); None when
        it is not available or does not answer in time.  ``while_waiting()`` runs every 50 ms
        meanwhile (the IMU capture's drain)."""
        client = self.c[name]
        timeout = float(self.get_parameter('service_timeout').value) if timeout is None \
            else timeout
        if not client.wait_for_service(timeout_sec=min(timeout, 10.0)):
            return None
        future = client.call_async(request)
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        end = time.monotonic() + timeout
        while not done.wait(0.05 if while_waiting else timeout):
            if while_waiting is not None:
                while_waiting()
            if time.monotonic() >= end:
                client.remove_pending_request(future)
                return None
        return future.result()

    def on_goal(self, goal):
        if self.busy.locked():
            self.get_logger().warn('goal rejected: an identification is running')
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    # ------------------------------------------------------------------ action
    def execute(self, handle):
        result = Identify.Result()
        if not self.busy.acquire(blocking=False):
            handle.abort()
            result.message = 'an identification is already running'
            return result
        try:
            return self._execute(handle, result)
        except Exception as exc:  # noqa: BLE001 - the node stays up and says why
            self.get_logger().error(f'identification failed: {type(exc).__name__}: {exc}')
            result.success = False
            result.message = f'identification failed: {type(exc).__name__}: {exc}'
            if handle.is_active:
                handle.abort()
            return result
        finally:
            self.busy.release()

    def _config(self):
        gp = self.get_parameter
        return {'block': float(gp('block_duration').value), 'fade': float(gp('fade').value),
                'resolution': float(gp('resolution').value),
                'min_coherence': float(gp('min_coherence').value),
                'two_mass_band': tuple(gp('two_mass_band').value),
                'inertia_band': tuple(gp('inertia_band').value),
                'record_dir': str(gp('record_dir').value),
                'tone_bound': float(gp('tone_excursion').value),
                'timeout': float(gp('iteration_timeout').value)}

    def _fail(self, handle, result, message):
        self.get_logger().warn(message)
        result.success = False
        result.message = message
        handle.abort()
        return result

    def _execute(self, handle, result):
        goal = handle.request
        cfg = self._config()
        if goal.from_bag:
            return self._offline(handle, result, goal, cfg)
        try:
            spec = idf.make_spec(goal_to_dict(goal), self.params, self.dt, cfg['block'],
                                 cfg['fade'])
            tm = two_mass_parameters(self.params, spec.j, spec.posture, model=self.model)
            damping, friction = self._free_losses(spec.j)
            g = identification_gains(spec.j)
            blocks = idf.plan_blocks(spec, self.dt, tm.reduced_inertia, tm.N,
                                     damping=damping, friction=friction,
                                     tone_bound=cfg['tone_bound'],
                                     kp=float(g['kp'][spec.j]), kv=float(g['kv'][spec.j]),
                                     band=cfg['inertia_band'])
            if goal.plot_dir:
                os.makedirs(goal.plot_dir, exist_ok=True)
        except (ValueError, OSError) as exc:
            return self._fail(handle, result, f'goal refused: {exc}')
        saved = self._call('get_gains', GetGains.Request())
        if saved is None or not saved.success:
            return self._fail(handle, result, 'goal refused: the servo does not answer '
                              f'{SERVO}/get_gains (is the servo or stack running?)')
        mode_found = self.status.mode if self.status is not None else 'pid'
        ilc = spec.ilc_iterations > 0
        record = bool(goal.record) or (spec.method == 'step' and not ilc)
        rec_path = ''
        if record:
            os.makedirs(cfg['record_dir'], exist_ok=True)
            stamp = time.strftime('%Y%m%d_%H%M%S')
            rec_path = os.path.abspath(os.path.join(
                cfg['record_dir'], f'identify_{spec.joint}_{spec.method}_{stamp}.mcap'))
            r = self._call('rec_start', StartRecording.Request(path=rec_path))
            if r is None or not r.success:
                msg = 'no recorder/start' if r is None else r.message
                if goal.record:
                    return self._fail(handle, result, f'goal refused: cannot record ({msg})')
                self.get_logger().warn(f'no record for the IMU ({msg}): ground truth only')
                rec_path = ''
            else:
                rec_path = r.path or rec_path
        records, status_msg, cancelled = [], '', False
        t_wall = time.monotonic()
        timing = {'run_s': 0.0, 'convert_s': 0.0, 'bytes': 0}
        if ilc:
            return self._ilc_step(handle, result, goal, spec, cfg, saved, mode_found, rec_path,
                                  t_wall)
        # J1-J3's sweep / sine by sine: the tool IMU per sample (the load side of the
        # transmissibility), captured as the ILC step does (shaper_node.ImuCapture), one
        # subscription for the whole experiment (one per iteration missed the first samples of
        # the short sine-by-sine iterations while it was being matched)
        cap = None
        if spec.method != 'step' and spec.j in idf.FLEXIBLE:
            from flexbot_tuning.shaper_node import ImuCapture
            cap = ImuCapture(self._imu_node())
        try:
            for b in blocks:
                rec, status_msg = self._run_block(spec, b, cfg, timing, cap)
                if rec is None:
                    break
                records.append(rec)
                handle.publish_feedback(Identify.Feedback(
                    block=b.index, block_count=b.count, frequency=float(b.f_report),
                    progress=b.index / b.count, status=rec.status,
                    message=f'{spec.joint} {spec.method}: block {b.index}/{b.count} '
                            f'{rec.status} ({rec.signals["time"].size} samples)'))
                if rec.status != 'ok':
                    status_msg = (f'block {b.index}/{b.count} ended {rec.status}: '
                                  f'{rec.meta.get("message", "")} (the servo braked)')
                    break
                if handle.is_cancel_requested:
                    cancelled = True
                    break
        finally:
            if cap is not None:
                cap.close()
            restore_msg = self._restore(saved, mode_found, rec_path)
        result.record_path = rec_path if goal.record else ''
        wall = time.monotonic() - t_wall
        if cancelled:
            result.message = (f'cancelled after block {len(records)}/{len(blocks)}; '
                              f'servo restored{restore_msg}')
            handle.canceled()
            return result
        if status_msg or len(records) != len(blocks):
            return self._fail(handle, result, f'{spec.joint} {spec.method} stopped: '
                              f'{status_msg}; servo restored{restore_msg}')
        # the step's IMU from the record
        imu_dir = None
        if spec.method == 'step':
            q_hold = np.asarray(blocks[0].trajectory['positions'][1], dtype=float)
            try:
                imu_dir = idf.imu_direction(self.model, q_hold, spec.j)
            except ValueError as exc:
                self.get_logger().warn(str(exc))
            if rec_path and imu_dir is not None:
                try:
                    recs, _, _ = load_records(rec_path, spec.joint, 'step', with_imu=True)
                    records[-1].imu_t, records[-1].imu_acc = recs[-1].imu_t, recs[-1].imu_acc
                except ValueError as exc:
                    self.get_logger().warn(f'IMU not read from {rec_path}: {exc}')
            if not goal.record and rec_path:
                try:
                    os.remove(rec_path)
                except OSError:
                    pass
        t_fit = time.monotonic()
        try:
            res = self._identify(records, spec.joint, spec.method, spec, cfg, imu_dir)
        except ValueError as exc:
            return self._fail(handle, result, f'estimation failed: {exc}')
        t_fit = time.monotonic() - t_fit
        _fill_result(result, res)
        if goal.plot_dir:
            result.plot_paths = self._plots(res, spec, goal.plot_dir)
        result.success = True
        result.message = (f'{res.message}; {len(records)} iterations, {wall:.1f} s wall '
                          f'(servo {timing["run_s"]:.1f} s, signals '
                          f'{timing["bytes"] / 1e6:.1f} MB converted in '
                          f'{timing["convert_s"]:.2f} s, estimate+fit {t_fit:.2f} s); servo '
                          f'restored{restore_msg}')
        if spec.method != 'step' and spec.j in idf.FLEXIBLE:
            gaps = sum(idf.imu_on_grid(r) is None for r in records)
            if gaps:
                result.message += (f'; the IMU missed samples in {gaps} of {len(records)} '
                                   'iterations: no load side, the motor side\'s fit alone')
        capped = [b for b in blocks if b.excitation is not None and
                  b.excitation['type'] == 'sine_by_sine' and
                  b.excitation['amplitude'] < spec.amplitude]
        if capped:
            result.message += ('; tones capped [Hz: N m]: ' + ', '.join(
                f'{b.f_report:g}: {b.excitation["amplitude"]:.2f}' for b in capped))
        self.get_logger().info(result.message)
        handle.succeed()
        return result

    def _ilc_step(self, handle, result, goal, spec, cfg, saved, mode_found, rec_path, t_wall):
        """The step with ILC (sec 5.4): flexbot_tuning.shaping.identify_step, the shaper's own
        routine, through the shaper's servo port (servo/set_trajectory with an added
        feedforward, run_iteration with the signals, the IMU captured per sample); eqs
        5.1-5.6 on the best run's IMU (k_j, d_j with step_load_source imu) and on its load
        position (the sim's ground truth, reported beside)."""
        from flexbot_tuning import shaping
        from flexbot_tuning.shaper_node import ServicePort
        n_it = spec.ilc_iterations
        if self.port is None:
            self.port = ServicePort(self, self.group, self.dt,
                                    float(self.get_parameter('service_timeout').value) +
                                    cfg['timeout'])
            if getattr(self, '_cap_node', None) is not None:
                self.port._cap_node = self._cap_node       # one capture node, one name

        def feedback(fb):
            handle.publish_feedback(Identify.Feedback(
                block=int(fb.iteration), block_count=n_it, frequency=0.0,
                progress=min(1.0, fb.iteration / n_it), status='ok',
                message=f'{spec.joint} step {fb.message} (motor error 2-norm '
                        f'{fb.motor_error_norm:.4g} rad)'))
        ident = err = None
        cancelled = False
        try:
            r = self._call('set_mode', SetMode.Request(mode='pid'))
            if r is None or not r.success:
                raise shaping.ShapingError(f'set_mode pid refused: '
                                           f'{r.message if r else "no answer"}')
            ident, notes = shaping.identify_step(
                self.port, self.params, self.model, spec.j, spec.posture, n_it,
                amplitude=spec.amplitude, feedback=feedback,
                cancelled=lambda: handle.is_cancel_requested, method=idf.STEP_METHOD,
                load_source=self.step_source)
        except shaping.Cancelled:
            cancelled = True
        except shaping.ShapingError as exc:
            err = str(exc)
        finally:
            restore_msg = self._restore(saved, mode_found, rec_path)
        result.record_path = rec_path if goal.record else ''
        if cancelled:
            result.message = f'cancelled after the current ILC iteration; servo restored' \
                             f'{restore_msg}'
            handle.canceled()
            return result
        if err is not None:
            return self._fail(handle, result, f'{spec.joint} step with ILC stopped: {err}; '
                              f'servo restored{restore_msg}')
        st = self._ilc_step_analysis(ident, spec)
        n_run = len(ident.ilc_norms)
        res = idf.step_result(spec.joint, st, ident.Jl,
                              note=f' with ILC ({n_run} iterations, motor error 2-norm '
                                   f'{ident.ilc_norms[0]:.3g} -> {min(ident.ilc_norms):.3g} rad)',
                              source=self.step_source)
        _fill_result(result, res)
        if goal.plot_dir:
            result.plot_paths = self._plots(res, spec, goal.plot_dir)
        result.success = True
        result.message = (f'{res.message}; {time.monotonic() - t_wall:.1f} s wall'
                          + (f'; {"; ".join(notes)}' if notes else '') +
                          f'; servo restored{restore_msg}')
        self.get_logger().info(result.message)
        handle.succeed()
        return result

    def _ilc_step_analysis(self, ident, spec):
        """The step analysis dict of :func:`identification.step_result` from the shaper's
        Identified: eqs 5.1-5.6 on the best run's IMU and on its load position (both done by
        shaping.Procedure.identify, k_j and d_j from step_load_source), its window from the end
        of the move to the end of the hold, and the run as a Record for the plots."""
        from flexbot_tuning import shaping
        last = ident.runs[1]
        t = last.time
        t0 = shaping.ID_REST + shaping.ID_STEP['rise_time'] + 0.01
        window = (t0, t0 + shaping.ID_STEP['hold'] - 0.02)
        n = len(t)
        sig = {'time': t, 'load_position': last.load, 'load_position_ref': last.load_ref,
               'motor_position': last.motor, 'excitation': np.zeros((n, 6)),
               'motor_velocity': np.vstack([np.zeros((1, 6)), np.diff(last.motor, axis=0)]) /
               last.dt}
        rec = idf.Record('step', 'ok', last.dt, {}, sig, start_time=0.0)
        st = {'position': ident.step_position, 'imu': ident.step_imu,
              'imu_error': ident.imu_error, 'window': window, 'record': rec,
              'single_mass': ident.single_mass}
        if ident.imu_signal is not None:
            st['imu_signal'] = ident.imu_signal
        if last.imu is not None:
            rec.imu_t, rec.imu_acc = t, last.imu
        return st

    def _free_losses(self, j):
        """Motor-side viscous damping (motor and load friction, the servo's Table 2.1 velocity
        gain) and Coulomb friction of joint j in the nominal model, for the tone cap."""
        p = self.params
        N = float(p.gear_ratio[j])
        kv = float(identification_gains(j)['kv'][j])
        damping = float(p.motor_damping[j]) + float(p.load_damping[j]) / N ** 2 + kv
        friction = float(p.motor_coulomb[j]) + float(p.load_coulomb[j]) / N
        return damping, friction

    def _identify(self, records, joint, method, spec, cfg, imu_dir):
        j = idf.JOINT_NAMES.index(joint)
        N = float(self.params.gear_ratio[j])
        Jl = None
        if method == 'step':
            q = spec.posture if spec is not None else records[0].signals['load_position_ref'][0]
            Jl = two_mass_parameters(self.params, j, q, model=self.model).Jl
        band = cfg['two_mass_band'] if j in idf.FLEXIBLE else cfg['inertia_band']
        friction = float(self.params.motor_coulomb[j]) + float(self.params.load_coulomb[j]) / N
        imu = None
        if method != 'step' and j in idf.FLEXIBLE:
            # the load side from the tool IMU (nominal kinematics at the posture the servo
            # held); never the sim's ground truth
            q = spec.posture if spec is not None else records[0].signals['load_position_ref'][0]
            try:
                imu = idf.imu_load(self.model, q, j)
            except ValueError as exc:
                self.get_logger().warn(f'no load side from the IMU: {exc}')
        return idf.identify(records, joint, method, N, Jl=Jl, band=band, friction=friction,
                            settle=spec.settle if spec is not None else idf.DEFAULT_SETTLE,
                            frequencies=spec.frequencies if spec is not None else None,
                            imu_dir=imu_dir[0] if imu_dir is not None else None,
                            resolution=cfg['resolution'], imu=imu,
                            step_source=self.step_source,
                            load_damping=float(self.params.load_damping[j]),
                            imu_lever_arm=imu_dir[1] if imu_dir is not None else 1.0,
                            coulomb_velocity=float(self.params.coulomb_velocity[j]))

    def _run_block(self, spec, b, cfg, timing, cap=None):
        """One servo iteration; returns (Record or None, error message).  ``cap``: the IMU
        capture (its samples of the iteration go into the Record's imu_acc)."""
        if b.excitation is not None:
            ex = b.excitation
            msg = Excitation(type=ex['type'], joint=ex['joint'], amplitude=float(ex['amplitude']),
                             f_start=float(ex.get('f_start', 0.0)),
                             f_end=float(ex.get('f_end', 0.0)),
                             duration=float(ex.get('duration', 0.0)),
                             logarithmic=bool(ex.get('logarithmic', False)),
                             frequencies=[float(f) for f in ex.get('frequencies', [])],
                             dwell=float(ex.get('dwell', 0.0)),
                             settle=float(ex.get('settle', 0.0)),
                             fade=float(ex.get('fade', 0.0)),
                             amplitudes=[float(a) for a in ex.get('amplitudes', [])],
                             posture=[float(x) for x in ex['posture']])
            r = self._call('set_mode', SetMode.Request(mode='identification', excitation=msg))
            if r is None or not r.success:
                return None, f'set_mode refused: {r.message if r else "no answer"}'
        else:
            r = self._call('set_mode', SetMode.Request(mode='pid'))
            if r is None or not r.success:
                return None, f'set_mode pid refused: {r.message if r else "no answer"}'
            tr = JointTrajectory(joint_names=list(idf.JOINT_NAMES))
            for t, q in zip(b.trajectory['time'], b.trajectory['positions']):
                sec = int(math.floor(t))
                tr.points.append(JointTrajectoryPoint(
                    positions=[float(x) for x in q], velocities=[0.0] * 6,
                    accelerations=[0.0] * 6,
                    time_from_start=rclpy.duration.Duration(
                        seconds=sec, nanoseconds=int(round((t - sec) * 1e9))).to_msg()))
            r = self._call('set_trajectory', SetTrajectory.Request(trajectory=tr))
            if r is None or not r.success:
                return None, f'set_trajectory refused: {r.message if r else "no answer"}'
        t0 = time.monotonic()
        if cap is not None:
            cap.drain()
        r = self._call('run_iteration', RunIteration.Request(return_signals=True,
                                                             timeout=cfg['timeout']),
                       timeout=cfg['timeout'] + 30.0,
                       while_waiting=cap.drain if cap is not None else None)
        timing['run_s'] += time.monotonic() - t0
        imu = None
        if r is not None and cap is not None and cap.matched and len(r.signals.time):
            st = r.result.start_time
            imu = cap.samples(st.sec * 1_000_000_000 + st.nanosec, len(r.signals.time),
                              int(round((float(r.result.sample_time) or self.dt) * 1e9)))
        if r is None:
            return None, 'run_iteration did not answer'
        res = r.result
        t1 = time.monotonic()
        try:
            sig = signals_to_arrays(r.signals)
        except ValueError as exc:
            return None, f'{res.status}: {r.message} (no signals: {exc})'
        timing['convert_s'] += time.monotonic() - t1
        timing['bytes'] += sum(a.nbytes for a in sig.values())
        t_start = res.start_time.sec + 1e-9 * res.start_time.nanosec
        rec = idf.Record(res.task, res.status, float(res.sample_time) or self.dt,
                         gains_to_arrays(res.gains), sig, start_time=t_start,
                         meta={'message': res.message, 'iteration': int(res.iteration)})
        if imu is not None:
            rec.imu_acc = imu                    # on the sample grid (NaN: no sample)
        return rec, ''

    def _imu_node(self):
        """The IMU capture's own node, never spun (see shaper_node.ImuCapture): the ILC step's
        port's when it exists, else one made once."""
        if self.port is not None:
            return self.port._capture_node()
        if getattr(self, '_cap_node', None) is None:
            self._cap_node = rclpy.create_node(f'{self.get_name()}_imu_capture',
                                               context=self.context)
        return self._cap_node

    def _restore(self, saved, mode_found, rec_path=''):
        """Back to the mode and gains found, and the experiment's record stopped when one was
        started (``rec_path``); '' or a note of what could not be restored."""
        note = ''
        r = self._call('set_mode', SetMode.Request(mode='pid'))
        if r is None or not r.success:
            note += f'; set_mode pid failed ({r.message if r else "no answer"})'
        if mode_found not in ('pid', 'identification', ''):
            note += (f'; the servo was in {mode_found} mode, left in pid (its C_t and Q are '
                     'not published, so they cannot be restored)')
        gains = [JointGains(name=g.name, kp=g.kp, kv=g.kv, ki=g.ki) for g in saved.gains]
        r = self._call('set_gains', SetGains.Request(gains=gains))
        if r is None or not r.success:
            note += f'; set_gains failed ({r.message if r else "no answer"})'
        if rec_path:
            r = self._call('rec_stop', StopRecording.Request())
            if r is None or not r.success:
                note += '; recorder/stop failed'
        return note

    def _offline(self, handle, result, goal, cfg):
        joint = goal.joint or None
        if joint is not None and joint not in idf.JOINT_NAMES:
            return self._fail(handle, result, f'goal refused: unknown joint {joint!r}')
        method = goal.method or None
        if method is not None and method not in idf.METHODS:
            return self._fail(handle, result, f'goal refused: unknown method {method!r}')
        try:
            records, joint, kind = load_records(goal.from_bag, joint, method)
        except (ValueError, OSError) as exc:
            return self._fail(handle, result, f'bag refused: {exc}')
        if method is None:
            method = 'step' if kind == 'step' else self._method_of(records, joint)
        spec = None
        try:
            d = goal_to_dict(goal)
            d.update(joint=joint, method=method)
            if method == 'sine_by_sine' and not d['frequencies']:
                d['frequencies'] = [1.0]          # read back from the record
            spec = idf.make_spec(d, self.params, self.dt)
            if method == 'sine_by_sine' and not goal.frequencies:
                spec.frequencies = None
            # the posture the servo held (its reference): the step's J_l, the IMU's map
            spec.posture = records[0].signals['load_position_ref'][0].copy()
        except ValueError as exc:
            return self._fail(handle, result, f'goal refused: {exc}')
        imu_dir = None
        if method == 'step':
            j = idf.JOINT_NAMES.index(joint)
            ref = records[0].signals['load_position_ref'][:, j]
            q_hold = spec.posture.copy()
            q_hold[j] = ref[int(np.argmax(np.abs(ref - ref[0])))]
            try:
                imu_dir = idf.imu_direction(self.model, q_hold, j)
            except ValueError:
                imu_dir = None
        handle.publish_feedback(Identify.Feedback(block=len(records), block_count=len(records),
                                                  progress=1.0, status='ok',
                                                  message=f'{len(records)} iterations read'))
        try:
            res = self._identify(records, joint, method, spec, cfg, imu_dir)
        except ValueError as exc:
            return self._fail(handle, result, f'estimation failed: {exc}')
        _fill_result(result, res)
        if goal.plot_dir:
            os.makedirs(goal.plot_dir, exist_ok=True)
            result.plot_paths = self._plots(res, spec, goal.plot_dir)
        result.success = True
        result.message = f'{res.message} (from {goal.from_bag})'
        result.record_path = goal.from_bag
        handle.succeed()
        return result

    @staticmethod
    def _method_of(records, joint):
        """sweep or sine_by_sine from the excitation: tones separated by zero gaps are sine by
        sine."""
        j = idf.JOINT_NAMES.index(joint)
        u = np.asarray(records[0].signals['excitation'])[:, j]
        return 'sine_by_sine' if len(idf._runs(u, 20)) > 1 or len(records) > 1 and \
            np.count_nonzero(u == 0) > 0.1 * u.size else 'sweep'

    def _plots(self, res, spec, plot_dir):
        try:
            from flexbot_tuning import identification_plots as ip
            j = idf.JOINT_NAMES.index(res.joint)
            q = spec.posture if spec is not None else None
            nominal = two_mass_parameters(self.params, j, q, model=self.model)
            return ip.plot_result(res, plot_dir, nominal=nominal)
        except Exception as exc:  # noqa: BLE001 - plots are a by-product
            self.get_logger().warn(f'plots not written: {exc}')
            return []


def main(args=None):
    return run_supervision_node(IdentifierNode, 'identifier', f'identifier ready: action {ACTION}', args=args)


if __name__ == '__main__':
    sys.exit(main())
