"""Compile (or load from numba's cache) every kernel the plant and the controllers run.

``python -m afm_controllers.warm [--designs CONFIG_DIR]`` is what ``make venv`` and
``colcon build`` (``setup.py install``) run after installing, so the numba cache is
warm when the first node starts (see :mod:`afm_stage_sim.hysteresis.warm`), and --
with ``--designs`` -- the controller of every shipped parameter file is in the
design cache (:mod:`afm_controllers.design_cache`) for a lockstep and a realtime
stage, so its first start does not design.
"""

from __future__ import annotations

import functools
import sys
import time
from typing import Callable, List, Optional, TypeVar, cast

import numpy as np

__all__ = ['warm_kernels', 'warm_controller', 'warm_loop', 'warm_designs']

_Warm = TypeVar('_Warm', bound=Callable[[], float])


def _once(warm: _Warm) -> _Warm:
    # Once per process, as the plant's warm-up: later calls cost nothing and return 0 s.
    done: List[bool] = []

    @functools.wraps(warm)
    def run() -> float:
        if done:
            return 0.0
        done.append(True)
        return warm()
    return cast(_Warm, run)


@_once
def warm_controller() -> float:
    """Run the state-space step once (what a controller node needs); return the seconds."""
    from afm_controllers.design.statespace import StateSpaceController
    start = time.perf_counter()
    one = np.ones((1, 1))
    StateSpaceController(0.5 * one, one, one, one, dt=1e-4).step(0.0)
    return time.perf_counter() - start


@_once
def warm_loop() -> float:
    """Run the compiled closed loop a few periods (what ``afm-sim`` and ``afm-scan`` need)."""
    from afm_controllers.filters.inverse_filter import InverseFilter
    from afm_controllers.loop.loop import run_closed_loop
    from afm_controllers.design.pi import PIController, PIGains
    from afm_controllers.filters.reference import Reference
    from afm_stage_sim.plant.schema import stage_from_parameters
    start = time.perf_counter()
    stage = stage_from_parameters({'hysteresis.N_i': 4, 'hysteresis.N_j': 4,
                                   'hysteresis.thermal.enabled': True})
    run_closed_loop(stage, PIController(PIGains(), 1e-4), InverseFilter('linear'),
                    Reference(), 5)
    # The z loop's kernel (afm-scan --z-loop), on the same stage's truth.
    import numpy as np
    from afm_controllers.scan.contact import Cantilever
    from afm_controllers.scan.z_kernel import Z_ROWS, run_z_compiled, z_plan
    ctl, filt = PIController(PIGains(), 1e-4), InverseFilter('linear')
    plan = z_plan(stage, ctl, filt)
    if plan is not None:
        run_z_compiled(plan, stage, ctl, filt, np.zeros(5), np.zeros(5),
                       Cantilever().kernel_constants(1e-4), np.zeros(3),
                       np.empty((len(Z_ROWS), 5)))
    return time.perf_counter() - start


def warm_kernels() -> float:
    """Run the hysteresis kernels, the state-space step and the compiled loop once.

    Returns the seconds it took.
    """
    from afm_stage_sim.hysteresis.warm import warm_hysteresis_kernels
    return warm_hysteresis_kernels() + warm_controller() + warm_loop()


def warm_designs(folder: str) -> List[str]:
    """Put the controller of every ``*.yaml`` in ``folder`` in the design cache.

    Each ``controller`` section (any namespace) is designed as the controller node
    would design it from that file -- its own values over the schema's defaults,
    ``plant.source: stage`` with the file's stage of the same namespace -- for a
    stage in each mode.  Returns one line per design; a file or section that
    cannot be designed is reported in its line, not raised.
    """
    from pathlib import Path

    from afm_controllers.errors import ControllerError
    from afm_controllers.schema import STAGE_MODES, make_controller
    from afm_stage_sim.errors import AfmStageError
    from afm_stage_sim.io.parameter_file import load_parameter_file
    from afm_stage_sim.plant.schema import actuator_from, period_ns
    lines = []
    for path in sorted(Path(folder).glob('*.yaml')):
        try:
            sections = load_parameter_file(str(path))
        except AfmStageError as err:
            lines.append(f'{path.name}: not read ({err})')
            continue
        for name, values in sorted(sections.items()):
            if name.rsplit('/', 1)[-1] != 'controller':
                continue
            stage = dict(sections.get(f'{name.rsplit("/", 1)[0]}/stage_sim', {}))
            for mode in STAGE_MODES:
                start = time.perf_counter()
                try:
                    actuator = actuator_from(stage, period_ns(stage) * 1e-9) \
                        if values.get('plant.source') == 'stage' else None
                    _, report = make_controller(values, actuator=actuator, stage_mode=mode,
                                                cache=True)
                    what = 'cached' if 'design from the cache' in report else \
                        f'designed in {time.perf_counter() - start:.1f} s'
                except (ControllerError, AfmStageError) as err:
                    what = f'not designed ({err})'
                lines.append(f'{path.name} {name} ({mode}): {what}')
            lines.append(_warm_table(path.name, name, values, stage,
                                     sections.get(f'{name.rsplit("/", 1)[0]}/inverse_filter')))
    return lines


def _warm_table(file: str, name: str, values: dict, stage: dict, filt: Optional[dict]) -> str:
    """Put the describing table of a file's stage and filter in its cache (one line)."""
    from afm_controllers.design.describing_cache import cached_table
    from afm_controllers.errors import ControllerError
    from afm_controllers.schema import gains_from, make_filter
    from afm_stage_sim.errors import AfmStageError
    from afm_stage_sim.hysteresis.schema import model_from_parameters
    from afm_stage_sim.plant.schema import period_ns
    if filt is None or not stage:
        return f'{file} {name}: no describing table (no stage or filter beside it)'
    start = time.perf_counter()
    try:
        dt = period_ns(stage) * 1e-9
        inverse = make_filter(dict(filt, control_period=dt))
        if filt.get('filter.type', 'model') == 'none':
            return f'{file} {name}: no describing table (filter.type none)'
        # The command range every law shares (a PI's gains carry it).
        gains = gains_from(dict(values, **{'controller.type': 'pi'}))
        limits = (gains.u_min, gains.u_max)
        cached_table(model_from_parameters(stage, strict=False), inverse, limits, dt)
    except (ControllerError, AfmStageError) as err:
        return f'{file} {name}: no describing table ({err})'
    return f'{file} {name}: describing table ready in {time.perf_counter() - start:.1f} s'


def main(argv: Optional[List[str]] = None) -> int:
    """Warm the kernels (and with ``--designs DIR`` the shipped designs); exit 0."""
    import argparse
    parser = argparse.ArgumentParser(prog='python -m afm_controllers.warm',
                                     description=__doc__.split('\n')[0])
    parser.add_argument('--designs', metavar='CONFIG_DIR',
                        help='also cache the controller design of every parameter file here')
    args = parser.parse_args(argv)
    print(f'numerical kernels ready in {warm_kernels():.1f} s')
    if args.designs:
        for line in warm_designs(args.designs):
            print(f'design cache: {line}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
