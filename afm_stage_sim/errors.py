"""Exceptions raised by :mod:`afm_stage_sim`.

Every error subclasses a built-in (``ValueError`` or ``TypeError``) so callers
that do not know this package can still catch it, and every message says what
was wrong and what is accepted.
"""

__all__ = [
    'AfmStageError',
    'ModelError',
    'DensityError',
    'QuadratureError',
    'StateError',
    'OutOfRangeError',
    'ParameterFileError',
    'InputDataError',
    'OutputError',
]


class AfmStageError(Exception):
    """Base class of every error raised by this package."""


class ModelError(AfmStageError, ValueError):
    """A model parameter has a value the model cannot use."""


class DensityError(ModelError):
    """A density specification is unknown, negative or of the wrong size."""


class QuadratureError(ModelError):
    """A quadrature specification (node count, interval) is invalid."""


class StateError(ModelError):
    """A kernel state does not fit the model or contradicts its field."""


class OutOfRangeError(ModelError):
    """A target polarization cannot be reached within the field limits."""


class ParameterFileError(AfmStageError, ValueError):
    """A ROS parameter file is missing, malformed or lacks a section."""


class InputDataError(AfmStageError, ValueError):
    """Input data (CSV columns, arrays) is missing, non-finite or mismatched."""


class OutputError(AfmStageError, OSError):
    """An output file cannot be written where asked: its folder is missing or read-only."""
