"""Errors of the Cartographer driver package (one root: ``CartographerError``)."""

from __future__ import annotations

from shared.errors import UwbCartoError


class CartographerError(UwbCartoError):
    """Root of every error raised by ``tools.cartographer``."""


class NotBuiltError(CartographerError):
    """The library or the driver extension is not built (run ``make cartographer``)."""


class CartographerInputError(CartographerError, ValueError):
    """Bad input refused before it reaches Cartographer (which would abort on it)."""
