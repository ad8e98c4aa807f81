"""The cantilever in contact with the sample: what the z loop of a contact-mode AFM holds.

The tube's free end carries the cantilever's base at height ``b_k = z_k + z_a`` above
the sample's zero level: ``z_k`` the tube's displacement (m, the z stage's truth) and
``z_a`` the approach offset (``cantilever.approach``, m: the base's height when the
tube is at rest).  Under the tip, at its true position, the sample is ``h_k`` high.  In
contact the tip follows the surface and the cantilever bends by the deflection

    delta_k = h_k - b_k        (m; the force on the sample is k_c delta_k)

``k_c`` the spring constant (N/m).  Contact is made when ``delta_k > 0`` and, with an
adhesion (pull-off) force ``F_a`` (N), kept while ``delta_k > -F_a / k_c``: the tip
sticks until the pull exceeds the adhesion, then snaps free.  A free cantilever is
straight: its deflection is 0 whatever the surface does.  The optical lever reads
``d_k = delta_k + n_k`` in contact and ``n_k`` free, ``n_k`` its white noise
(``cantilever.noise_rms``, drawn in step order from ``cantilever.seed``).

The z controller holds ``d_k`` at the setpoint ``delta_sp`` (``cantilever.setpoint``):
its error is ``e_k = d_k - delta_sp`` (a step up bends the cantilever more and the tube
must retract: ``z`` rises with ``e``).  Where the loop keeps up, ``z_k = h_k - z_a -
delta_sp`` and the height image ``z_k + z_a + delta_sp`` is the sample; free, the error
is ``-delta_sp`` whatever the surface, and the tube descends only as fast as the
controller drives it there: "parachuting" after a step down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, Mapping, Tuple

import numpy as np

from afm_controllers.errors import ScanError

__all__ = ['Cantilever', 'contact_step']


def _finite(name: str, value: float, unit: str, *, low: float = -math.inf,
            strict: bool = False) -> float:
    """Return ``value`` as a float, or raise naming the parameter, its unit and its range."""
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise ScanError(f'cantilever.{name} must be a number ({unit}), got {value!r}') from err
    ok = math.isfinite(v) and (v > low if strict else v >= low)
    if not ok:
        bound = f' {">" if strict else ">="} {low:g}' if math.isfinite(low) else ''
        raise ScanError(f'cantilever.{name} must be finite{bound} ({unit}), got {value!r}')
    return v


@dataclass(frozen=True)
class Cantilever:
    """The cantilever and optical lever of contact mode; see the module docstring.

    Parameters
    ----------
    spring_constant : float
        ``k_c``, N/m (> 0).
    setpoint : float
        ``delta_sp``, the deflection the z loop holds, m (> 0: contact mode presses).
    approach : float
        ``z_a``, the cantilever base's height above the sample's zero level with the
        tube at rest, m.
    adhesion : float
        ``F_a``, the pull-off force, N (>= 0; 0: no adhesion).
    noise_rms : float
        The optical lever's white noise, RMS, m (>= 0).
    seed : int
        The lever noise's seed.

    Examples
    --------
    >>> lever = Cantilever(spring_constant=0.2, setpoint=20e-9, adhesion=2e-9)
    >>> round(lever.setpoint_force * 1e9, 3), round(lever.pull_off * 1e9, 3)   # nN, nm
    (4.0, -10.0)
    """

    spring_constant: float = 0.2
    setpoint: float = 50e-9
    approach: float = 0.0
    adhesion: float = 0.0
    noise_rms: float = 0.05e-9
    seed: int = 11

    def __post_init__(self) -> None:
        """Refuse a cantilever that cannot hold contact, naming the parameter."""
        _finite('spring_constant', self.spring_constant, 'N/m', low=0.0, strict=True)
        _finite('setpoint', self.setpoint, 'm, the deflection held in contact', low=0.0,
                strict=True)
        _finite('approach', self.approach, 'm')
        _finite('adhesion', self.adhesion, 'N', low=0.0)
        _finite('noise_rms', self.noise_rms, 'm', low=0.0)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ScanError(f'cantilever.seed must be a whole number >= 0, got {self.seed!r}')

    @property
    def pull_off(self) -> float:
        """Return ``-F_a / k_c``: the deflection (m, <= 0) below which contact breaks."""
        return -self.adhesion / self.spring_constant

    @property
    def setpoint_force(self) -> float:
        """Return ``k_c delta_sp``: the force the tip presses with at the setpoint (N)."""
        return self.spring_constant * self.setpoint

    #: The scan mode this lever images.
    mode = 'contact'
    #: ``controller.error_sign`` of the z controller: ``e = -(delta_sp - d) = d - delta_sp``.
    error_sign = -1

    @property
    def height_offset(self) -> float:
        """Return ``z_a + delta_sp`` (m): the height image is ``z + z_a + delta_sp``."""
        return self.approach + self.setpoint

    def kernel_constants(self, period: float) -> np.ndarray:
        """Return the z kernel's lever constants (``period`` s: tapping's need it).

        ``[delta_sp, z_a, pull_off, noise, error_sign, 0 (contact), 0, 0, 0]``.
        """
        del period                          # contact has no dynamics of its own
        return np.array([self.setpoint, self.approach, self.pull_off, self.noise_rms,
                         float(self.error_sign), 0.0, 0.0, 0.0, 0.0])

    def start(self) -> Tuple[float, float]:
        """Return the (unused in contact) envelope and detector state: both 0."""
        return 0.0, 0.0

    def imaged(self, gain: float, run: Mapping[str, np.ndarray]) -> Dict[str, np.ndarray]:
        """Return what the images take of the z loop's steps (both engines call this).

        ``height`` is the command (C/m^2) through the tube's static ``gain`` (m per
        C/m^2) and ``height_sensor`` the tube's sensor (m), each plus ``z_a +
        delta_sp`` so that a loop that keeps up images the sample itself;
        ``deflection`` the reading minus the setpoint (the error image); ``free`` 1
        where the tip was out of contact.
        """
        offset = self.height_offset
        return {'height': gain * np.asarray(run['command']) + offset,
                'height_sensor': np.asarray(run['measurement']) + offset,
                'deflection': np.asarray(run['deflection']) - self.setpoint,
                'free': np.asarray(run['free'])}

    def describe(self) -> str:
        """Return a one-line summary for reports."""
        adhesion = f', adhesion {self.adhesion * 1e9:g} nN' if self.adhesion else ''
        return (f'cantilever {self.spring_constant:g} N/m at {self.setpoint * 1e9:g} nm '
                f'deflection ({self.setpoint_force * 1e9:.3g} nN){adhesion}, lever noise '
                f'{self.noise_rms * 1e9:g} nm RMS')


def contact_step(deflection: float, in_contact: bool, pull_off: float) -> Tuple[bool, float]:
    """Return ``(in contact, deflection read without noise)`` for one step.

    ``deflection`` is ``h_k - b_k`` (m), ``pull_off`` :attr:`Cantilever.pull_off`.

    Examples
    --------
    >>> contact_step(5e-9, False, 0.0), contact_step(-1e-9, True, 0.0)
    ((True, 5e-09), (False, 0.0))
    >>> contact_step(-1e-9, True, -2e-9)      # adhesion holds the tip down
    (True, -1e-09)
    """
    touching = deflection > pull_off if in_contact else deflection > 0.0
    return touching, (deflection if touching else 0.0)
