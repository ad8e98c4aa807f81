"""Parameter files: rcl's typing rules, the hysteresis schema and its errors."""

import numpy as np
import pytest
import yaml

from afm_msgs_py.parameters import format_parameter_file
from afm_stage_sim.errors import DensityError, ParameterFileError, QuadratureError
from afm_stage_sim.hysteresis.schema import model_from_parameters, model_to_parameters
from afm_stage_sim.io.parameter_file import load_parameter_file, parse_parameters, select_node

SECTION = 'stage_sim:\n  ros__parameters:\n'


def params(body):
    """Flat parameters of one section whose body is indented 4 spaces."""
    text = SECTION + ''.join(f'    {line}\n' for line in body.splitlines())
    return parse_parameters(text)['/stage_sim']


@pytest.mark.parametrize('text, value', [
    ('1.03e7', 1.03e7), ('1.03e+7', 1.03e7), ('1e-5', 1e-5), ('.5', 0.5), ('7', 7),
    ('010', 8), ('0x1F', 31), ('-3', -3), ('yes', True), ('Off', False), ("'1.0'", '1.0'),
    ('"true"', 'true'), ('.inf', float('inf')), ('-.Inf', -float('inf')), ('abc', 'abc'),
    ('1e400', '1e400'), ('1e-400', '1e-400'), ('0.0e-400', 0.0), ('[1.0, 2.5e3]', [1.0, 2500.0]),
])
def test_scalars_are_typed_as_rcl_types_them(text, value):
    assert params(f'x: {text}')['x'] == value
    assert type(params(f'x: {text}')['x']) is type(value)


def test_pyyaml_alone_would_misread_the_thesis_values():
    # The gap the reader exists for: YAML 1.1 makes 1.03e7 a string.
    assert yaml.safe_load('x: 1.03e7')['x'] == '1.03e7'
    assert params('x: 1.03e7')['x'] == 1.03e7


def test_nested_namespaces_become_dotted_names_and_nodes_are_selected():
    text = ('/**:\n  ros__parameters:\n    use_sim_time: true\n'
            'ns:\n  stage_sim:\n    ros__parameters:\n      hysteresis:\n        eta: 1e7\n')
    parsed = parse_parameters(text)
    assert parsed == {'/**': {'use_sim_time': True}, '/ns/stage_sim': {'hysteresis.eta': 1e7}}
    assert select_node(parsed) == {'hysteresis.eta': 1e7}
    assert select_node(parsed, '/ns/stage_sim')['hysteresis.eta'] == 1e7
    with pytest.raises(ParameterFileError, match='no section for node /other'):
        select_node(parsed, 'other')


def test_shipped_config_is_the_thesis_fit():
    model = model_from_parameters(select_node(load_parameter_file('config/pzt5h_lognormal.yaml')))
    assert model.density == 'lognormal_normal'
    assert model.shape == (80, 80)
    assert (model.eta, model.extra['Ec_bar'], model.extra['c']) == (1.03e7, 7.58e5, 0.239)
    assert (model.extra['b'], model.extra['C'], model.thermal) == (2.98e10, 1.42e-12, None)
    thermal = model_from_parameters(select_node(load_parameter_file('config/pzt5h_thermal.yaml')))
    assert thermal.thermal is not None and thermal.thermal.tau == 1e-3


@pytest.mark.parametrize('kind', ['lognormal_normal', 'general', 'joint'])
def test_written_parameter_files_read_back_to_the_same_model(kind):
    n = 8
    extra = {}
    if kind == 'general':
        extra = {'nu_1': np.linspace(1, 2, n) * 1e-6, 'nu_2': np.r_[np.ones(4), np.ones(4)] * 1e-6}
        model = model_from_parameters({'hysteresis.density': kind, 'hysteresis.N_i': n,
                                       'hysteresis.N_j': n, 'hysteresis.nu_1': list(extra['nu_1']),
                                       'hysteresis.nu_2': list(extra['nu_2'])})
    elif kind == 'joint':
        extra = {'nu': np.arange(n * n) * 1e-14}
        model = model_from_parameters({'hysteresis.density': kind, 'hysteresis.N_i': n,
                                       'hysteresis.N_j': n, 'hysteresis.nu': list(extra['nu'])})
    else:
        model = model_from_parameters({'hysteresis.N_i': n, 'hysteresis.N_j': n})
    text = format_parameter_file('stage_sim', model_to_parameters(model, **extra))
    again = model_from_parameters(select_node(parse_parameters(text)))
    np.testing.assert_array_equal(again.kernel_weights, model.kernel_weights)


@pytest.mark.parametrize('body, error, match', [
    ('hysteresis:\n  density: gaussian', DensityError,
     "unknown hysteresis.density 'gaussian'; choose one of lognormal_normal, general, joint"),
    ('hysteresis:\n  N_i: 30', QuadratureError, 'positive multiple of 4, got 30'),
    ('hysteresis:\n  N_i: 8.0', ParameterFileError, 'N_i must be an integer'),
    ('hysteresis:\n  eta: -1.0', ValueError, r'hysteresis.eta must be a finite number > 0'),
    ('hysteresis:\n  etta: 1.0', ParameterFileError, r'unknown hysteresis parameter\(s\) '
     r'hysteresis.etta; accepted: hysteresis.density'),
    ('hysteresis:\n  density: joint\n  N_i: 4\n  N_j: 4\n  nu: [1.0, -1.0, 0.0, 0.0, 0.0, 0.0,'
     ' 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]', DensityError,
     r'hysteresis.nu\[1\] = -1.0 is negative'),
    ('hysteresis:\n  density: general\n  N_i: 4\n  N_j: 4\n  nu_1: [1.0, 1.0, 1.0, 1.0]\n'
     '  nu_2: [1.0, 2.0, 3.0, 4.0]', DensityError, r'nu_2 must be symmetric \(2.19\)'),
    ('hysteresis:\n  density: general\n  N_i: 4\n  N_j: 4\n  nu_1: [1.0, 1.0, 1.0]\n'
     '  nu_2: [1.0, 1.0, 1.0, 1.0]', DensityError, 'nu_1 must have 4 elements, got 3'),
    ('hysteresis:\n  density: general', DensityError, "density 'general' needs hysteresis.nu_1"),
    ('hysteresis:\n  density: joint\n  c: 0.2\n  nu: [1.0]', ParameterFileError,
     "hysteresis.c not used by density 'joint'"),
    ('hysteresis:\n  density: joint\n  nu: [a, b]', ParameterFileError,
     r'hysteresis.nu must be an array of doubles'),
    ('hysteresis:\n  eta: 10300000', ParameterFileError,
     r'hysteresis.eta must be a double .* got the integer value 10300000: a number '
     'without a decimal point'),
    ('hysteresis:\n  density: joint\n  N_i: 4\n  N_j: 4\n  nu: [1, 0, 0, 0, 0, 0, 0, 0, 0, 0,'
     ' 0, 0, 0, 0, 0, 0]', ParameterFileError, 'hysteresis.nu must be an array of doubles .*'
     'got the integer array'),
    ('hysteresis:\n  thermal:\n    tau: 1.0', ParameterFileError,
     'hysteresis.thermal.tau given but hysteresis.thermal.enabled is false'),
])
def test_bad_hysteresis_parameters_say_what_is_wrong(body, error, match):
    with pytest.raises(error, match=match):
        model_from_parameters(params(body))


@pytest.mark.parametrize('text, match', [
    ('', 'is empty; expected'),
    ('# nothing here\n', 'is empty; expected'),
    ('stage_sim:\n  ros__parameters: {x: [1, 2\n', 'is not valid YAML'),
    ('stage_sim: [1, 2', 'stage_sim is a list, not a node section'),
    ('stage_sim:\n  other: 1\n', 'other is 1, not a node section'),
    ('stage_sim:\n  ros__parameters:\n    x: [1, 2.0]\n', 'the array x mixes types integer and'),
    ('stage_sim:\n  ros__parameters:\n    x:\n', 'no value at line 3'),
])
def test_malformed_files_are_refused(text, match):
    with pytest.raises(ParameterFileError, match=match):
        parse_parameters(text)


def test_missing_file_is_refused(tmp_path):
    with pytest.raises(ParameterFileError, match='cannot read parameter file'):
        load_parameter_file(str(tmp_path / 'nope.yaml'))
