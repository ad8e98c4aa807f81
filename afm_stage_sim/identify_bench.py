"""``afm-identify-bench``: time and memory of the estimators on the seven-loop data.

Data: the shipped PZT5H-like data set of :mod:`afm_stage_sim.table41` (the
seven loops of Figure 4.1 at 0.2 Hz, 5,876 samples, a two-population joint
density truth at N = 120, 1e-3 C/m^2 noise).  Prints one row per fit: seconds,
the goal and the ratio to it, residual (4.1), convergence, and the process's
peak resident memory after it.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from typing import List, Optional

from afm_stage_sim import identify
from afm_stage_sim.table41 import seven_loop_data

__all__ = ['main']


def main(argv: Optional[List[str]] = None) -> int:
    """Print the table."""
    parser = argparse.ArgumentParser(prog='afm-identify-bench',
                                     description=__doc__.split('\n')[0])
    parser.parse_args(argv)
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
        secs = time.perf_counter() - t0
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        target = f'< {goal:.0f} | {secs / goal:.2f}' if goal else '- | -'
        print(f'| {name} | {n} | {secs:.1f} | {target} | {result.residual:.3g} | '
              f'{"yes" if result.converged else "NO"} | {peak:.0f} |', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
