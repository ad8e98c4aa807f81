"""The ``hysteresis.*`` parameters: one schema for parameter files and nodes.

Every parameter has a default, a type and a description with its SI unit; the
stage node declares exactly these, and :func:`model_from_parameters` turns a
flat ``{name: value}`` mapping (from a node or from
:func:`afm_stage_sim.io.parameter_file.load_parameter_file`) into a
:class:`~afm_stage_sim.hysteresis.model.HysteresisModel`.
"""

from __future__ import annotations

from typing import Any, Dict, Mapping, Tuple

import numpy as np

from afm_msgs_py.parameters import ParameterSpec, check_against, plain_value
from afm_stage_sim.errors import DensityError, ParameterFileError
from afm_stage_sim.hysteresis.densities import DENSITY_KINDS
from afm_stage_sim.hysteresis.model import HysteresisModel, ThermalParameters

__all__ = ['HYSTERESIS_PARAMETERS', 'model_from_parameters', 'model_to_parameters']

PREFIX = 'hysteresis.'


#: The schema; defaults are the thesis's PZT5H lognormal/normal fit (Section 4.1).
HYSTERESIS_PARAMETERS: Tuple[ParameterSpec, ...] = (
    ParameterSpec('hysteresis.density', 'lognormal_normal',
                  'density family: lognormal_normal (2.16)-(2.17) | general (2.18)-(2.20) | '
                  'joint (2.21)'),
    ParameterSpec('hysteresis.eta', 1.03e7, 'eta: reciprocal slope of the reversible E-P '
                  'branch, V m/C (2.1)'),
    ParameterSpec('hysteresis.P_R', 1.0, 'P_R: kernel remanent polarization, C/m^2 (2.1)'),
    ParameterSpec('hysteresis.Ec_bar', 7.58e5, 'Ec_bar: median coercive field of the '
                  'lognormal density, V/m (2.16)'),
    ParameterSpec('hysteresis.c', 0.239, 'c: lognormal width, dimensionless (2.16)'),
    ParameterSpec('hysteresis.b', 2.98e10, 'b: normal-density variance parameter, '
                  '(V/m)^2 (2.17)'),
    ParameterSpec('hysteresis.C', 1.42e-12, 'C = C1 C2: density amplitude, (V/m)^-2 so that '
                  'P is in C/m^2 (2.16)-(2.17)'),
    ParameterSpec('hysteresis.N_i', 80, 'N_i: coercive-field quadrature nodes, a multiple of '
                  '4 (3.1)'),
    ParameterSpec('hysteresis.N_j', 80, 'N_j: effective-field quadrature nodes, a multiple of '
                  '4 (3.1)'),
    ParameterSpec('hysteresis.Ec_max', 4.0e6, 'K: coercive fields are integrated over '
                  '[0, K], V/m (3.1)'),
    ParameterSpec('hysteresis.Ee_max', 6.0e5, 'L: effective fields are integrated over '
                  '[-L, L], V/m (3.1)'),
    ParameterSpec('hysteresis.nu_1', [0.0], 'general density nu_1 at the N_i coercive-field '
                  'nodes, nonnegative; only with density general ([0.0] = unset)'),
    ParameterSpec('hysteresis.nu_2', [0.0], 'general density nu_2 at the N_j effective-field '
                  'nodes, nonnegative and symmetric; only with density general'),
    ParameterSpec('hysteresis.nu', [0.0], 'joint density nu(Ec_i, Ee_j), N_i*N_j values, '
                  'row-major (index i*N_j + j); only with density joint'),
    ParameterSpec('hysteresis.thermal.enabled', False, 'thermal activation (2.8)-(2.14) on/off'),
    ParameterSpec('hysteresis.thermal.beta', 0.005, 'beta = sqrt(2kT/(eta V)): thermal width '
                  'of an energy well, C/m^2'),
    ParameterSpec('hysteresis.thermal.tau', 1.0e-3, 'tau: relaxation time, s (2.10)'),
    ParameterSpec('hysteresis.thermal.eps', 0.1, 'switching window around the inflection cut, '
                  'in units of beta, dimensionless (2.9)'),
)
_SPECS = {spec.name: spec for spec in HYSTERESIS_PARAMETERS}
_LOGNORMAL_ONLY = ('hysteresis.Ec_bar', 'hysteresis.c', 'hysteresis.b', 'hysteresis.C')
_ARRAYS = {'general': ('hysteresis.nu_1', 'hysteresis.nu_2'), 'joint': ('hysteresis.nu',)}


def _typed(name: str, value: Any) -> Any:
    # rcl's typing, as the node applies it: no integer for a double, no bool for a number.
    why = check_against(_SPECS[name], value)
    if why is not None:
        raise ParameterFileError(why)
    value = plain_value(value)
    return [float(v) for v in value] if isinstance(value, list) else value


def model_from_parameters(params: Mapping[str, Any], *, strict: bool = True) -> HysteresisModel:
    """Build the model from flat ``hysteresis.*`` parameters.

    Missing parameters take their defaults.  With ``strict`` (files), unknown
    ``hysteresis.*`` names and parameters that the chosen density does not use
    are errors, not silently ignored; nodes, which declare every parameter
    with its default, pass ``strict=False``.

    Examples
    --------
    >>> m = model_from_parameters({'hysteresis.N_i': 24, 'hysteresis.N_j': 24})
    >>> m.density, m.shape
    ('lognormal_normal', (24, 24))
    """
    given = {k: v for k, v in params.items() if k.startswith(PREFIX)}
    unknown = sorted(set(given) - set(_SPECS))
    if unknown:
        raise ParameterFileError(f'unknown hysteresis parameter(s) {", ".join(unknown)}; '
                                 f'accepted: {", ".join(_SPECS)}')
    p: Dict[str, Any] = {spec.name: spec.default for spec in HYSTERESIS_PARAMETERS}
    for name, value in given.items():
        p[name] = _typed(name, value)
    kind = p['hysteresis.density']
    if kind not in DENSITY_KINDS:
        raise DensityError(f'unknown hysteresis.density {kind!r}; choose one of '
                           f'{", ".join(DENSITY_KINDS)}')
    if strict:
        unused = [n for n in _LOGNORMAL_ONLY if n in given and kind != 'lognormal_normal']
        unused += [n for k, names in _ARRAYS.items() if k != kind for n in names if n in given]
        if unused:
            raise ParameterFileError(f'{", ".join(unused)} not used by density {kind!r}; '
                                     'remove them or change hysteresis.density')
        th_given = [n for n in given if n.startswith('hysteresis.thermal.') and
                    n != 'hysteresis.thermal.enabled']
        if th_given and not p['hysteresis.thermal.enabled']:
            raise ParameterFileError(f'{", ".join(th_given)} given but '
                                     'hysteresis.thermal.enabled is false')
    thermal = None
    if p['hysteresis.thermal.enabled']:
        thermal = ThermalParameters(beta=p['hysteresis.thermal.beta'],
                                    tau=p['hysteresis.thermal.tau'],
                                    eps=p['hysteresis.thermal.eps'])
    common = dict(eta=p['hysteresis.eta'], P_R=p['hysteresis.P_R'], N_i=p['hysteresis.N_i'],
                  N_j=p['hysteresis.N_j'], Ec_max=p['hysteresis.Ec_max'],
                  Ee_max=p['hysteresis.Ee_max'], thermal=thermal)
    if kind == 'lognormal_normal':
        return HysteresisModel.lognormal_normal(Ec_bar=p['hysteresis.Ec_bar'],
                                                c=p['hysteresis.c'], b=p['hysteresis.b'],
                                                C=p['hysteresis.C'], **common)
    for name in _ARRAYS[kind]:
        if name not in given:
            raise DensityError(f'density {kind!r} needs {name}')
    if kind == 'general':
        return HysteresisModel.general(nu_1=p['hysteresis.nu_1'], nu_2=p['hysteresis.nu_2'],
                                       **common)
    return HysteresisModel.joint(nu=p['hysteresis.nu'], **common)


def model_to_parameters(model: HysteresisModel, **values: Any) -> Dict[str, Any]:
    """Flat ``hysteresis.*`` parameters of a model built by this module's constructors.

    ``values`` supplies the density arrays (``nu_1``/``nu_2`` or ``nu``), which
    the model stores only multiplied into its kernel weights.
    """
    out: Dict[str, Any] = {'hysteresis.density': model.density, 'hysteresis.eta': model.eta,
                           'hysteresis.P_R': model.P_R, 'hysteresis.N_i': model.shape[0],
                           'hysteresis.N_j': model.shape[1],
                           'hysteresis.Ec_max': float(model.extra['Ec_max']),
                           'hysteresis.Ee_max': float(model.extra['Ee_max'])}
    if model.density == 'lognormal_normal':
        for key in ('Ec_bar', 'c', 'b', 'C'):
            out[f'hysteresis.{key}'] = float(model.extra[key])
    for key, arr in values.items():
        name = f'hysteresis.{key}'
        if name not in _SPECS:
            raise TypeError(f'model_to_parameters() got an unexpected keyword {key!r}')
        out[name] = [float(v) for v in np.ravel(arr)]
    out['hysteresis.thermal.enabled'] = model.thermal is not None
    if model.thermal is not None:
        out['hysteresis.thermal.beta'] = model.thermal.beta
        out['hysteresis.thermal.tau'] = model.thermal.tau
        out['hysteresis.thermal.eps'] = model.thermal.eps
    return out
