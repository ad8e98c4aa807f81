"""An open-loop scanner's linear drive, calibrated over the scan range by its sensor.

An open-loop scanner turns the position it is asked for into a field through a
straight line, ``E = E_c + (r - y_c) / s`` (the calibrated ``linear`` filter,
:class:`afm_controllers.filters.inverse_filter.InverseFilter`): ``s`` the sensitivity
(m per V/m; nm/V on an instrument), ``E_c`` the bias field at the scan's centre, ``y_c``
the displacement there.  A user calibrates ``s`` over the range the scan will use, as
this module does with the stage's position sensor:

1. Drive the axis from rest, in ``scan.lead_in``, to a triangle at the scan's line rate
   over its travel (fast axis: the scan with its overscan; slow axis: the scan's
   length), through the linear law of the current ``s`` and ``y_c``.
2. Fit a straight line ``y = y_c' + s' (E - E_c)`` by least squares to the sensor's
   readings of the last :data:`FIT_LINES` lines within the imaged range, the trace
   and the retrace alike (the hysteresis loop is then split evenly between them).
3. The field range the drive covers depends on ``s``: move halfway to ``s'`` and
   ``y_c'`` and repeat from a stage at rest, until the fit agrees with the drive within
   :data:`TOLERANCE` (``s`` relative, ``y_c`` of the travel).

What the straight line leaves -- the hysteresis loop, the branches' curvature and
creep -- is the fit's residual, reported (:class:`Calibration`): the distortion an
image of this scanner shows.  ``E_c`` is the user's choice: the lower it lies on a
unipolar stack's range, the nearer the drive comes to zero field, where the
hysteresis loop of a poled stack is widest (docs/scan.md, "Open loop").
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any, Dict, Mapping

import numpy as np

from afm_controllers.errors import ControllerError, ScanError
from afm_controllers.filters.inverse_filter import InverseFilter
from afm_controllers.scan.raster import Raster, raised_cosine
from afm_stage_sim.errors import AfmStageError

__all__ = ['FIT_LINES', 'TOLERANCE', 'MAX_ROUNDS', 'Calibration', 'calibrate_axis',
           'calibrated_sections']

#: Lines the straight line is fitted to: the last of :data:`DRIVE_LINES`.
FIT_LINES = 2
#: Lines each calibration run drives after its lead-in.
DRIVE_LINES = 4
#: Relative change of ``s`` (and of ``y_c``, over the travel) at which the rounds stop.
TOLERANCE = 1e-4
#: Rounds before the calibration gives up.
MAX_ROUNDS = 30


@dataclass(frozen=True)
class Calibration:
    """An axis's calibrated linear drive and what the straight line leaves."""

    axis: str
    #: ``s``: the stage's displacement per field, m per V/m.
    sensitivity: float
    #: ``y_c``: the displacement at ``E_c``, m.
    centre: float
    #: ``E_c``: the bias field at the scan's centre, V/m.
    E_centre: float
    #: The rod's static gain the filter's command is scaled by, m per C/m^2.
    rod_gain: float
    #: The fields the drive spans over the axis's travel, V/m.
    field_range: tuple
    #: The imaged range the line was fitted over, m.
    fit_range: float
    #: RMS and largest distance of the readings from the line, m.
    residual_rms: float
    residual_max: float
    #: The largest trace-retrace gap at one field, m (the loop's width).
    loop_width: float
    rounds: int

    def filter_values(self) -> Dict[str, float]:
        """Return the ``inverse_filter`` parameters that hold this calibration."""
        return {'filter.sensitivity': self.sensitivity, 'filter.centre': self.centre,
                'filter.E_centre': self.E_centre, 'filter.rod_gain': self.rod_gain}

    def summary(self) -> str:
        """Return one line: ``s``, ``y_c`` and what the line leaves, in um."""
        lo, hi = self.field_range
        return (f'{self.axis}: s = {self.sensitivity * 1e12:.4f} um per MV/m, centre '
                f'{self.centre * 1e6:.3f} um at {self.E_centre * 1e-6:.3f} MV/m, fields '
                f'{lo * 1e-6:.3f} to {hi * 1e-6:.3f} MV/m; the line leaves '
                f'{self.residual_rms * 1e9:.0f} nm RMS, {self.residual_max * 1e9:.0f} nm max '
                f'({100 * self.residual_max / self.fit_range:.1f}% of the '
                f'{self.fit_range * 1e6:.2f} um fitted), loop width '
                f'{self.loop_width * 1e9:.0f} nm ({self.rounds} rounds)')


def _triangle(raster: Raster, centre: float, half_travel: float, rest: float) -> np.ndarray:
    """Return the drive's positions: lead-in from ``rest``, then :data:`DRIVE_LINES` lines."""
    half = int(round(1.0 / (raster.line_rate * raster.period))) // 2
    up = np.linspace(-1.0, 1.0, half, endpoint=False)
    line = np.concatenate([up, -up])
    lead = int(round(raster.lead_in / raster.period))
    start = centre - half_travel
    blend = raised_cosine(np.arange(1, lead + 1) / max(lead, 1))
    return np.concatenate([rest + blend * (start - rest),
                           centre + half_travel * np.tile(line, DRIVE_LINES)])


def calibrate_axis(axis: str, nodes: Mapping[str, Mapping[str, Any]], raster: Raster) -> \
        Calibration:
    """Calibrate an open-loop axis's linear drive; see the module docstring.

    ``nodes`` holds the axis's ``stage_sim`` and ``inverse_filter`` sections (its
    ``filter.E_centre`` is kept; its ``filter.sensitivity``, when set, is the first
    round's guess).
    """
    from afm_stage_sim.plant.schema import stage_from_parameters
    from afm_stage_sim.plant.stage import run_open_loop
    # The line itself: linear, never adaptive, whatever the scan's filter is.
    filt = dict(nodes['inverse_filter'], control_period=raster.period)
    filt.update({'filter.type': 'linear', 'filter.adaptive': False})
    try:
        stage = stage_from_parameters(nodes['stage_sim'])
        gain = float(stage.actuator.static_gain)
        filt['filter.rod_gain'] = gain
        E_c = float(filt.get('filter.E_centre', 0.0))
        first = _line(filt)
    except (AfmStageError, ControllerError) as err:
        raise ScanError(f'/{axis}/open_loop: {err}') from err
    if not first.E_min < E_c < first.E_max:
        raise ScanError(f'/{axis}/open_loop/inverse_filter filter.E_centre = {E_c:g} V/m lies '
                        f'outside the filter\'s fields [{first.E_min:g}, {first.E_max:g}]')
    fast = axis == 'x'
    half_travel = raster.half_travel_x if fast else 0.5 * raster.size_y
    half_imaged = 0.5 * (raster.size_x if fast else raster.size_y)
    rest = float(stage.actuator.displacement)
    n_line = int(round(1.0 / (raster.line_rate * raster.period)))
    s = float(filt.get('filter.sensitivity', 0.0)) or gain * first.P_max / first.E_max
    y_c = float(filt.get('filter.centre', 0.0)) or rest + s * E_c
    for rounds in range(1, MAX_ROUNDS + 1):
        filt.update({'filter.sensitivity': s, 'filter.centre': y_c})
        law = _line(filt)
        r = _triangle(raster, y_c, half_travel, rest)
        fields = law.linear_fields(r / gain)
        # From the stage at rest each round: a copy of the poled one built above.
        run = run_open_loop(copy.deepcopy(stage), fields)
        tail = slice(fields.size - FIT_LINES * n_line, fields.size)
        E, y, want = fields[tail], np.asarray(run.measurement)[tail], r[tail]
        keep = np.abs(want - y_c) <= half_imaged
        slope, at_centre = np.polyfit(E[keep] - E_c, y[keep], 1)
        if not (math.isfinite(slope) and slope > 0.0):
            raise ScanError(f'the {axis} open-loop scanner does not move with its field '
                            f'(fitted s = {slope:g} m per V/m): no linear drive calibrates it')
        if abs(slope - s) <= TOLERANCE * s and \
                abs(at_centre - y_c) <= TOLERANCE * 2.0 * half_travel:
            break
        # Halfway: a larger s drives a smaller field span, whose slope is smaller (the
        # hysteresis narrows), so taking the fit whole overshoots from side to side.
        s, y_c = math.sqrt(s * float(slope)), 0.5 * (y_c + float(at_centre))
    else:
        raise ScanError(f'the {axis} open-loop calibration did not settle in {MAX_ROUNDS} '
                        f'rounds (s = {s:g} m per V/m)')
    field_range = (E_c - half_travel / s, E_c + half_travel / s)
    if field_range[0] < law.E_min or field_range[1] > law.E_max:
        raise ScanError(f'the {axis} scan needs fields from {field_range[0]:g} to '
                        f'{field_range[1]:g} V/m, beyond the filter\'s [{law.E_min:g}, '
                        f'{law.E_max:g}]: a smaller scan, or filter.E_centre nearer the '
                        'middle')
    residual = y[keep] - (y_c + s * (E[keep] - E_c))
    return Calibration(axis, s, y_c, E_c, gain, field_range, 2.0 * half_imaged,
                       float(np.sqrt(np.mean(residual ** 2))), float(np.max(np.abs(residual))),
                       _loop_width(E[keep], y[keep]), rounds)


def _line(filt: Mapping[str, Any]) -> InverseFilter:
    """Return the linear filter of ``filt`` (its calibration's straight line)."""
    from afm_controllers.schema import make_filter
    line = make_filter(filt)
    assert isinstance(line, InverseFilter)          # linear and not adaptive: set above
    return line


def _loop_width(E: np.ndarray, y: np.ndarray) -> float:
    """Return the largest gap between the rising and the falling readings at one field."""
    rising = np.gradient(E) > 0.0
    grid = np.linspace(max(E[rising].min(), E[~rising].min()),
                       min(E[rising].max(), E[~rising].max()), 200)
    up = np.interp(grid, *_sorted(E[rising], y[rising]))
    down = np.interp(grid, *_sorted(E[~rising], y[~rising]))
    return float(np.max(np.abs(down - up)))


def _sorted(x: np.ndarray, y: np.ndarray) -> tuple:
    order = np.argsort(x)
    return x[order], y[order]


def calibrated_sections(sections: Mapping[str, Mapping[str, Any]],
                        overrides: Mapping[str, Any]) -> tuple:
    """Return a scan file's sections with both axes' open-loop drives calibrated.

    ``overrides`` are scanner parameters (the command line's): the calibration is made
    for that scan, and they go into the scanner's section.  Returns ``(sections,
    calibrations)``.
    """
    from afm_controllers.scan.schema import AXES, open_loop_sections, raster_from
    out = {node: dict(values) for node, values in sections.items()}
    scanner = dict(out.get('/scanner', {}), **dict(overrides))
    out['/scanner'] = scanner
    if 'control_period' not in scanner:
        x_stage = out.get('/x/stage_sim', {})
        scanner['control_period'] = float(x_stage.get('control_period', 1e-4))
    raster = raster_from(scanner)
    done = []
    for axis in AXES:
        cal = calibrate_axis(axis, open_loop_sections(out, axis), raster)
        out[f'/{axis}/open_loop/inverse_filter'].update(cal.filter_values())
        done.append(cal)
    return out, done
