"""Error root of the companion package."""

from shared.errors import UwbCartoError


class CompanionError(UwbCartoError):
    """Root of the errors raised by the ``companion`` package."""


class ModelError(CompanionError):
    """The drift-predictor model is missing, unreadable or does not match the runtime."""


class RosMessageError(CompanionError):
    """A ROS 2 message could not be encoded or decoded."""


class TransformError(CompanionError):
    """A transform is missing, stale or cannot be interpolated to the requested stamp."""
