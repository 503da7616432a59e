"""Plots and tables of an ESC tuning run in the shape of Figs 3.9-3.14 (matplotlib Agg, PNG).

* :func:`plot_cost`: the measured cost per iteration (performance of eq 3.27 plus the barrier
  of eq 3.13, solid), the performance part alone (dashed) and the barrier's contribution
  (shaded between the two), non-ok / refused iterations marked on the axis.
* :func:`plot_gains`: Kp, Kv, Ki per tuned joint per iteration: the gains run (thin, with the
  perturbation of eq 3.4) and the centre x_k (thick).
* :func:`format_table`: a plain-text table (the scripts print it).

Inputs are plain arrays (from a :class:`flexbot_tuning.tuning_run.TuneSummary` or a Tune
result), so the command-line front end and the scripts draw the same figures.  No rclpy here.
"""
from __future__ import annotations

import os
from typing import Optional, Sequence

import numpy as np

GAIN_LABELS = (('Kp', '1/s'), ('Kv', 'N m s/rad'), ('Ki', 'N m/rad'))


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def plot_cost(path: str, cost, performance, barrier, status: Sequence[str],
              title: str = 'ESC tuning: cost per iteration') -> str:
    """Write the cost figure to ``path`` (PNG); returns the path."""
    plt = _pyplot()
    cost, perf, bar = (np.asarray(v, dtype=float) for v in (cost, performance, barrier))
    k = np.arange(1, cost.size + 1)
    fig, ax = plt.subplots(figsize=(7.0, 4.0), dpi=110)
    ax.plot(k, cost, '-', color='C0', lw=1.6, label='cost J + B (eq 3.11)')
    ax.plot(k, perf, '--', color='C1', lw=1.4, label='performance J (eq 3.27)')
    ok = np.isfinite(cost) & np.isfinite(perf)
    ax.fill_between(k, perf, cost, where=ok, color='C0', alpha=0.15,
                    label='barrier B (eq 3.13)')
    bad = [i + 1 for i, s in enumerate(status) if s != 'ok']
    if bad:
        lo = np.nanmin(perf) if np.any(np.isfinite(perf)) else 0.0
        ax.plot(bad, np.full(len(bad), lo), 'x', color='C3', label='not run ok')
    ax.set_xlabel('iteration')
    ax.set_ylabel('cost [rad^2 weighted, summed over samples]')
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc='best', fontsize=8)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_gains(path: str, joints: Sequence[str], gains, centre: Optional[np.ndarray] = None,
               reference: Optional[dict] = None,
               title: str = 'ESC tuning: gains per iteration') -> str:
    """``gains``: (K, 3J) gains run per iteration; ``centre``: (K, 3J) x_k or None;
    ``reference``: {joint: (kp, kv, ki)} drawn as dotted lines (e.g. Table 3.1's final gains)."""
    plt = _pyplot()
    g = np.asarray(gains, dtype=float).reshape(len(gains), -1)
    J = len(joints)
    k = np.arange(1, g.shape[0] + 1)
    fig, axes = plt.subplots(3, J, figsize=(4.2 * J, 6.5), dpi=110, squeeze=False,
                             sharex=True)
    for j, name in enumerate(joints):
        for i, (lab, unit) in enumerate(GAIN_LABELS):
            ax = axes[i][j]
            ax.plot(k, g[:, 3 * j + i], '-', color='C0', lw=0.8, alpha=0.6, label='run')
            if centre is not None:
                c = np.asarray(centre, dtype=float).reshape(len(centre), -1)
                ax.plot(k, c[:, 3 * j + i], '-', color='C1', lw=2.0, label='centre x_k')
            if reference and name in reference:
                ax.axhline(reference[name][i], ls=':', color='k', lw=1.0,
                           label='Table 3.1 final')
            ax.set_ylabel(f'{lab} [{unit}]')
            ax.grid(True, alpha=0.3)
            if i == 0:
                ax.set_title(name)
            if i == 2:
                ax.set_xlabel('iteration')
            if i == 0 and j == 0:
                ax.legend(loc='best', fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def format_table(header: Sequence[str], rows: Sequence[Sequence]) -> str:
    """A Markdown table (floats with 4 significant digits)."""
    def cell(v):
        if isinstance(v, float):
            return 'nan' if not np.isfinite(v) else f'{v:.4g}'
        return str(v)
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    lines += ['| ' + ' | '.join(cell(v) for v in r) + ' |' for r in rows]
    return '\n'.join(lines)
