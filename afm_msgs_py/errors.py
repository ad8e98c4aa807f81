"""Exceptions raised by :mod:`afm_msgs_py`."""

__all__ = ['MessageError']


class MessageError(ValueError):
    """A message's content breaks the topic contract (non-finite, wrong shape, bad stamp)."""
