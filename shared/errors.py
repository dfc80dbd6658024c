"""Error roots: one for the whole project, and the one for the shared package."""


class UwbCartoError(Exception):
    """Root of every error this project raises on purpose.

    Each package derives its own root from this one (``EdgeError``,
    ``CompanionError``) so a CLI can catch "ours" without swallowing bugs.
    """


class SharedError(UwbCartoError):
    """Root of the errors raised by the ``shared`` package."""


class ConfigError(SharedError):
    """A configuration file is missing, malformed, or fails validation."""


class RecordError(SharedError):
    """A wire record could not be decoded (malformed, truncated, wrong version)."""


class KeyExprError(SharedError):
    """A robot id or key expression is not usable as a Zenoh key."""
