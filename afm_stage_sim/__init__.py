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

from afm_stage_sim.errors import (DensityError, InputDataError, ModelError, OutOfRangeError,
                                  ParameterFileError, QuadratureError, StateError)
from afm_stage_sim.hysteresis.hem import (HysteresisState, InverseResult, InverseStatus,
                                          RelayHysteresis)
from afm_stage_sim.hysteresis.model import HysteresisModel, ThermalParameters
from afm_stage_sim.hysteresis.thermal import ThermalHysteresis, ThermalState

__all__ = [
    'DensityError', 'InputDataError', 'ModelError', 'OutOfRangeError', 'ParameterFileError',
    'QuadratureError', 'StateError', 'HysteresisModel', 'ThermalParameters',
    'RelayHysteresis', 'HysteresisState', 'InverseResult', 'InverseStatus',
    'ThermalHysteresis', 'ThermalState',
]
