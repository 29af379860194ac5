"""The one error of the bags package: a bag is missing, unreadable or does not hold what was asked for."""

from __future__ import annotations


class BagError(ValueError):
    """A bag is missing, unreadable, or does not hold what was asked for. The text names the file."""
