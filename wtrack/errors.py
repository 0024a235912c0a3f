"""Errors the command line reports as one line with exit code 2."""

from __future__ import annotations


class UsageError(ValueError):
    """A problem with the command line or its inputs (exit code 2)."""
