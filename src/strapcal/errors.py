"""User-facing errors.

Every error a user can cause derives from :class:`StrapcalError`; its message is one line that
names the file, field or value at fault and what would fix it. The CLI prints it as
``error: <message>`` on stderr and exits non-zero, having changed nothing on disk.
"""

from __future__ import annotations

__all__ = ["ConfigError", "FitError", "InputError", "StrapcalError"]


class StrapcalError(Exception):
    """Base of all user-facing errors (one-line message)."""


class ConfigError(StrapcalError):
    """pipeline.yaml, session.yaml, a protocol or a params value is invalid."""


class InputError(StrapcalError):
    """Raw input data is unusable (missing columns, wrong units, non-monotonic time, ...)."""


class FitError(StrapcalError):
    """A fit cannot be made from the data (too few poses, no static segment, no convergence, ...)."""
