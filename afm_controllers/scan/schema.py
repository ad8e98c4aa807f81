"""The scan's parameters (the ``scanner`` node's and ``afm-scan``'s) and what they build.

A scan parameter file holds, as ROS sections, the ``scanner`` and each lateral axis's
closed loop under its namespace: ``/x/stage_sim``, ``/x/controller``,
``/x/inverse_filter`` and the same under ``/y`` (config/scan.yaml: the shipped closed
loop on both axes, each sensor with its own seed).  With ``scan.z_loop`` the z axis of
contact mode joins them under ``/z`` (the tube: ``actuator: shell``, its filter and its
controller, which holds the cantilever's deflection, ``cantilever.*``); with ``scan.mode:
tapping`` the same z axis holds the tapping lever's amplitude (``tapping.*``).  The nodes read
their sections with ``--params-file``; ``afm-scan`` reads the same file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Dict, Mapping, Optional, Tuple, Union

from afm_controllers.errors import ScanError
from afm_controllers.scan.contact import Cantilever
from afm_controllers.scan.tapping import Lever, TappingCantilever
from afm_controllers.scan.gwyddion import read_sample
from afm_controllers.scan.sample_limits import MAX_PIXELS
from afm_controllers.scan.imaging import PLACEMENTS, ImageAccumulator
from afm_controllers.scan.raster import TURNAROUNDS, Y_MOTIONS, Raster
from afm_controllers.scan.samples import (SAMPLE_KINDS, LineGrating, PillarGrating, Sample,
                                          Step, rough_surface)
from afm_controllers.scan.drift import drift_from, tilt_from
from afm_controllers.scan.tip import APEXES, tip_from
from afm_msgs_py.parameters import ParameterSpec, check_named
from afm_stage_sim.io.parameter_file import load_parameter_file

__all__ = ['AXES', 'Z_AXIS', 'AXIS_NODES', 'DRIVES', 'OPEN_LOOP_SCANNERS', 'OPEN_LOOP_NODES',
           'SCANNER_PARAMETERS', 'ScanSetup', 'open_loop_sections',
           'load_scan', 'sample_from', 'raster_from', 'scan_offset', 'accumulator_from',
           'cantilever_from', 'probe_from', 'MODES', 'check_scanner_value',
           'coerce_scanner_value']

#: The lateral axes, which the raster drives.
AXES = ('x', 'y')
#: The axis the z loop drives (the tube), with ``scan.z_loop``.
Z_AXIS = 'z'
AXIS_NODES = ('stage_sim', 'controller', 'inverse_filter')
#: ``feedback``: each axis's controller; ``open_loop``: the reference through the filter.
DRIVES = ('feedback', 'open_loop')
#: What an open-loop drive drives: the axes' ``open_loop`` scanner, or their feedback stages.
OPEN_LOOP_SCANNERS = ('calibrated', 'stage')
#: The node sections of an axis's open-loop scanner (``/x/open_loop/stage_sim``, ...).
OPEN_LOOP_NODES = ('stage_sim', 'inverse_filter')
#: What the z loop holds: the deflection of contact mode or the amplitude of tapping mode.
MODES = ('contact', 'tapping')
_P = ParameterSpec

SCANNER_PARAMETERS: Tuple[ParameterSpec, ...] = (
    _P('sample.kind', 'pillars', 'sample: pillars | lines | step | rough | file',
       choices=SAMPLE_KINDS),
    _P('sample.file', '', 'height map file (.gwy, .gsf, .npy, 16-bit .png) when kind = file'),
    _P('sample.channel', '0', '.gwy channel: its index or title'),
    _P('sample.pixel', 0.0, 'pixel size of a .npy/.png map, or of the rough surface\'s grid '
       '(0: 50 nm), m', low=0.0, high=1e-3),
    _P('sample.height_range', 0.0, 'height of PNG level 65535, m', low=0.0, high=1e-3),
    _P('sample.max_pixels', MAX_PIXELS, 'the most pixels a sample file may declare, checked '
       'before it is read (8 bytes of memory a pixel), pixels', low=4, high=2 ** 31 - 1),
    _P('sample.width', 30e-6, 'sample width (x), m', low=1e-9, high=1e-2),
    _P('sample.length', 30e-6, 'sample length (y), m', low=1e-9, high=1e-2),
    _P('sample.pitch', 3e-6, 'grating pitch, m', low=1e-9, high=1e-3),
    _P('sample.duty', 0.5, 'grating duty cycle: feature width over pitch', low=0.01, high=0.99),
    _P('sample.step_height', 100e-9, 'grating or step height, m', low=1e-12, high=1e-3),
    _P('sample.position', -1.0, 'the step\'s x (negative: the sample\'s centre), m', low=-1.0,
       high=1e-2),
    _P('sample.rms', 5e-9, 'rough surface RMS height, m', low=1e-12, high=1e-3),
    _P('sample.correlation_length', 0.5e-6, 'rough surface correlation length, m', low=1e-9,
       high=1e-3),
    _P('sample.seed', 1, 'rough surface seed', low=0, high=2 ** 31 - 1),
    _P('scan.size_x', 20e-6, 'scan size along the fast axis x, m', low=1e-9, high=1e-2),
    _P('scan.size_y', 20e-6, 'scan size along the slow axis y, m', low=1e-9, high=1e-2),
    _P('scan.offset_x', -1.0, 'x of the scan\'s centre on the sample (negative: the '
       'sample\'s centre), m', low=-1.0, high=1e-2),
    _P('scan.offset_y', -1.0, 'y of the scan\'s centre on the sample (negative: the '
       'sample\'s centre), m', low=-1.0, high=1e-2),
    _P('scan.pixels', 256, 'pixels per line', low=2, high=8192),
    _P('scan.lines', 256, 'lines', low=2, high=8192),
    _P('scan.line_rate', 1.0, 'lines per second (a trace and a retrace each), Hz', low=1e-4,
       high=1e4),
    _P('scan.overscan', 0.1, 'fast-axis travel beyond the scan at each end, fraction of '
       'size_x', low=0.0, high=1.0),
    _P('scan.y_motion', 'staircase', 'slow axis: staircase | ramp', choices=Y_MOTIONS),
    _P('scan.turnaround', 'sharp', 'the fast axis\'s reversals: sharp (the triangle) | smooth '
       '(a cosine velocity through the overscan, and the staircase\'s step with it)',
       choices=TURNAROUNDS),
    _P('scan.lead_in', 0.5, 'time to move from rest to the first point, s', low=0.0,
       high=60.0),
    _P('scan.lead_in_sweep', False, 'the lead-in takes the slow axis to the last row and back '
       'to the first, as after a frame scanned before (true by default for the calibrated '
       'open-loop scanner, whose hysteresis then meets row 0 as it meets the others)'),
    _P('scan.centre_x', 20e-6, 'x stage displacement at the scan\'s centre (the calibrated '
       'open-loop scanner: its filter.centre), m', low=-1e-3, high=1e-3),
    _P('scan.centre_y', 20e-6, 'y stage displacement at the scan\'s centre (the calibrated '
       'open-loop scanner: its filter.centre), m', low=-1e-3, high=1e-3),
    _P('scan.drive', 'feedback', 'feedback (each axis\'s controller) | open_loop (the '
       'reference through the inverse filter alone)', choices=DRIVES),
    _P('scan.open_loop_scanner', 'calibrated', 'what scan.drive open_loop drives: calibrated '
       '(each axis\'s open_loop sections: an open-loop scanner and its calibrated linear drive, '
       'afm-scan --calibrate) | stage (the feedback stages, u = r / g through their filters)',
       choices=OPEN_LOOP_SCANNERS),
    _P('scan.z_loop', False, 'close the z loop (the /z sections; cantilever.* or tapping.*): '
       'heights from the z loop, not read directly'),
    _P('scan.mode', 'contact', 'what the z loop holds: contact (the deflection, cantilever.*) '
       '| tapping (the oscillation amplitude, tapping.*; needs scan.z_loop)', choices=MODES),
    _P('cantilever.spring_constant', 0.2, 'spring constant k_c, N/m', low=1e-6, high=1e4),
    _P('cantilever.setpoint', 50e-9, 'deflection the z loop holds, delta_sp, m', low=1e-12,
       high=1e-4),
    _P('cantilever.approach', 0.0, 'height of the cantilever base (tapping: the lever\'s rest '
       'position) above the sample\'s zero level with the tube at rest, z_a, m (both modes)',
       low=-1e-3, high=1e-3),
    _P('cantilever.adhesion', 0.0, 'adhesion (pull-off) force, N (0: none)', low=0.0,
       high=1e-3),
    _P('cantilever.noise_rms', 0.05e-9, 'optical lever white noise, RMS, m', low=0.0,
       high=1e-6),
    _P('cantilever.seed', 11, 'optical lever noise seed', low=0, high=2 ** 31 - 1),
    _P('tapping.frequency', 300e3, 'the lever\'s resonance, driven at, f_0, Hz', low=1e2,
       high=1e8),
    _P('tapping.quality', 400.0, 'the lever\'s quality factor Q (tau = 2 Q / omega_0)', low=1.0,
       high=1e6),
    _P('tapping.spring_constant', 40.0, 'the tapping lever\'s spring constant k_c, N/m',
       low=1e-3, high=1e4),
    _P('tapping.free_amplitude', 100e-9, 'the free oscillation amplitude A_0, m', low=1e-10,
       high=1e-6),
    _P('tapping.setpoint', 0.8, 'the amplitude held, as the ratio A_sp / A_0', low=0.01,
       high=0.99),
    _P('tapping.detector_bandwidth', 5e3, 'the amplitude detector\'s (lock-in\'s) bandwidth '
       'f_d, Hz', low=1.0, high=1e8),
    _P('tapping.noise_rms', 0.05e-9, 'the amplitude detector\'s white noise, RMS, m', low=0.0,
       high=1e-6),
    _P('tapping.seed', 11, 'the amplitude detector\'s noise seed', low=0, high=2 ** 31 - 1),
    _P('tapping.dissipation', 0.0, 'energy the tip dissipates per tap, E_dis, for the phase '
       'image, J', low=0.0, high=1e-15),
    _P('feedforward.type', 'none', 'feedforward of the fast axis: none | ilc (learned line '
       'to line into the x loop\'s reference; offline)', choices=('none', 'ilc')),
    _P('feedforward.learning', 'model', 'the learning filter: model (alpha over the designed '
       'loop\'s complementary sensitivity) | gain (alpha alone)', choices=('model', 'gain')),
    _P('feedforward.alpha', 0.5, 'the learning gain alpha (1: the model inverse in one line; '
       '0.5 leaves the hysteretic truth a margin)', low=1e-3, high=2.0),
    _P('feedforward.cutoff', 1000.0, 'the robustness filter Q\'s cut-off, Hz', low=1.0,
       high=1e6),
    _P('feedforward.settle_lines', 8, 'lines the learning metrics leave out (its transient)',
       low=0, high=8192),
    _P('feedforward.z', 'none', 'feedforward of the z loop: none | line (the line before\'s '
       'command, learned into the tube\'s input; offline, with scan.z_loop)',
       choices=('none', 'line')),
    _P('feedforward.z_cutoff', 1000.0, 'the z learning\'s robustness filter Q\'s cut-off '
       '(below the tube\'s resonance), Hz', low=1.0, high=1e6),
    _P('feedforward.divergence_ratio', 2.0, 'a learning is withdrawn when (x) a line\'s sensor '
       'error RMS exceeds this times the smallest so far on 2 lines in a row, or (z) the '
       'controller\'s share grew 10% or more on 5 lines in a row, by this over them',
       low=1.0, high=1e6),
    _P('coupling.y_to_x', 0.0, 'fraction of the y stage\'s displacement the tip moves in x',
       low=-1.0, high=1.0),
    _P('coupling.x_to_y', 0.0, 'fraction of the x stage\'s displacement the tip moves in y',
       low=-1.0, high=1.0),
    _P('tip.radius', 0.0, 'tip apex radius R (0 with tip.half_angle 0: a point tip), m',
       low=0.0, high=1e-5),
    _P('tip.half_angle', 0.0, 'tip cone half-angle from its axis (0: no cone; with a '
       'sphere apex, a sphere on a cylinder), rad', low=0.0, high=1.5),
    _P('tip.file', '', 'a tip measured as a height field, apex up at its highest point, in '
       'the sample\'s x/y frame (.gwy, .gsf: Gwyddion\'s tip images); a built-in sample is '
       'rendered at its pixels'),
    _P('tip.apex', 'sphere', 'tip apex: sphere | parabola (a parabola needs a cone)',
       choices=APEXES),
    _P('drift.x', 0.0, 'steady drift of the tip over the sample along x, m/s', low=-1e-3,
       high=1e-3),
    _P('drift.y', 0.0, 'steady drift of the tip over the sample along y, m/s', low=-1e-3,
       high=1e-3),
    _P('drift.z', 0.0, 'steady drift of the surface\'s height under the tip, m/s', low=-1e-3,
       high=1e-3),
    _P('drift.walk', 0.0, 'lateral random-walk drift, RMS growth sigma (E[w^2] = sigma^2 t), '
       'm/sqrt(s)', low=0.0, high=1e-3),
    _P('drift.walk_z', 0.0, 'vertical random-walk drift, sigma, m/sqrt(s)', low=0.0, high=1e-3),
    _P('drift.seed', 5, 'random-walk drift seed', low=0, high=2 ** 31 - 1),
    _P('tilt.x', 0.0, 'sample tilt: height slope along x about its centre, m/m', low=-1.0,
       high=1.0),
    _P('tilt.y', 0.0, 'sample tilt: height slope along y about its centre, m/m', low=-1.0,
       high=1.0),
    _P('height.noise_rms', 0.1e-9, 'z sensor white noise, RMS, m', low=0.0, high=1e-3),
    _P('height.seed', 7, 'z sensor noise seed', low=0, high=2 ** 31 - 1),
    _P('image.placement', 'reference', 'where a pixel is placed: reference (the commanded '
       'position) | sensor (the position sensors\' reading)', choices=PLACEMENTS),
    _P('control_period', 1e-4, 'loop period of both axes (their stages\' control_period), s',
       low=1e-6, high=1.0),
)
_SPECS = {spec.name: spec for spec in SCANNER_PARAMETERS}


def check_scanner_value(name: str, value: Any) -> Optional[str]:
    """Return why ``value`` does not fit scanner parameter ``name``, or ``None``."""
    return check_named(_SPECS, name, value)


def coerce_scanner_value(name: str, value: Any) -> Any:
    """Return a command-line ``value`` as its parameter's type where nothing is lost (1 -> 1.0)."""
    spec = _SPECS.get(name)
    if spec is not None and isinstance(spec.default, float) and isinstance(value, int) \
            and not isinstance(value, bool):
        return float(value)
    if spec is not None and isinstance(spec.default, str) and not isinstance(value, str):
        return str(value)
    return value


def _values(params: Mapping[str, Any]) -> Dict[str, Any]:
    out = {spec.name: spec.default for spec in SCANNER_PARAMETERS}
    for name, value in params.items():
        if name in ('use_sim_time', 'start_type_description_service'):
            continue
        reason = check_scanner_value(name, value)
        if reason:
            raise ScanError(reason)
        out[name] = value
    return out


def sample_from(params: Mapping[str, Any]) -> Sample:
    """Build the sample of the ``sample.*`` parameters."""
    p = _values(params)
    kind = p['sample.kind']
    size = dict(width=float(p['sample.width']), length=float(p['sample.length']))
    if kind in ('pillars', 'lines'):
        cls = PillarGrating if kind == 'pillars' else LineGrating
        return cls(pitch=float(p['sample.pitch']), duty=float(p['sample.duty']),
                   step_height=float(p['sample.step_height']), **size)
    if kind == 'step':
        return Step(step_height=float(p['sample.step_height']),
                    position=float(p['sample.position']), **size)
    if kind == 'rough':
        return rough_surface(float(p['sample.rms']), float(p['sample.correlation_length']),
                             pixel=float(p['sample.pixel']) or 50e-9,
                             seed=int(p['sample.seed']), **size)
    if not p['sample.file']:
        raise ScanError('sample.kind = file needs sample.file (a .gwy, .gsf, .npy or .png)')
    return read_sample(str(p['sample.file']), pixel=float(p['sample.pixel']),
                       height_range=float(p['sample.height_range']),
                       channel=str(p['sample.channel']),
                       max_pixels=int(p['sample.max_pixels']))


def raster_from(params: Mapping[str, Any]) -> Raster:
    """Build the raster of the ``scan.*`` parameters and ``control_period``."""
    p = _values(params)
    return Raster(size_x=float(p['scan.size_x']), size_y=float(p['scan.size_y']),
                  pixels=int(p['scan.pixels']), lines=int(p['scan.lines']),
                  line_rate=float(p['scan.line_rate']), period=float(p['control_period']),
                  overscan=float(p['scan.overscan']), y_motion=str(p['scan.y_motion']),
                  lead_in=float(p['scan.lead_in']), centre_x=float(p['scan.centre_x']),
                  centre_y=float(p['scan.centre_y']),
                  lead_in_sweep=bool(p['scan.lead_in_sweep']),
                  turnaround=str(p['scan.turnaround']))


def scan_offset(params: Mapping[str, Any], sample: Sample) -> Tuple[float, float]:
    """Return the scan's centre on the sample (m): ``scan.offset_*``, negative the centre."""
    ox, oy = float(params['scan.offset_x']), float(params['scan.offset_y'])
    return (ox if ox >= 0 else 0.5 * sample.width, oy if oy >= 0 else 0.5 * sample.length)


def accumulator_from(params: Mapping[str, Any], raster: Raster,
                     sample: Sample) -> ImageAccumulator:
    """Return the empty images of a scan with these scanner parameters."""
    return ImageAccumulator(raster, sample, offset=scan_offset(params, sample),
                            placement=str(params['image.placement']),
                            coupling=(float(params['coupling.y_to_x']),
                                      float(params['coupling.x_to_y'])),
                            noise_rms=float(params['height.noise_rms']),
                            seed=int(params['height.seed']),
                            z_loop=bool(params['scan.z_loop']),
                            mode=str(params.get('scan.mode', 'contact')), tip=tip_from(params),
                            drift=drift_from(params, raster.duration), tilt=tilt_from(params))


def cantilever_from(params: Mapping[str, Any]) -> Cantilever:
    """Build the cantilever of the ``cantilever.*`` parameters."""
    p = _values(params)
    return Cantilever(spring_constant=float(p['cantilever.spring_constant']),
                      setpoint=float(p['cantilever.setpoint']),
                      approach=float(p['cantilever.approach']),
                      adhesion=float(p['cantilever.adhesion']),
                      noise_rms=float(p['cantilever.noise_rms']),
                      seed=int(p['cantilever.seed']))


def tapping_from(params: Mapping[str, Any]) -> TappingCantilever:
    """Build the tapping lever of the ``tapping.*`` parameters (and ``cantilever.approach``)."""
    p = _values(params)
    lever = Lever(frequency=float(p['tapping.frequency']), quality=float(p['tapping.quality']),
                  spring_constant=float(p['tapping.spring_constant']),
                  free_amplitude=float(p['tapping.free_amplitude']))
    return TappingCantilever(lever, setpoint_ratio=float(p['tapping.setpoint']),
                             approach=float(p['cantilever.approach']),
                             detector_bandwidth=float(p['tapping.detector_bandwidth']),
                             noise_rms=float(p['tapping.noise_rms']),
                             seed=int(p['tapping.seed']),
                             dissipation=float(p['tapping.dissipation']))


def probe_from(params: Mapping[str, Any]) -> Union[Cantilever, TappingCantilever]:
    """Build the lever ``scan.mode`` names: contact's cantilever or the tapping lever."""
    p = _values(params)
    return tapping_from(p) if p['scan.mode'] == 'tapping' else cantilever_from(p)


@dataclass(frozen=True)
class ScanSetup:
    """Everything a scan needs: the scanner's values, raster, sample and both axes' loops."""

    scanner: Dict[str, Any]
    raster: Raster
    sample: Sample
    axes: Dict[str, Dict[str, Dict[str, Any]]]
    controller: Optional[str] = None
    filter_kind: Optional[str] = None
    #: The z axis's node sections (``scan.z_loop``), else ``None``.
    z: Optional[Dict[str, Dict[str, Any]]] = None
    z_controller: Optional[str] = None
    z_filter: Optional[str] = None

    @property
    def z_loop(self) -> bool:
        """Return whether the z loop of contact mode is closed."""
        return self.z is not None

    def cantilever(self) -> Union[Cantilever, TappingCantilever]:
        """Return the lever of ``scan.mode``: ``cantilever.*`` or ``tapping.*``."""
        return probe_from(self.scanner)

    @property
    def mode(self) -> str:
        """Return ``contact`` or ``tapping``: what the z loop holds."""
        return str(self.scanner['scan.mode'])

    @property
    def offset(self) -> Tuple[float, float]:
        """Return the scan's centre on the sample (m)."""
        return scan_offset(self.scanner, self.sample)

    def accumulator(self) -> ImageAccumulator:
        """Return the scan's empty images."""
        return accumulator_from(self.scanner, self.raster, self.sample)

    @property
    def drive(self) -> str:
        """Return ``feedback`` or ``open_loop``."""
        return str(self.scanner['scan.drive'])

    def check(self) -> None:
        """Refuse a scan that leaves the sample or whose axes' periods disagree."""
        r = self.raster
        self.sample.check_covers(*r.sample_span(self.offset))
        stages = {axis: self.axes[axis]['stage_sim'] for axis in AXES}
        if self.z is not None:
            stages[Z_AXIS] = self.z['stage_sim']
        for axis, stage in stages.items():
            period = float(stage.get('control_period', 1e-4))
            if not math.isclose(period, r.period, rel_tol=1e-12):
                raise ScanError(f'/{axis}/stage_sim control_period = {period!r} s differs from '
                                f'the scanner\'s {r.period!r} s: the axes run on one clock')

    @classmethod
    def from_sections(cls, sections: Mapping[str, Mapping[str, Any]], *,
                      overrides: Optional[Mapping[str, Any]] = None,
                      controller: Optional[str] = None,
                      filter_kind: Optional[str] = None,
                      z_controller: Optional[str] = None,
                      z_filter: Optional[str] = None) -> 'ScanSetup':
        """Build from a scan file's sections; ``overrides`` are scanner parameters.

        ``controller='none'`` drives both axes open loop (``scan.drive: open_loop``);
        ``z_controller`` and ``z_filter`` override the z axis's ``controller.type`` and
        ``filter.type``.
        """
        scanner = dict(sections.get('/scanner', {}))
        scanner.update(overrides or {})
        if controller == 'none':
            scanner['scan.drive'] = 'open_loop'
            controller = None
        axes = {axis: {node: dict(sections.get(f'/{axis}/{node}', {})) for node in AXIS_NODES}
                for axis in AXES}
        for axis in AXES:
            if not axes[axis]['stage_sim']:
                raise ScanError(f'the scan file has no /{axis}/stage_sim section: a scan needs '
                                'both lateral axes (see config/scan.yaml)')
        if scanner.get('scan.drive') == 'open_loop' and \
                scanner.get('scan.open_loop_scanner', 'calibrated') == 'calibrated':
            for axis in AXES:
                if f'scan.centre_{axis}' in (overrides or {}):
                    raise ScanError(f'scan.centre_{axis} of the calibrated open-loop scanner is '
                                    f'its calibration\'s (/{axis}/open_loop/inverse_filter '
                                    'filter.centre, afm-scan --calibrate); '
                                    'scan.open_loop_scanner=stage takes scan.centre_*')
                axes[axis].update(open_loop_sections(sections, axis))
                scanner[f'scan.centre_{axis}'] = _calibrated_centre(axes[axis], axis)
            scanner.setdefault('scan.lead_in_sweep', True)
        if 'control_period' not in scanner:
            scanner['control_period'] = float(axes['x']['stage_sim'].get('control_period',
                                                                         1e-4))
        values = _values(scanner)
        z = None
        if values['scan.z_loop']:
            z = {node: dict(sections.get(f'/{Z_AXIS}/{node}', {})) for node in AXIS_NODES}
            if not z['stage_sim']:
                raise ScanError('scan.z_loop needs a /z/stage_sim section: the tube, '
                                'actuator: shell (see config/scan.yaml)')
            probe_from(values)
        elif values['scan.mode'] == 'tapping':
            raise ScanError('scan.mode tapping needs the z loop: set scan.z_loop (afm-scan '
                            '--mode tapping sets it)')
        elif z_controller or z_filter:
            raise ScanError('a z controller or filter was given but the z loop is open: set '
                            'scan.z_loop (afm-scan --z-loop)')
        if values['feedforward.z'] != 'none' and not values['scan.z_loop']:
            raise ScanError('feedforward.z line learns the z loop\'s command: it needs '
                            'scan.z_loop true (afm-scan --z-loop)')
        if values['feedforward.type'] != 'none' and values['scan.drive'] != 'feedback':
            raise ScanError('feedforward.type ilc learns into the x loop\'s reference: it needs '
                            'scan.drive feedback (a controller), not the open-loop drive')
        setup = cls(values, raster_from(values), sample_from(values), axes, controller,
                    filter_kind, z, z_controller, z_filter)
        setup.check()
        return setup


def open_loop_sections(sections: Mapping[str, Mapping[str, Any]],
                       axis: str) -> Dict[str, Dict[str, Any]]:
    """Return an axis's open-loop scanner: its ``/AXIS/open_loop/`` stage and filter sections."""
    out = {node: dict(sections.get(f'/{axis}/open_loop/{node}', {})) for node in OPEN_LOOP_NODES}
    missing = [f'/{axis}/open_loop/{node}' for node, values in out.items() if not values]
    if missing:
        raise ScanError(f'scan.drive open_loop with scan.open_loop_scanner calibrated needs '
                        f'the open-loop scanner\'s sections, {" and ".join(missing)} (see '
                        'config/scan.yaml); scan.open_loop_scanner=stage drives the feedback '
                        'stages instead')
    return out


def _calibrated_centre(nodes: Mapping[str, Mapping[str, Any]], axis: str) -> float:
    """Return the open-loop scanner's displacement at the scan's centre (its calibration's)."""
    filt = nodes['inverse_filter']
    if not float(filt.get('filter.sensitivity', 0.0)) > 0.0:
        raise ScanError(f'/{axis}/open_loop/inverse_filter is not calibrated '
                        '(filter.sensitivity 0): run afm-scan --calibrate FILE to write a '
                        'calibrated scan file')
    return float(filt.get('filter.centre', 0.0))


def load_scan(path: str, **kwargs: Any) -> ScanSetup:
    """Read a scan parameter file; see :meth:`ScanSetup.from_sections`."""
    return ScanSetup.from_sections(load_parameter_file(path), **kwargs)
