"""The real Cartographer as a lockstep backend: wheel odometry and simulated LiDAR in, /tf out.

See ``RealBackend``. The library and its driver come from ``tools.cartographer``
(built by ``make cartographer``); without them every entry point raises
``NotBuiltError``, which the commands turn into exit status 2.
"""

from __future__ import annotations

from shared.errors import UwbCartoError


class NotBuiltError(UwbCartoError):
    """The real Cartographer library or its driver is not built."""


NOT_BUILT = ("the real Cartographer is not built: run `make cartographer` "
             "(or use --cartographer virtual)")


def require() -> None:
    """Raise ``NotBuiltError`` unless the real Cartographer can be used."""
    try:
        import tools.cartographer as api  # noqa: F401
    except ImportError as err:
        raise NotBuiltError(f"{NOT_BUILT} ({err})") from err


class RealBackend:
    """Placeholder until ``tools.cartographer`` is on main: construction raises."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        """Raise ``NotBuiltError`` (the driver is not available)."""
        require()
        raise NotBuiltError(NOT_BUILT)
