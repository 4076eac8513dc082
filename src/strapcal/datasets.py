"""The datasets/ layout and the session.yaml schema.

Layout (recorded, imported and simulated data alike)::

    datasets/<unit>/<session>/samples.parquet   raw samples (schema: strapcal.schemas.SAMPLES
                                                minus unit/session, which the folder names give)
    datasets/<unit>/<session>/session.yaml      session metadata (:class:`SessionMeta`)
    datasets/<unit>/<session>/truth.json        simulated sessions only: the simulator's truth
    datasets/<unit>/<session>/protocol.yaml     optional: a user-defined protocol for this session

Unit and session ids are single path components: letters, digits, ``-``, ``_`` and ``.``, not
starting with ``.`` (so never ``..`` or a path separator).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "ID_PATTERN",
    "SESSION_SCHEMA_VERSION",
    "SessionMeta",
    "validate_id",
]

SESSION_SCHEMA_VERSION = 1

ID_PATTERN = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,127}$")


def validate_id(value: str, *, what: str = "unit id") -> str:
    """Return ``value`` if it is a safe single path component, else raise ``ValueError``.

    >>> validate_id("imu-007")
    'imu-007'
    """
    if not isinstance(value, str) or not ID_PATTERN.match(value) or value in {".", ".."}:
        raise ValueError(
            f"invalid {what} {value!r}: use letters, digits, '-', '_' and '.', "
            "not starting with '.', no path separators"
        )
    return value


@dataclass(frozen=True)
class SessionMeta:
    """Metadata of one recording session (the content of session.yaml).

    ``raw_units`` maps ``"acc"``/``"gyr"``/``"temp"`` to the raw unit of that channel group
    (``duty_cycle``, ``V``, ``counts``, ``m/s^2``, ``g``, ``deg/s``, ``rad/s``, ``degC``).
    ``content_hashes`` maps file names in the session folder to their sha256.
    """

    unit: str
    session: str
    date: str
    sensor_model: str
    raw_units: dict[str, str]
    sample_rate_hz: float
    protocol: str
    temperature_setpoint_c: float | None = None
    operator: str | None = None
    notes: str | None = None
    content_hashes: dict[str, str] = field(default_factory=dict)
    schema: int = SESSION_SCHEMA_VERSION

    def to_dict(self) -> dict[str, Any]:
        """The session.yaml document (keys in a fixed order)."""
        return {
            "schema": self.schema,
            "unit": self.unit,
            "session": self.session,
            "date": self.date,
            "sensor_model": self.sensor_model,
            "raw_units": dict(sorted(self.raw_units.items())),
            "sample_rate_hz": self.sample_rate_hz,
            "protocol": self.protocol,
            "temperature_setpoint_c": self.temperature_setpoint_c,
            "operator": self.operator,
            "notes": self.notes,
            "content_hashes": dict(sorted(self.content_hashes.items())),
        }
