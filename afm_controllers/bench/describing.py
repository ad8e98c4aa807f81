"""``afm-describe-bench``: the describing-function verdict's cost, measured side by side.

For each shipped design with a filter (``config/closed_loop.yaml``, the shell loop
``config/closed_loop_shell.yaml`` and the tube's PI of ``config/scan.yaml``), in one
run, the verdict of that design against its file's stage and filter
(:func:`afm_controllers.loop.engine.describe_hysteresis`), three ways:

* **one thread**: the table ``N(a, b, f)`` computed on one thread inside the verdict --
  the method as the node ran it before the table was shared;
* **threads**: the same table on one thread per core (the hysteresis kernels release
  the GIL), then the verdict: a first design on a stage and filter not seen before;
* **shared**: the verdict with the table read from the disk cache a first run left
  (:mod:`afm_controllers.design.describing_cache`): every later design on the same
  stage and filter, each live redesign, and every shipped design after ``make venv``.

It prints the seconds, the ratios to the one-thread figure, and whether the three
verdicts agree (they must: the same values, whatever the threads).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, List, Optional, Tuple

__all__ = ['main', 'verdict_times']

_ROOT = Path(__file__).resolve().parents[2]
#: (file, node namespace) of each shipped design measured.
DESIGNS: Tuple[Tuple[str, str], ...] = (('closed_loop.yaml', ''),
                                        ('closed_loop_shell.yaml', ''),
                                        ('scan.yaml', '/z'))


def _parts(path: Path, namespace: str) -> Any:
    from afm_controllers.loop.engine import build_loop
    from afm_stage_sim.io.parameter_file import load_parameter_file
    sections = load_parameter_file(str(path))
    own = {name.rsplit('/', 1)[-1]: values for name, values in sections.items()
           if name.rsplit('/', 1)[0] == namespace and name.rsplit('/', 1)[-1] in
           ('stage_sim', 'controller', 'inverse_filter')}
    own['reference'] = {}
    return build_loop(own)


def verdict_times(path: Path, namespace: str) -> Tuple[List[float], List[str]]:
    """Return the seconds and verdict summaries of one design: one thread, threads, shared."""
    from afm_controllers.design.describing_cache import forget_tables
    from afm_controllers.loop.engine import describe_hysteresis
    parts = _parts(path, namespace)
    seconds, verdicts = [], []
    with tempfile.TemporaryDirectory(prefix='afm-describe-bench-') as cache:
        for workers, folder in ((1, 'off'), (None, cache), (None, cache)):
            forget_tables()                    # each way starts from what it says
            os.environ['AFM_STAGE_CACHE'] = folder
            start = time.perf_counter()
            verdict = describe_hysteresis(parts, workers=workers)
            seconds.append(time.perf_counter() - start)
            verdicts.append(verdict.summary() if verdict is not None else 'nothing to describe')
    return seconds, verdicts


def main(argv: Optional[List[str]] = None) -> int:
    """Print the verdict's seconds for each shipped design, three ways; exit 0."""
    from afm_controllers.bench.startup import _cpu
    from afm_controllers.warm import warm_kernels
    parser = argparse.ArgumentParser(prog='afm-describe-bench',
                                     description=__doc__.split('\n')[0])
    parser.parse_args(argv)
    warm_kernels()
    saved = os.environ.get('AFM_STAGE_CACHE')
    print(f'afm-describe-bench on {_cpu()}')
    print(f'{"design":26s} {"one thread s":>13s} {"threads s":>10s} {"shared s":>9s} '
          f'{"threads x":>10s} {"shared x":>9s}  verdicts agree')
    try:
        for name, namespace in DESIGNS:
            seconds, verdicts = verdict_times(_ROOT / 'config' / name, namespace)
            one, threads, shared = seconds
            agree = 'yes' if len(set(verdicts)) == 1 else 'NO: ' + ' | '.join(verdicts)
            print(f'{name + (" " + namespace if namespace else ""):26s} {one:13.2f} '
                  f'{threads:10.2f} {shared:9.3f} {one / threads:10.1f} {one / shared:9.0f}  '
                  f'{agree}')
            print(f'  {verdicts[-1]}')
    finally:
        if saved is None:
            os.environ.pop('AFM_STAGE_CACHE', None)
        else:
            os.environ['AFM_STAGE_CACHE'] = saved
    return 0


if __name__ == '__main__':
    sys.exit(main())
