"""Exceptions raised by :mod:`afm_controllers`."""

__all__ = ['ControllerError', 'DesignError', 'AssumptionError', 'SynthesisTimeout',
           'NotRobustError', 'ScanError']


class ControllerError(ValueError):
    """A controller parameter or input is unusable; the message says which and why."""


class DesignError(ControllerError):
    """An H2 / H-infinity design failed; the message names the failing step."""


class AssumptionError(DesignError):
    """A standing assumption (i)-(v) of the Chapter 6 synthesis does not hold."""


class SynthesisTimeout(DesignError):
    """The synthesis did not return within its time limit (see SLICOT pitfalls)."""


class NotRobustError(DesignError):
    """A design whose sampled loop is not stable over the hysteresis's gain span."""


class ScanError(ControllerError):
    """A virtual scan that cannot be made: a bad sample, raster, image or file."""
