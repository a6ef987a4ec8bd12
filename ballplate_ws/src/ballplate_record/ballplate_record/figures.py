"""Figures in the style of the paper's Figs. 6-8, from one run's time series.

The headless runner (ballplate_bringup.experiment) and the bag analysis (analyze) both call
:func:`plot_run` with the same series layout, so their figures are the same figures:

``t`` (N,) s; ``position``, ``reference`` (N, 2) m, ball axes x, y; ``plate_angle`` (N, 2) rad,
joints theta_x, theta_y; ``tau_afl``, ``tau_nn`` (N, 2) N m and ``gains`` (N, 2, 3) Kp, Ki, Kd,
per ball axis. Missing keys leave their figure out.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def save_figure(fig, path: Path, title: str) -> str:
    """Title, lay out, write (110 dpi) and close a matplotlib figure; its path as a string."""
    import matplotlib.pyplot as plt

    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def plot_run(series: dict[str, np.ndarray], metrics: dict[str, Any], out: Path, title: str = '') -> list[str]:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    title = title or ' / '.join(
        str(metrics[k]) for k in ('scenario', 'controller', 'profile') if metrics.get(k) is not None
    )
    written: list[str] = []
    t = series['t']

    def save(fig, name):
        written.append(save_figure(fig, out / name, title))

    # Figs. 6a/7: x and y against the reference, and the path in the plate plane
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for i, axis in enumerate('xy'):
        axes[i].plot(t, series['reference'][:, i], 'k--', lw=1, label=f'{axis}_d')
        axes[i].plot(t, series['position'][:, i], lw=1.2, label=axis)
        axes[i].set(xlabel='t [s]', ylabel=f'{axis} [m]')
        axes[i].legend(loc='upper right')
        axes[i].grid(alpha=0.3)
    axes[2].plot(series['reference'][:, 0], series['reference'][:, 1], 'k--', lw=1, label='reference')
    axes[2].plot(series['position'][:, 0], series['position'][:, 1], lw=1.2, label='ball')
    axes[2].set(xlabel='x [m]', ylabel='y [m]', aspect='equal')
    axes[2].legend(loc='upper right')
    axes[2].grid(alpha=0.3)
    save(fig, 'position.png')

    if 'plate_angle' in series:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        for i, name in enumerate(('theta_x', 'theta_y')):
            ax.plot(t, series['plate_angle'][:, i], lw=1, label=name)
        ax.set(xlabel='t [s]', ylabel='plate angle [rad]')
        ax.legend()
        ax.grid(alpha=0.3)
        save(fig, 'plate_angles.png')

    if 'tau_afl' in series and 'tau_nn' in series:
        # Fig. 6 (torque split) and Fig. 8 (gains), per ball axis
        fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
        for i, (ax, a) in enumerate(zip(axes, 'xy', strict=True)):
            afl, nn = series['tau_afl'][:, i], series['tau_nn'][:, i]
            ax.plot(t, afl + nn, lw=1, label='tau')
            ax.plot(t, afl, lw=1, label='tau_AFL')
            ax.plot(t, nn, lw=1, label='tau_NN')
            ax.set(ylabel=f'{a}-ball controller [N m]')
            ax.legend(loc='upper right')
            ax.grid(alpha=0.3)
        axes[-1].set(xlabel='t [s]')
        save(fig, 'torques.png')
    if 'gains' in series:
        fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
        for i, (ax, a) in enumerate(zip(axes, 'xy', strict=True)):
            for j, label in enumerate(('Kp', 'Ki', 'Kd')):
                ax.plot(t, series['gains'][:, i, j], lw=1, label=label)
            ax.set(ylabel=f'{a}-ball gains')
            ax.legend(loc='upper right')
            ax.grid(alpha=0.3)
        axes[-1].set(xlabel='t [s]')
        save(fig, 'gains.png')
    return written
