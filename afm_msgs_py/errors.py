"""Exceptions raised by :mod:`afm_msgs_py`."""

__all__ = ['MessageError', 'BagError', 'BagExistsError', 'DamagedBagError',
           'ParameterTextError', 'ClaimedError']


class MessageError(ValueError):
    """A message's content breaks the topic contract (non-finite, wrong shape, bad stamp)."""


class BagError(ValueError):
    """A bag cannot be written or read: missing, corrupt, truncated, or lacking a topic."""


class BagExistsError(BagError, FileExistsError):
    """The output bag folder exists already; bags are never overwritten."""


class DamagedBagError(BagError):
    """A bag has damaged parts (CRC mismatch, unreadable bytes) that lost messages."""


class ParameterTextError(ValueError):
    """A parameter file is refused before it is read as YAML: too large, not text, aliases."""


class ClaimedError(RuntimeError):
    """A name another process on this host holds (:mod:`afm_msgs_py.host_claim`)."""

    def __init__(self, name: str, holder: str) -> None:
        """``name`` is the claimed name; ``holder`` the PID written by its holder."""
        super().__init__(f'{name} is held by PID {holder or "unknown"}')
        self.name = name
        self.holder = holder
