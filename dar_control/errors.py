"""Domain errors of the core. Each subclasses a built-in so callers may catch
``ValueError``; messages name the argument, the value and the allowed range."""


class DarError(Exception):
    """Base of every error raised on purpose by dar_control."""


class DomainError(DarError, ValueError):
    """An argument outside its allowed range (NaN, dt <= 0, order out of range, ...)."""


class DimensionError(DomainError):
    """An array of the wrong shape."""


class ConfigError(DomainError):
    """A configuration file or parameter set that cannot be used."""


class FrameError(DarError, ValueError):
    """A serial frame that cannot be decoded (bad sync, length, CRC or payload)."""


class BagError(DarError, OSError):
    """A recording that cannot be written or read."""
