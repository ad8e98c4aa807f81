"""``afm-identify-bench``: time and memory of the estimators on the Figure 4.1 loop family.

Data: the seven loops of :func:`afm_stage_sim.waveforms.loop_family` (0.2 Hz,
500 samples a period) through a general-density truth at N = 80 (lognormal and
normal shapes on the nodes, the thesis's PZT5H values), plus 1e-4 C/m^2 of
Gaussian measurement noise.  Prints one row per fit: seconds, residual (4.1),
convergence, and the process's peak resident memory after it.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from typing import List, Optional

import numpy as np

from afm_stage_sim import identify
from afm_stage_sim.hem import RelayHysteresis
from afm_stage_sim.model import HysteresisModel
from afm_stage_sim.waveforms import loop_family

__all__ = ['main', 'loop_data']


def loop_data(noise: float = 1e-4, seed: int = 1):
    """Return ``(E, P)`` of the seven-loop data set described in the module docstring."""
    _, E, _ = loop_family(samples_per_period=500)
    ec, _, ee, _ = HysteresisModel.grid(80, 80, 4.0e6, 6.0e5)
    truth = HysteresisModel.general(
        eta=1.03e7, nu_1=np.exp(-(np.log(ec / 7.58e5) / (2 * 0.239)) ** 2) * 1.42e-12,
        nu_2=np.exp(-ee ** 2 / 2.98e10), N_i=80, N_j=80)
    P = RelayHysteresis(truth).run(E)
    return E, P + noise * np.random.default_rng(seed).standard_normal(E.size)


def main(argv: Optional[List[str]] = None) -> int:
    """Print the table."""
    parser = argparse.ArgumentParser(prog='afm-identify-bench',
                                     description=__doc__.split('\n')[0])
    parser.parse_args(argv)
    E, P = loop_data()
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
    print(f'{E.size} samples (7 loops), noise 1e-4 C/m^2\n')
    print('| density | N | time (s) | goal (s) | time / goal | residual (4.1) (C/m^2) | '
          'converged | peak RSS (MB) |')
    print('|---|---|---|---|---|---|---|---|')
    for name, n, goal, fit in cases:
        t0 = time.perf_counter()
        result = fit()
        secs = time.perf_counter() - t0
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        target = f'< {goal:.0f} | {secs / goal:.2f}' if goal else '- | -'
        print(f'| {name} | {n} | {secs:.1f} | {target} | {result.residual:.3g} | '
              f'{"yes" if result.converged else "NO"} | {peak:.0f} |', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
