"""Pictures of closed-loop runs: one run (``afm-sim --plot``, ``afm-fidelity``) or several.

A run is anything with the arrays ``time``, ``reference``, ``displacement``,
``measurement`` and ``field`` (SI units): a
:class:`~afm_controllers.loop.loop.ClosedLoopRun` of the offline engine or a
:class:`~afm_msgs_py.bag.runs.RunSeries` read from a bag, so a run looks the
same whichever engine made it.

Runs whose errors differ by orders of magnitude (a broken linear-filter run
beside model-inverse runs: 28 um against 0.03 um) would show the small ones as
a flat line on a shared axis; when the largest error is more than
:data:`SEPARATE_ABOVE` times the smallest, the error figure draws each run in a
panel of its own, on a shared time axis.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, List, Sequence

import numpy as np

__all__ = ['SEPARATE_ABOVE', 'plot_run', 'plot_runs', 'error_panels_needed']

#: Largest over smallest max |error| above which each run's error gets its own panel.
SEPARATE_ABOVE = 20.0


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def plot_run(path: str, run: Any, *, title: str = '', after: float = 0.0) -> None:
    """Write one PNG: reference, true and measured displacement; error; field command."""
    plt = _pyplot()
    fig, ax = plt.subplots(3, 1, figsize=(9, 7.5), dpi=90, sharex=True)
    ax[0].plot(run.time, run.reference * 1e6, 'k--', lw=1.0, label='reference r')
    ax[0].plot(run.time, run.measurement * 1e6, lw=0.5, alpha=0.6, label='measured y')
    ax[0].plot(run.time, run.displacement * 1e6, lw=0.9, label='true displacement u')
    ax[0].set_ylabel('displacement (um)')
    ax[0].legend(fontsize=8)
    ax[1].plot(run.time, (run.reference - run.displacement) * 1e6, lw=0.7)
    ax[1].set_ylabel('error r - u (um)')
    ax[2].plot(run.time, run.field / 1e6, lw=0.7)
    ax[2].set_ylabel('field E (MV/m)')
    ax[2].set_xlabel('t (s)')
    for a in ax:
        a.grid(alpha=0.3)
        if after > 0:
            a.axvline(after, color='0.6', lw=0.8, ls=':')
    if title:
        ax[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def error_panels_needed(runs: Sequence[Any], after: float = 0.0) -> bool:
    """Return whether the runs' max |error| after ``after`` span more than SEPARATE_ABOVE."""
    peaks = []
    for run in runs:
        window = run.time >= after
        error = np.abs(run.reference - run.displacement)[window]
        peaks.append(float(np.max(error)) if error.size else 0.0)
    smallest = min(peaks) if peaks else 0.0
    return len(peaks) > 1 and (smallest == 0.0 or max(peaks) / smallest > SEPARATE_ABOVE)


def plot_runs(runs: Sequence[Any], labels: Sequence[str], out: Path,
              after: float = 0.0) -> List[str]:
    """Write ``tracking.png``, ``error.png`` and ``field.png`` for ``runs``; return the names."""
    plt = _pyplot()
    names = ['tracking.png', 'error.png', 'field.png']
    separate = error_panels_needed(runs, after)
    for name in names:
        if name == 'error.png' and separate:
            fig, axes = plt.subplots(len(runs), 1, figsize=(9, 1.9 * len(runs) + 0.8), dpi=100,
                                     sharex=True, squeeze=False)
            for ax, run, label in zip(axes[:, 0], runs, labels):
                ax.plot(run.time, (run.reference - run.displacement) * 1e6, lw=0.7)
                ax.set_ylabel('r - u (um)')
                ax.set_title(label, fontsize=8, loc='left')
                ax.axvline(after, color='0.6', lw=0.8, ls=':')
                ax.grid(alpha=0.3)
            axes[-1, 0].set_xlabel('t (s)')
            fig.suptitle('tracking error r - u, one panel per run (errors differ by more than '
                         f'{SEPARATE_ABOVE:g}x)', fontsize=9)
        else:
            fig, ax = plt.subplots(figsize=(9, 4), dpi=100)
            for i, (run, label) in enumerate(zip(runs, labels)):
                if name == 'tracking.png':
                    if i == 0:
                        ax.plot(run.time, run.reference * 1e6, 'k--', lw=1.0,
                                label='reference r')
                    ax.plot(run.time, run.displacement * 1e6, lw=0.9, label=f'u: {label}')
                elif name == 'error.png':
                    ax.plot(run.time, (run.reference - run.displacement) * 1e6, lw=0.7,
                            label=label)
                else:
                    ax.plot(run.time, run.field / 1e6, lw=0.7, label=label)
            ax.axvline(after, color='0.6', lw=0.8, ls=':')
            ax.set_xlabel('t (s)')
            ax.set_ylabel({'tracking.png': 'displacement (um)', 'error.png': 'error r - u (um)',
                           'field.png': 'field command E (MV/m)'}[name])
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / name)
        plt.close(fig)
    return names
