"""The z loop: the tube holds the lever's deflection (contact) or its amplitude (tapping).

The z axis is the offline closed-loop engine's parts (:func:`afm_controllers.loop.engine.
build_loop`) built from the scan file's ``/z`` sections: the tube (``actuator: shell``,
the cylindrical z-shell of Sections 2.5.2 and 3.5, stepped as (3.69)-(3.72)), its
hysteresis truth (2.9)-(2.14), its inverse filter (Algorithm 7's inverse, or the
linear scaling) and its controller -- PI (5.7) by default, or an H2 / H-infinity
design of Chapter 6.  Where the lateral loops track the raster, this one tracks the
cantilever's setpoint: at step ``k`` the lever reads the deflection of
:mod:`afm_controllers.scan.contact` at the tip's true position (the lateral stages'
truth at ``t_k``), and the controller answers ``e_k = d_k - delta_sp``.  Its inputs
are the heights ``h_k`` under the tip, known once the lateral axes have run a block,
so the z loop runs a block behind them and does not slow them.  In tapping mode the
lever is :class:`~afm_controllers.scan.tapping.TappingCantilever`: the reading ``a_k``
is the amplitude detector's over the gap ``z_k + z_a - h_k`` and the error ``e_k = A_sp
- a_k``; the same tube, filter and controller hold it.

``ZLoop.run`` returns each step's lever reading, contact, tube sensor, tube
displacement, command, field and clamping; :meth:`ZLoop.images_of` turns them into
what :class:`~afm_controllers.scan.imaging.ImageAccumulator` images.  ``engine='auto'``
runs the block compiled (:mod:`afm_controllers.scan.z_kernel`) where it covers the parts;
``python`` steps it here: the same numbers, bit for bit.
"""

from __future__ import annotations

import math
from typing import Any, Dict, Optional, Union

import numpy as np

from afm_controllers.errors import ControllerError, ScanError
from afm_controllers.loop.engine import build_loop
from afm_controllers.loop.loop import check_engine
from afm_controllers.scan.contact import Cantilever, contact_step
from afm_controllers.scan.tapping import TappingCantilever, tapping_step
from afm_controllers.scan.z_kernel import Z_ROWS, run_z_compiled, z_plan
from afm_stage_sim.errors import AfmStageError

__all__ = ['ZLoop', 'Probe', 'Z_ERROR_SIGN', 'check_error_sign']

#: The lever the z loop holds: contact mode's or tapping mode's.
Probe = Union[Cantilever, TappingCantilever]

#: ``controller.error_sign`` of the z controller in each mode: ``e = s (r - y)``.  In
#: contact the deflection rises with the sample, so ``e = d_k - delta_sp`` (-1); in
#: tapping the amplitude falls with it, so ``e = A_sp - a_k`` (1).  Either way a step up
#: gives ``e > 0`` and the tube retracts.
Z_ERROR_SIGN = {'contact': Cantilever.error_sign, 'tapping': TappingCantilever.error_sign}

_COMMAND = Z_ROWS.index('command')

_WHY = {'contact': 'the deflection minus the setpoint',
        'tapping': 'the amplitude setpoint minus the amplitude'}


def check_error_sign(controller: Dict[str, Any], mode: str = 'contact') -> None:
    """Refuse a ``/z/controller`` ``controller.error_sign`` other than ``mode``'s."""
    want = Z_ERROR_SIGN[mode]
    sign = controller.get('controller.error_sign', want)
    if sign != want:
        raise ScanError(f'/z/controller controller.error_sign must be {want} in {mode} mode, '
                        f'got {sign!r}: the z loop\'s error is {_WHY[mode]} (a step up must '
                        'retract the tube); leave it out and the mode sets it')


class ZLoop:
    """The z axis of contact mode, run a block of steps at a time; see the module docstring."""

    def __init__(self, sections: Dict[str, Dict[str, Any]], cantilever: Probe, *,
                 controller: Optional[str] = None, filter_kind: Optional[str] = None,
                 engine: str = 'auto') -> None:
        """Build the tube's loop from the ``/z`` sections; the keywords override types."""
        check_engine(engine)
        check_error_sign(sections['controller'], cantilever.mode)
        try:
            parts = build_loop(dict(sections, reference={}), controller=controller,
                               filter_kind=filter_kind)
        except (ControllerError, AfmStageError) as err:
            raise ScanError(f'axis z: {err}') from err
        self.parts = parts
        self.sections = sections
        self.cantilever = cantilever
        self.engine = engine
        self.report = f'{parts.report}\n{cantilever.describe()}'
        self.gain = float(parts.stage.actuator.static_gain)
        #: ``[in contact (tapping: tapping), A, a]``: the lever's state between blocks.
        self.state = np.array([0.0, *cantilever.start()])
        self._rng = np.random.default_rng(cantilever.seed)
        self._plan = z_plan(parts.stage, parts.controller, parts.inverse_filter) \
            if engine == 'auto' else None
        self._constants = cantilever.kernel_constants(parts.stage.period)
        #: The line-to-line feedforward (:meth:`learn_lines`), or None.
        self.learner: Any = None
        self._k = 0

    def learn_lines(self, values: Dict[str, Any], raster: Any) -> None:
        """Learn line to line per the ``feedforward.z*`` values, if asked (refused: raises)."""
        from afm_controllers.scan.z_feedforward import z_line_learner, z_model_loop
        if values.get('feedforward.z', 'none') == 'none':
            return
        self.learner = z_line_learner(values, raster, self.parts,
                                      z_model_loop(self.sections, self.parts))
        if self.learner is not None:
            self.report += '\n' + self.learner.describe()

    @property
    def in_contact(self) -> bool:
        """Return whether the tip touched the sample in the last period (tapping: tapped)."""
        return bool(self.state[0] > 0.5)

    def run(self, heights: np.ndarray) -> Dict[str, np.ndarray]:
        """Run one period per height ``h_k`` (m, under the tip at ``t_k``); see :data:`Z_ROWS`.

        With a learner the run pauses at each line's end to learn the next line's
        feedforward.
        """
        h = np.ascontiguousarray(heights, dtype=float)
        n = h.size
        lever = self._rng.standard_normal(n)
        out = np.empty((len(Z_ROWS), n))
        start = self._k
        ends = [] if self.learner is None else self.learner.boundaries(start, start + n)
        for end in ends + [start + n]:
            a, b = self._k - start, end - start
            if b > a:
                self._piece(h[a:b], lever[a:b], out[:, a:b])
                if self.learner is not None:
                    self.learner.take(self._k, out[_COMMAND, a:b])
                self._k = end
        return {name: out[row] for row, name in enumerate(Z_ROWS)}

    def _piece(self, h: np.ndarray, lever: np.ndarray, out: np.ndarray) -> None:
        zff = None if self.learner is None else \
            self.learner.feedforward[self._k:self._k + h.size]
        done = 0
        if self._plan is not None and h.size:
            p = self.parts
            done = run_z_compiled(self._plan, p.stage, p.controller, p.inverse_filter, h,
                                  lever, self._constants, self.state, out, zff)
        if done < h.size:
            self._python(h[done:], lever[done:], out[:, done:],
                         None if zff is None else zff[done:])

    def _python(self, h: np.ndarray, lever: np.ndarray, out: np.ndarray,
                zff: Optional[np.ndarray]) -> None:
        p = self.parts
        stage, tube = p.stage, p.stage.actuator
        control = p.controller.step
        invert = p.inverse_filter.step if p.inverse_filter is not None else None
        setpoint, approach, pull_off, rms, sign, tapping, A0, growth, gain = \
            self._constants.tolist()
        period_ns = int(round(stage.period * 1e9))
        contact = self.in_contact
        amp, det = float(self.state[1]), float(self.state[2])
        for k in range(h.size):
            z = tube.displacement
            pinned = False
            if tapping:
                amp, det, free, pinned = tapping_step(z + approach - float(h[k]), amp, det,
                                                      A0, growth, gain)
                contact = not free
                reading = det + rms * float(lever[k])
            else:
                contact, bent = contact_step(float(h[k]) - (z + approach), contact, pull_off)
                reading = bent + rms * float(lever[k])
            out[0, k] = stage.step_index * period_ns * 1e-9
            out[1, k] = reading
            out[2, k] = 0.0 if contact else 1.0
            out[3, k] = stage.measurement
            out[4, k] = z
            out[8, k] = 1.0 if pinned else 0.0
            u = control(sign * (setpoint - reading))
            if zff is not None:
                u = u + float(zff[k])
            out[5, k] = u
            if invert is None:
                out[6, k] = math.nan
                out[7, k] = 0.0
                stage.advance_polarization(u)
            else:
                field = invert(u)
                out[6, k] = field
                out[7, k] = float(stage.advance(field).clamped)
        self.state[:] = (1.0 if contact else 0.0, amp, det)

    def images_of(self, run: Dict[str, np.ndarray]) -> Dict[str, np.ndarray]:
        """Return a block's imaged quantities (the lever's ``imaged``)."""
        return self.cantilever.imaged(self.gain, run)
