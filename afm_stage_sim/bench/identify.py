"""``afm-identify-bench``: time and memory of the estimators on the seven-loop data.

Data: the shipped PZT5H-like data set of :mod:`afm_stage_sim.identification.table41` (the
seven loops of Figure 4.1 at 0.2 Hz, 5,876 samples, a two-population joint
density truth at N = 120, 1e-3 C/m^2 noise).  Prints one row per fit: seconds,
the goal and the ratio to it, residual (4.1), convergence, and the process's
peak resident memory after it.

Then fits on data from truths outside the fitted family
(:mod:`afm_stage_sim.identification.unseen`: 17,078 samples of an irregular
general-density truth and of Table 4.1's joint truth), each with its residual on
the training record and on a held-out loop family.

Then the thermally activated fit (:func:`afm_stage_sim.identification.thermal.fit_thermal`)
on a synthetic two-rate record of a thermal truth, its inner density fits on
compressed and on uncompressed data side by side (same data, one ``tau``
start, up to six outer evaluations), in seconds per outer evaluation.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from typing import Dict, List, Optional

from afm_stage_sim.identification import estimators as identify
from afm_stage_sim.identification.table41 import seven_loop_data
from afm_stage_sim.io.progress import add_progress_options, progress, progress_enabled

__all__ = ['main']


def main(argv: Optional[List[str]] = None) -> int:
    """Print the table."""
    parser = argparse.ArgumentParser(prog='afm-identify-bench',
                                     description=__doc__.split('\n')[0])
    add_progress_options(parser)
    args = parser.parse_args(argv)
    bar = progress(7, 'afm-identify-bench', enabled=progress_enabled(args), unit='fit')
    data = seven_loop_data()
    E, P = data['E'], data['P']
    cases = [('lognormal/normal', 80, None, lambda: identify.fit_lognormal_normal(E, P, N=80)),
             ('general', 80, 20.0, lambda: identify.fit_general(E, P, N=80)),
             ('joint', 24, None, lambda: identify.fit_joint(E, P, N=24)),
             ('joint + Tikhonov (GCV)', 24, None,
              lambda: identify.fit_joint(E, P, N=24, regularize=True)),
             ('joint', 48, None, lambda: identify.fit_joint(E, P, N=48)),
             ('joint + Tikhonov (GCV)', 48, None,
              lambda: identify.fit_joint(E, P, N=48, regularize=True)),
             ('joint + Tikhonov (GCV)', 80, 60.0,
              lambda: identify.fit_joint(E, P, N=80, regularize=True))]
    print(f'{E.size} samples (7 loops), noise 1e-3 C/m^2\n')
    print('| density | N | time (s) | goal (s) | time / goal | residual (4.1) (C/m^2) | '
          'converged | peak RSS (MB) |')
    print('|---|---|---|---|---|---|---|---|')
    for name, n, goal, fit in cases:
        t0 = time.perf_counter()
        result = fit()
        bar.update(1)
        secs = time.perf_counter() - t0
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        target = f'< {goal:.0f} | {secs / goal:.2f}' if goal else '- | -'
        print(f'| {name} | {n} | {secs:.1f} | {target} | {result.residual:.3g} | '
              f'{"yes" if result.converged else "NO"} | {peak:.0f} |', flush=True)
    _unseen_table()
    _thermal_table()
    return 0


def _unseen_table() -> None:
    import numpy as np

    from afm_stage_sim.identification import unseen
    print('\nunseen truths (17,078 training samples, noise 1e-3 C/m^2); held-out: a decaying '
          'biased sine from the depoled state\n')
    print('| truth | density | N | time (s) | goal (s) | evaluations | converged | '
          'residual (4.1) | held-out residual (% of range) | peak RSS (MB) |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    cases = [('general', 'general', 80, 10.0), ('general', 'joint', 48, None),
             ('joint', 'general', 80, None)]
    for truth_name, density, n, goal in cases:
        truth = unseen.general_truth() if truth_name == 'general' else unseen.joint_truth()
        train, held = unseen.training_record(truth), unseen.held_out_record(truth)
        t0 = time.perf_counter()
        fit = (identify.fit_general(train['E'], train['P'], N=n) if density == 'general'
               else identify.fit_joint(train['E'], train['P'], N=n))
        secs = time.perf_counter() - t0
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        out = unseen.held_out_residual(fit.model, held)
        target = f'< {goal:.0f}: {"PASS" if secs < goal else "FAIL"}' if goal else '-'
        print(f'| {truth_name} | {density} | {n} | {secs:.1f} | {target} | {fit.evaluations} | '
              f'{"yes" if fit.converged else "NO"} | {fit.residual:.4g} | {out:.4g} '
              f'({100 * out / np.ptp(held["P"]):.2f}%) | {peak:.0f} |', flush=True)


def _thermal_table() -> None:
    import numpy as np

    from afm_stage_sim.identification.thermal import fit_thermal
    from afm_stage_sim.hysteresis.model import HysteresisModel, ThermalParameters
    from afm_stage_sim.hysteresis.thermal import ThermalHysteresis
    dt = 1e-4
    truth = HysteresisModel.lognormal_normal(
        eta=1.03e7, Ec_bar=7.58e5, c=0.239, b=2.98e10, C=1.42e-12, N_i=24, N_j=24,
        thermal=ThermalParameters(beta=0.01, tau=2e-3))

    def triangle(frequency: float, periods: int) -> np.ndarray:
        phase = (np.arange(int(round(periods / (frequency * dt)))) * dt * frequency) % 1.0
        return 3e6 * np.where(phase < 0.5, 2.0 * phase, 2.0 - 2.0 * phase)

    E = np.concatenate([triangle(1.0, 2), triangle(10.0, 4)])
    P = ThermalHysteresis(truth).run(E, dt)
    print(f'\nthermal fit, N = 16: {E.size} samples at 1 and 10 Hz of a thermal truth (N = 24), '
          'one tau start, up to 6 outer evaluations\n')
    # Per outer evaluation: the two take the same steps only up to rounding, which the
    # flat valley along tau amplifies, so their unconverged ends are not comparable.
    print('| inner fits on | time (s) | outer evaluations | s per evaluation | ratio |')
    print('|---|---|---|---|---|')
    per: Dict[bool, float] = {}
    for compressed in (False, True):
        t0 = time.perf_counter()
        fit = fit_thermal(E, P, dt, N=16, beta=0.02, tau=5e-3, tau_starts=(1.0,),
                          max_evaluations=6, compressed=compressed)
        secs = time.perf_counter() - t0
        per[compressed] = secs / fit.evaluations
        name = 'compressed data (QR)' if compressed else 'all samples'
        print(f'| {name} | {secs:.1f} | {fit.evaluations} | {per[compressed]:.2f} | '
              f'{per[False] / per[compressed]:.2f}x |', flush=True)


if __name__ == '__main__':
    sys.exit(main())
