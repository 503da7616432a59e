"""Plots of an identification in the shape of Figs 2.9-2.14 and 3.6-3.8 (matplotlib Agg; no
rclpy).

* :func:`bode` -- u -> dtheta_m magnitude [dB] and phase [deg] over frequency [Hz, log]: sweep
  points as circles, sine-by-sine points as crosses (the dissertation's markers), the fitted
  model as a solid line and any reference models (``models``: label -> TwoMass or callable
  f -> H) as lines, e.g. the nominal eq 2.7 (the node) and the truth's eq 2.7 (the scripts,
  which may read the simulator's truth to judge; the node never does).
* :func:`step_plot` -- the load position and the IMU's tangential acceleration of a step with
  the fitted damped sinusoid window (sec 5.3).
* :func:`plot_result` -- the figures of one Result into a directory; returns the paths.
"""
from __future__ import annotations

import os

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ['bode', 'step_plot', 'plot_result', 'model_frf']


def model_frf(model, f):
    """H(j 2 pi f) of a TwoMass (eq 2.7), a fit with .frf, or a callable."""
    if hasattr(model, 'frf'):
        return np.asarray(model.frf(f))
    if callable(model):
        return np.asarray(model(f))
    from flexbot_description.linearize import two_mass_tf
    tf = two_mass_tf(model)
    return np.asarray(tf(2j * np.pi * np.asarray(f))).reshape(-1)


def bode(path, title, points=(), models=(), f_range=None, phase=True):
    """points: sequence of (label, f, H, marker) with marker 'o' (sweep) or 'x' (sine by sine);
    models: sequence of (label, model, style).  Writes ``path``; returns it."""
    fig, axes = plt.subplots(2 if phase else 1, 1, figsize=(7.5, 6.5 if phase else 4.0),
                             sharex=True, squeeze=False)
    axm = axes[0, 0]
    axp = axes[1, 0] if phase else None
    fmin, fmax = np.inf, 0.0
    for label, f, H, marker in points:
        f = np.asarray(f)
        H = np.asarray(H)
        fmin, fmax = min(fmin, f.min()), max(fmax, f.max())
        kw = dict(marker=marker, linestyle='none', label=label, markersize=4 if marker == 'o'
                  else 6)
        if marker == 'o':
            kw.update(markerfacecolor='none')
        axm.semilogx(f, 20 * np.log10(np.abs(H)), **kw)
        if axp is not None:
            axp.semilogx(f, np.degrees(np.angle(H)), **kw)
    if f_range is None:
        f_range = (fmin, fmax) if fmax > 0 else (1.0, 100.0)
    fg = np.geomspace(f_range[0], f_range[1], 800)
    for label, model, style in models:
        H = model_frf(model, fg)
        axm.semilogx(fg, 20 * np.log10(np.abs(H)), style, label=label, linewidth=1.3)
        if axp is not None:
            axp.semilogx(fg, np.degrees(np.angle(H)), style, label=label, linewidth=1.3)
    axm.set_ylabel('|dtheta_m / u| [dB re 1 rad/s/(N m)]')
    axm.set_title(title)
    axm.grid(True, which='both', alpha=0.3)
    axm.legend(fontsize=8)
    if axp is not None:
        axp.set_ylabel('phase [deg]')
        axp.set_ylim(-200, 200)
        axp.grid(True, which='both', alpha=0.3)
        axp.set_xlabel('frequency [Hz]')
    else:
        axm.set_xlabel('frequency [Hz]')
    axm.set_xlim(*f_range)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def step_plot(path, title, record, j, step):
    """The step's load position (in the sim its ground truth) and IMU projection with the
    analysed window, each with the k_j, d_j its own analysis gave."""
    s = record.signals
    t = np.asarray(s['time'])
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 6.0), sharex=True)
    qref = np.asarray(s['load_position_ref'])[:, j]
    q = np.asarray(s['load_position'])[:, j] if 'load_position' in s else None
    q0 = q[0] if q is not None and np.isfinite(q[0]) else qref[0]
    p = step.get('position')
    if q is not None and np.all(np.isfinite(q)):
        axes[0].plot(t, q - q0, label='load position (sim: ground truth)' + (
            f': k_j {p.kj:.4g}, d_j {p.dj:.4g}' if p is not None else ''))
    axes[0].plot(t, qref - q0, '--', label='reference')
    t0, t1 = step['window']
    for ax in axes:
        ax.axvspan(t0, t1, color='0.9', zorder=0)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel('q - q0 [rad]')
    axes[0].set_title(title)
    axes[0].legend(fontsize=8)
    if record.imu_t is not None and step.get('imu') is not None:
        im = step['imu']
        axes[1].plot(np.asarray(record.imu_t) - record.start_time,
                     step['imu_signal'] if 'imu_signal' in step else np.zeros(len(record.imu_t)),
                     linewidth=0.6, label=f'IMU tangential: k_j {im.kj:.4g}, d_j {im.dj:.4g}')
        axes[1].legend(fontsize=8)
    axes[1].set_ylabel('acceleration [m/s^2]')
    axes[1].set_xlabel('time [s]')
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_result(res, plot_dir, nominal=None, truth=None, prefix='identification'):
    """The figures of one identification Result into ``plot_dir``: the Bode plot of the open-
    and closed-loop estimate with the fit (and nominal / truth eq 2.7 when given), or the step
    plot.  Returns the paths written."""
    j = int(res.joint.split('_')[1]) - 1
    out = []
    if res.method == 'step':
        from flexbot_tuning.identification import Record  # noqa: F401 - type of step record
        rec = res.step.get('record')
        if rec is not None:
            out.append(step_plot(os.path.join(plot_dir, f'{prefix}_step_j{j + 1}.png'),
                                 f'J{j + 1} step (sec 5.3): k_j {res.k_j:.4g} N m/rad, d_j '
                                 f'{res.d_j:.4g} N m s/rad', rec, j, res.step))
        return out
    marker = 'o' if res.method == 'sweep' else 'x'
    label = 'sweep' if res.method == 'sweep' else 'sine by sine'
    models = []
    if res.fit is not None:
        models.append((f'fit ({res.model_name})', res.fit, 'k-'))
    if nominal is not None:
        models.append(('nominal eq 2.7', nominal, 'b:'))
    if truth is not None:
        models.append(('truth eq 2.7', truth, 'r--'))
    out.append(bode(os.path.join(plot_dir, f'{prefix}_{res.method}_j{j + 1}.png'),
                    f'J{j + 1}: u -> dtheta_m ({label}, open loop)',
                    [(f'{label} (open loop)', res.frequencies, res.open_loop, marker)],
                    models))
    out.append(bode(os.path.join(plot_dir, f'{prefix}_{res.method}_j{j + 1}_closed_loop.png'),
                    f'J{j + 1}: u_ref -> dtheta_m ({label}, closed loop, Table 2.1 gains)',
                    [(f'{label} (closed loop)', res.frequencies, res.closed_loop, marker)], []))
    return out
