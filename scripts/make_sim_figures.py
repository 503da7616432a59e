#!/usr/bin/env python3
"""Per-joint two-mass table and the Bode plots of u -> dtheta_m for J1-J3 and J4-J6.

Prints a Markdown table per joint (gear ratio, reduced inertia J_m + J_l/N^2, antiresonance and
resonance at the identification posture, eq. 2.7; for J4-J6 also the largest deviation from the
damped inertia of eq. 3.17 below 10 Hz) and writes
* docs/figures/bode_u_to_dtheta_m_j1_j3.png: magnitude and phase of eq. 2.7 for J1-J3 from 1 to
  100 Hz in the style of Figs 2.9-2.11, the linear joint with the drive (flexbot_sim.drive:
  current loop, transport delay) dashed, and the frequency response MEASURED on the simulator
  core (each joint alone, the others locked, friction and transmission error off, drive on, a
  multisine torque command) as markers;
* docs/figures/bode_u_to_dtheta_m_j4_j6.png: the wrist in the style of Figs 3.6-3.8 from 1 to
  400 Hz: the damped inertia of eq. 3.17 (crosses, as the dissertation's black crosses), the
  linear joint with the drive (lines) and the simulator (markers): a damped inertia to ~10 Hz,
  departing above (the reducer modes, J5/J6's drive-train shaft mode, the drive's lag).

Usage: python scripts/make_sim_figures.py [--out PATH] [--out-wrist PATH]
"""
import argparse
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(ROOT, 'ros2_ws', 'src', 'flexbot_sim'))

import matplotlib  # noqa: E402

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from flexbot_description import linearize as lin  # noqa: E402
from flexbot_sim.drive import DriveParams, sampled_frequency_response  # noqa: E402
from flexbot_sim.dynamics import FlexibleJointRobot, measure_joint_frf  # noqa: E402
from flexbot_sim.truth import load_truth_params as load_robot_params  # noqa: E402


def table(params, posture='identification') -> str:
    q = params.posture(posture)
    rows = ['| joint | reducer | N | J_m + J_l/N^2 [kg m^2] | J_l [kg m^2] | k_j [N m/rad] | '
            'antiresonance [Hz] | resonance [Hz] | eq 2.7 vs eq 3.17 below 10 Hz [dB] |',
            '|---|---|---|---|---|---|---|---|---|']
    f = np.geomspace(0.5, 10.0, 200)
    for i in range(6):
        tm = lin.two_mass_parameters(params, i, q)
        f_ar, f_r = lin.antiresonance_resonance(tm)
        full = lin.two_mass_tf(tm, 'dtheta_m/u')(2j * np.pi * f)
        di = lin.two_mass_tf(tm, 'damped_inertia')(2j * np.pi * f)
        dev = np.max(np.abs(20 * np.log10(np.abs(full) / np.abs(di))))
        kind = 'RV' if params.te_harmonic[i] == 8 else 'harmonic drive'
        rows.append(f'| J{i + 1} | {kind} | {tm.N:g} | {tm.reduced_inertia:.3g} | {tm.Jl:.3g} | '
                    f'{tm.kj:.3g} | {f_ar:.1f} | {f_r:.1f} | {dev:.1f} |')
    return '\n'.join(rows)


def bode(params, out_path, posture='identification'):
    q = params.posture(posture)
    robot = FlexibleJointRobot(params, q0=q)
    robot.set_switches(friction=False, transmission_error=False)
    drive = DriveParams.of(params)
    f = np.geomspace(1.0, 100.0, 1500)
    colors = ['tab:blue', 'tab:red', 'tab:green']
    fig, (ax_m, ax_p) = plt.subplots(2, 1, sharex=True, figsize=(8, 7))
    for i in range(3):
        tm = lin.two_mass_parameters(params, i, q)
        g = lin.two_mass_tf(tm, 'dtheta_m/u')(2j * np.pi * f)
        ax_m.semilogx(f, 20 * np.log10(np.abs(g)), color=colors[i], label=f'J{i + 1} eq. 2.7')
        ax_p.semilogx(f, np.degrees(np.unwrap(np.angle(g))), color=colors[i])
        gd = sampled_frequency_response(tm, drive, i, f)
        ax_m.semilogx(f, 20 * np.log10(np.abs(gd)), '--', lw=0.8, color=colors[i])
        ax_p.semilogx(f, np.degrees(np.unwrap(np.angle(gd))), '--', lw=0.8, color=colors[i],
                      label=f'J{i + 1} with the drive' if i == 0 else None)
        fm, hm = measure_joint_frf(robot, i, q, f_lo=1.0, f_hi=100.0, period=2.0, settle=3.0)
        ax_m.semilogx(fm, 20 * np.log10(np.abs(hm)), 'x', ms=4, color=colors[i],
                      label=f'J{i + 1} simulator (others locked)')
        ax_p.semilogx(fm, np.degrees(np.unwrap(np.angle(hm))), 'x', ms=4, color=colors[i])
    ax_m.set_ylabel('magnitude [dB] (rad/s per N m)')
    ax_p.set_ylabel('phase [deg]')
    ax_p.set_xlabel('frequency [Hz]')
    ax_m.set_title(r'$u \rightarrow \dot\theta_m$ at the identification posture '
                   '(cf. Figs 2.9-2.11); dashed: with the drive')
    for ax in (ax_m, ax_p):
        ax.grid(True, which='both', alpha=0.3)
        ax.set_xlim(1, 100)
    ax_m.legend(fontsize=8, ncol=2)
    ax_p.legend(fontsize=8)
    fig.tight_layout()
    os.makedirs(os.path.dirname(out_path), exist_ok=True)
    fig.savefig(out_path, dpi=120)
    plt.close(fig)


def bode_wrist(params, out_path, posture='identification'):
    """J4-J6 like Figs 3.6-3.8: eq. 3.17 (crosses), the joint with the drive, the simulator."""
    q = params.posture(posture)
    robot = FlexibleJointRobot(params, q0=q)
    robot.set_switches(friction=False, transmission_error=False)
    drive = DriveParams.of(params)
    f = np.geomspace(1.0, 400.0, 1500)
    fx = np.geomspace(1.0, 400.0, 40)
    fig, axes = plt.subplots(2, 3, sharex=True, figsize=(13, 6.5))
    for c, i in enumerate(range(3, 6)):
        ax_m, ax_p = axes[0, c], axes[1, c]
        tm = lin.two_mass_parameters(params, i, q)
        di = lin.two_mass_tf(tm, 'damped_inertia')(2j * np.pi * fx)
        gd = sampled_frequency_response(tm, drive, i, f)
        fm, hm = measure_joint_frf(robot, i, q, f_lo=1.0, f_hi=400.0, period=2.0, settle=3.0)
        ax_m.semilogx(fx, 20 * np.log10(np.abs(di)), 'kx', ms=5, label='damped inertia, eq. 3.17')
        ax_p.semilogx(fx, np.degrees(np.angle(di)), 'kx', ms=5)
        ax_m.semilogx(f, 20 * np.log10(np.abs(gd)), color='tab:blue', lw=1.2,
                      label='two-mass + drive (drive.py)')
        ax_p.semilogx(f, np.degrees(np.unwrap(np.angle(gd))), color='tab:blue', lw=1.2)
        ax_m.semilogx(fm, 20 * np.log10(np.abs(hm)), 'o', ms=2.5, mfc='none', color='tab:blue',
                      alpha=0.6, label='simulator (others locked)')
        ax_p.semilogx(fm, np.degrees(np.unwrap(np.angle(hm))), 'o', ms=2.5, mfc='none',
                      color='tab:blue', alpha=0.6)
        for ax in (ax_m, ax_p):
            ax.axvline(10.0, color='grey', lw=0.8, ls=':')
            ax.grid(True, which='both', alpha=0.3)
            ax.set_xlim(1, 400)
        shaft = (f'; shaft mode {drive.shaft_frequency_hz[i]:g} Hz'
                 if drive.has_shaft[i] else '')
        ax_m.set_title(f'J{i + 1} (cf. Fig. 3.{i + 3}){shaft}', fontsize=10)
        ax_p.set_xlabel('frequency [Hz]')
    axes[0, 0].set_ylabel('magnitude [dB] (rad/s per N m)')
    axes[1, 0].set_ylabel('phase [deg]')
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(r'wrist $u \rightarrow \dot\theta_m$ at the identification posture: a damped '
                 'inertia to ~10 Hz (dotted), departing above', fontsize=11)
    fig.tight_layout()
    os.makedirs(os.path.dirname(out_path), exist_ok=True)
    fig.savefig(out_path, dpi=110)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--out', default=os.path.join(ROOT, 'docs', 'figures',
                                                  'bode_u_to_dtheta_m_j1_j3.png'))
    ap.add_argument('--out-wrist', default=os.path.join(ROOT, 'docs', 'figures',
                                                        'bode_u_to_dtheta_m_j4_j6.png'))
    args = ap.parse_args()
    params = load_robot_params()
    print('Two-mass model per joint at the identification posture '
          f'q = {params.posture("identification").tolist()} rad, payload '
          f'{params.payload.mass:g} kg (eq. 2.7; undamped antiresonance sqrt(k_j/J_l), '
          'resonance sqrt(k_j (1/J_l + 1/(N^2 J_m)))):\n')
    print(table(params))
    bode(params, args.out)
    print(f'\nwrote {args.out}')
    bode_wrist(params, args.out_wrist)
    print(f'wrote {args.out_wrist}')


if __name__ == '__main__':
    main()
