"""afm_stage_sim: the plant of the virtual AFM stage (no ROS imports).

The homogenized energy model of PZT hysteresis from the thesis: quadrature
(:mod:`.quadrature`), densities (:mod:`.densities`), the discretized model
(:mod:`.model`), Algorithm 1 (:mod:`.algorithm1`), the fast forward and exact
inverse (:mod:`.hem`), thermal activation (:mod:`.thermal`) and the
``hysteresis.*`` parameters (:mod:`.model_params`, :mod:`.paramfile`).
"""

from afm_stage_sim.errors import (DensityError, InputDataError, ModelError, OutOfRangeError,
                                  ParameterFileError, QuadratureError, StateError)
from afm_stage_sim.hem import HysteresisState, InverseResult, InverseStatus, RelayHysteresis
from afm_stage_sim.model import HysteresisModel, ThermalParameters
from afm_stage_sim.thermal import ThermalHysteresis, ThermalState

__all__ = [
    'DensityError', 'InputDataError', 'ModelError', 'OutOfRangeError', 'ParameterFileError',
    'QuadratureError', 'StateError', 'HysteresisModel', 'ThermalParameters',
    'RelayHysteresis', 'HysteresisState', 'InverseResult', 'InverseStatus',
    'ThermalHysteresis', 'ThermalState',
]
