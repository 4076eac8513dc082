"""Shared CLI helpers: one-line errors on stderr with a non-zero exit code."""

from __future__ import annotations

import sys
from typing import NoReturn

import typer

__all__ = ["fail"]


def fail(message: str, *, code: int = 2) -> NoReturn:
    """Print ``error: message`` on stderr and exit with ``code``."""
    print(f"error: {message}", file=sys.stderr)
    raise typer.Exit(code)
