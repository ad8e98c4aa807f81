"""afm_stage_sim: the plant of the virtual AFM stage.

Layers, each a subpackage:

- :mod:`.hysteresis`: the homogenized energy model of PZT hysteresis
  (quadrature, densities, the discretized model, Algorithm 1, the fast forward
  and exact inverse, thermal activation, the ``hysteresis.*`` schema);
- :mod:`.plant`: rod actuator, sensor, the stage and its field waveforms;
- :mod:`.identification`: the estimators of Section 3.3 and Table 4.1;
- :mod:`.io`: parameter files as rcl reads them, sample files, plots;
- :mod:`.bench`: the benchmarks; :mod:`.nodes` and :mod:`.cli`: the front ends.

Only :mod:`.nodes`, the ROS benches and the CLIs that start graphs import rclpy.
"""

from typing import Any

from afm_stage_sim.errors import (DensityError, InputDataError, ModelError, OutOfRangeError,
                                  ParameterFileError, QuadratureError, StateError)

#: The models, loaded on first use: importing the package (for a CLI's --help, say)
#: does not load numba and scipy.
_LAZY = {
    'HysteresisModel': 'afm_stage_sim.hysteresis.model',
    'ThermalParameters': 'afm_stage_sim.hysteresis.model',
    'RelayHysteresis': 'afm_stage_sim.hysteresis.hem',
    'HysteresisState': 'afm_stage_sim.hysteresis.hem',
    'InverseResult': 'afm_stage_sim.hysteresis.hem',
    'InverseStatus': 'afm_stage_sim.hysteresis.hem',
    'ThermalHysteresis': 'afm_stage_sim.hysteresis.thermal',
    'ThermalState': 'afm_stage_sim.hysteresis.thermal',
}

__all__ = [
    'DensityError', 'InputDataError', 'ModelError', 'OutOfRangeError', 'ParameterFileError',
    'QuadratureError', 'StateError', 'HysteresisModel', 'ThermalParameters',
    'RelayHysteresis', 'HysteresisState', 'InverseResult', 'InverseStatus',
    'ThermalHysteresis', 'ThermalState',
]


def __getattr__(name: str) -> Any:
    """Import a model class on first use (PEP 562)."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    import importlib
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
