"""Plots of a shaping outcome in the shape of the dissertation's Figs 5.4-5.11 and 5.16-5.19
(matplotlib, Agg; no rclpy).  :func:`write_plots` returns the paths written."""
from __future__ import annotations

import os

import numpy as np

from flexbot_tuning.shaping import JOINT_NAMES, LEAD_IN, Outcome, _pad, load_errors


def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _gear(run, j):
    """N of joint j from a run (motor reference / load reference where the load is not 0)."""
    i = int(np.argmax(np.abs(run.load_ref[:, j])))
    return run.motor_ref[i, j] / run.load_ref[i, j] if run.load_ref[i, j] else 1.0


def tool_positions(model, q):
    """tool0 origin [m] for every row of q (T, 6) (pinocchio forward kinematics)."""
    import pinocchio as pin
    data = model.createData()
    fid = model.getFrameId('tool0')
    out = np.empty((len(q), 3))
    for k, qk in enumerate(np.asarray(q, float)):
        pin.framesForwardKinematics(model, data, qk)
        out[k] = data.oMf[fid].translation
    return out


def write_plots(out: Outcome, directory, model=None, prefix=''):
    plt = _plt()
    os.makedirs(directory, exist_ok=True)
    paths = []

    def save(fig, name):
        path = os.path.join(directory, f'{prefix}{name}.png')
        fig.tight_layout()
        fig.savefig(path, dpi=90)
        plt.close(fig)
        paths.append(path)

    for ident in out.identified:                     # Figs 5.4 and 5.5
        j = JOINT_NAMES.index(ident.joint)
        first, last = ident.runs
        t = first.time
        fig, ax = plt.subplots(3, 1, figsize=(9, 9))
        gear = _gear(first, j)
        ax[0].plot(t, first.motor_ref[:, j] / gear, '-.', label='desired (motor / N)')
        ax[0].plot(t, first.motor[:, j] / gear, label='before ILC')
        ax[0].plot(t, last.motor[:, j] / gear, ':', label=f'after {len(ident.ilc_norms)} ILC '
                   'iterations')
        ax[0].set_ylabel('motor / N [rad]')
        ax[0].set_title(f'{ident.joint}: motor-side step tracking (Fig 5.4)')
        ax[0].legend()
        ax[1].plot(t, first.load_ref[:, j], '-.', label='desired')
        ax[1].plot(t, first.load[:, j], label='load, before ILC')
        ax[1].plot(t, last.load[:, j], ':', label='load, after ILC')
        ax[1].set_ylabel('load [rad]')
        ax[1].set_xlabel('t [s]')
        ax[1].set_title(f'load-side step response (Fig 5.5): f_d {ident.f_d:.3f} Hz, zeta '
                        f'{ident.zeta:.4f}, k_j {ident.kj:.4g}, d_j {ident.dj:.4g} (from the '
                        f'{"IMU" if ident.source == "imu" else "load position"})')
        ax[1].legend()
        ax[2].semilogy(np.arange(1, len(ident.ilc_norms) + 1), ident.ilc_norms, 'o-')
        ax[2].set_xlabel('ILC iteration')
        ax[2].set_ylabel('motor error 2-norm / N [rad]')
        save(fig, f'ilc_step_{ident.joint}')

    t = out.before.time
    for j, corr in out.corrections.items():           # Figs 5.6 and 5.7
        fig, ax = plt.subplots(2, 1, figsize=(9, 7))
        ax[0].plot(t, out.desired[:, j], ':', label='desired')
        ax[0].plot(t, out.before.load[:, j], '-.', label='unshaped (simulated robot)')
        ax[0].plot(t, out.predicted[j], label='single-mass model (eq 5.8)')
        ax[0].set_ylabel('load [rad]')
        ax[0].set_title(f'{JOINT_NAMES[j]}: load-side step response comparison (Fig 5.6)')
        ax[0].legend()
        ax[1].plot(t, corr)
        ax[1].set_ylabel('delta theta_d,l [rad]')
        ax[1].set_xlabel('t [s]')
        ax[1].set_title('trajectory correction, eq 5.9 (Fig 5.7)')
        save(fig, f'correction_{JOINT_NAMES[j]}')

    n = max(len(out.before.load), len(out.after.load))
    tt = np.arange(n) * out.before.dt
    e0, e1 = load_errors(out.desired, out.before, n), load_errors(out.desired, out.after, n)
    for i, jn in enumerate(out.joints):                 # Figs 5.8-5.11, 5.16
        j = JOINT_NAMES.index(jn)
        fig, ax = plt.subplots(2, 1, figsize=(9, 7))
        ax[0].plot(tt, _pad(out.desired, n)[:, j], ':', label='desired')
        ax[0].plot(tt, _pad(out.before.load, n)[:, j], '-.', label='unshaped')
        ax[0].plot(tt, _pad(out.after.load, n)[:, j], label=out.method)
        ax[0].set_ylabel('load [rad]')
        ax[0].set_title(f'{jn}: compensated response (Figs 5.8-5.11), error 2-norm '
                        f'{out.load_error_before[i]:.4g} -> {out.load_error_after[i]:.4g} rad '
                        f'({-out.reduction[i]:+.1f} %)')
        ax[0].legend()
        ax[1].plot(tt, e0[:, j], '-.', label='unshaped')
        ax[1].plot(tt, e1[:, j], label=out.method)
        for w in out.windows:
            ax[1].axvline(w[0] + LEAD_IN, color="0.8", lw=0.8)       # plot time: lead-in first
        ax[1].set_ylabel('load error [rad]')
        ax[1].set_xlabel('t [s]')
        ax[1].legend()
        save(fig, f'compensated_{jn}_{out.method}')

    if model is not None and len(out.joints) > 1:       # Figs 5.17-5.19
        p_des = tool_positions(model, _pad(out.desired, n))
        p0 = tool_positions(model, _pad(out.before.load, n))
        p1 = tool_positions(model, _pad(out.after.load, n))
        fig, ax = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
        for k, axis in enumerate('XYZ'):
            ax[k].plot(tt, 1e3 * (p_des[:, k] - p0[:, k]), '-.', label='unshaped')
            ax[k].plot(tt, 1e3 * (p_des[:, k] - p1[:, k]), label=out.method)
            ax[k].set_ylabel(f'{axis} error [mm]')
            ax[k].set_title(f'tool0 position error along {axis} (Fig 5.{17 + k})')
        ax[0].legend()
        ax[2].set_xlabel('t [s]')
        save(fig, f'tool_error_xyz_{out.method}')
    return paths
