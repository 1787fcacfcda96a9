"""Typed errors. The CLI turns any :class:`ConductorError` into a one-line message."""


class ConductorError(Exception):
    """Base class of every error Conductor raises on purpose."""


class ConfigError(ConductorError):
    """A configuration value or file is invalid (unknown key, wrong type, bad range)."""


class ContractError(ConductorError, ValueError):
    """An array handed to a contract has the wrong shape, dtype or non-finite values."""


class RecordingError(ConductorError):
    """A recorded dataset folder or frame is missing, corrupt or of an unknown version."""


class TimeOrderError(ConductorError, ValueError):
    """An input's timestamp is stale, duplicated or out of order."""
