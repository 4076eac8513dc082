"""The datasets/ layout and the session.yaml schema.

Layout (recorded, imported and simulated data alike)::

    datasets/<unit>/<session>/samples.parquet   raw samples (schema: strapcal.schemas.SAMPLES
                                                minus unit/session, which the folder names give)
    datasets/<unit>/<session>/session.yaml      session metadata (:class:`SessionMeta`)
    datasets/<unit>/<session>/truth.json        simulated sessions only: the simulator's truth
    datasets/<unit>/<session>/protocol.yaml     optional: a user-defined protocol for this session

    datasets/<unit>/<session>/sections.json     optional: labelled sample ranges of the recording
                                                (imucal-style section lists), ``[{"step", "label",
                                                "start", "end"}, ...]`` with exclusive ``end``

Unit and session ids are single path components: letters, digits, ``-``, ``_`` and ``.``, not
starting with ``.`` (so never ``..`` or a path separator). Folders starting with ``.`` are ignored
by :func:`scan_datasets` (``strapcal import`` builds a session in such a folder, then renames it).

session.yaml
------------
A YAML mapping with the keys of :meth:`SessionMeta.to_dict`::

    schema: 1                      # SESSION_SCHEMA_VERSION
    unit: imu-007                  # must equal the unit folder name
    session: ferraris-01           # must equal the session folder name
    date: "2026-12-12"             # ISO 8601 date or datetime of the recording, or "unknown"
    date_source: recording         # optional: where the date came from (DATE_SOURCES)
    sensor_model: si               # shipped model, sensor-model file, "none", or a free label
    raw_units: {acc: m/s^2, gyr: deg/s, temp: degC}
    sample_rate_hz: 102.4          # nominal rate; the ingest checks it against the timestamps
    protocol: ferraris             # a shipped or project protocol name (protocol.yaml wins), or "none"
    temperature_setpoint_c: null   # optional
    operator: null                 # optional
    notes: null                    # optional
    content_hashes: {samples.parquet: <sha256>}   # optional: verified on ingest
    device_id: 2424842             # optional: the sensor's id as the autopilot logs it
    sensor_temperature_c: 40.2     # optional: mean sensor temperature of the recording, degC

``date`` is the recording's own: a log's start time (``date_source: recording``), the file's
modification date for files that carry no clock (``file_mtime``), the one given on the command
line (``given``), or ``unknown`` (:data:`DATE_UNKNOWN`) -- never the day of the import.
``device_id`` is what PX4 logs as ``sensor_accel.device_id`` (the id its ``TC_A0_ID`` must equal)
or ArduPilot as ``INS_ACC_ID``; it is a non-negative integer.

``raw_units`` needs ``acc`` and ``gyr`` (``temp`` defaults to ``degC``). For a shipped sensor model the
declared units must be the model's own; any other value must declare both.

``sensor_model`` is one of

- a shipped model name (:data:`strapcal.sensors.SENSOR_MODELS`);
- the relative path of a sensor-model file (ending in ``.yaml``/``.yml``, see
  :mod:`strapcal.sensors`), looked up in the session folder first, then in the project folder
  (``strapcal import --sensor-model FILE`` copies the file into the session folder as
  ``sensor_model.yaml``, so an imported dataset is self-contained); no ``..`` and no absolute
  paths;
- ``none`` (:data:`NO_SENSOR_MODEL`): no nominal model; the conversion is exact from an SI unit,
  else derived from the data (what ``strapcal import`` records for counts with no model given);
- any other name: a free label of a sensor with no nominal model (as ``none``).

A file model's units must equal the declared ``raw_units``; that is checked where the file is
read (:func:`strapcal.ingest.session.load_session`).
"""

from __future__ import annotations

import datetime as _dt
import difflib
import hashlib
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from strapcal.errors import ConfigError
from strapcal.sensors import ACC_UNITS, GYR_UNITS, SENSOR_MODELS, SensorModel, is_model_file
from strapcal.yamlsafe import load_document

__all__ = [
    "ACC_UNITS",
    "DATE_SOURCES",
    "DATE_UNKNOWN",
    "GYR_UNITS",
    "ID_PATTERN",
    "NO_PROTOCOL",
    "NO_SENSOR_MODEL",
    "SESSION_FILE",
    "SESSION_SCHEMA_VERSION",
    "SAMPLES_FILE",
    "SessionMeta",
    "TEMP_UNITS",
    "check_dataset_link",
    "check_model_path",
    "check_raw_units",
    "missing_session_file",
    "dump_session_yaml",
    "parse_session_yaml",
    "scan_datasets",
    "sha256_bytes",
    "sha256_file",
    "source_hash",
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
    device_id: int | None = None
    sensor_temperature_c: float | None = None
    date_source: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """The session.yaml document (keys in a fixed order; the optional ``date_source``,
        ``device_id`` and ``sensor_temperature_c`` only when set)."""
        doc: dict[str, Any] = {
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
        for key in ("date_source", "device_id", "sensor_temperature_c"):
            if getattr(self, key) is not None:
                doc[key] = getattr(self, key)
        return doc


SESSION_FILE = "session.yaml"
SAMPLES_FILE = "samples.parquet"

#: ``date`` of a recording whose date nothing tells (a log without GPS time, no --date).
DATE_UNKNOWN = "unknown"
#: ``date_source`` values: the recording's own clock, the file's modification time, the command
#: line, or nothing.
DATE_SOURCES = ("recording", "file_mtime", "given", "unknown")

#: ``protocol`` value of a recording that follows no calibration protocol (e.g. a flight log).
NO_PROTOCOL = "none"

#: ``sensor_model`` value of a session that declares no sensor model (conversion from the data).
NO_SENSOR_MODEL = "none"

# ACC_UNITS, GYR_UNITS: the accepted raw units per channel group (defined with the sensor models)
TEMP_UNITS = ("degC",)
_UNITS_BY_GROUP = {"acc": ACC_UNITS, "gyr": GYR_UNITS, "temp": TEMP_UNITS}

_REQUIRED = ("unit", "session", "date", "sensor_model", "raw_units", "sample_rate_hz", "protocol")
_OPTIONAL = (
    "schema",
    "temperature_setpoint_c",
    "operator",
    "notes",
    "content_hashes",
    "date_source",
    "device_id",
    "sensor_temperature_c",
)
_KEYS = _REQUIRED + _OPTIONAL
_HEX64 = re.compile(r"^[0-9a-f]{64}$")


def _suggest(value: str, choices: Iterable[str]) -> str:
    close = difflib.get_close_matches(value, list(choices), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _type_error(source: str, key: str, want: str, value: object) -> ConfigError:
    return ConfigError(
        f"{source}: field {key!r} must be {want}, got {type(value).__name__} {value!r}"
    )


def _opt_str(doc: Mapping[str, Any], key: str, source: str) -> str | None:
    value = doc.get(key)
    if value is None:
        return None
    if not isinstance(value, str):
        raise _type_error(source, key, "a string", value)
    return value


def _opt_float(doc: Mapping[str, Any], key: str, source: str) -> float | None:
    value = doc.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _type_error(source, key, "a number", value)
    return float(value)


def check_raw_units(
    raw_units: Mapping[str, str],
    *,
    sensor_model: str,
    source: str,
    model: SensorModel | None = None,
) -> dict[str, str]:
    """Validate a raw-unit declaration against the accepted units and the sensor model.

    Parameters
    ----------
    raw_units
        ``{"acc": ..., "gyr": ..., "temp": ...}`` (``temp`` optional, defaults to ``degC``).
    sensor_model
        The session's sensor model; for a shipped model the units must be the model's own.
    source
        What is being checked, for the message (file name or command option).
    model
        The resolved model of a sensor-model file; its units must be the declared ones too.

    Returns
    -------
    dict
        The units with ``temp`` filled in.
    """
    out = dict(raw_units)
    for group in out:
        if group not in _UNITS_BY_GROUP:
            raise ConfigError(
                f"{source}: unknown raw_units group {group!r}{_suggest(group, _UNITS_BY_GROUP)}; "
                "use acc, gyr, temp"
            )
    out.setdefault("temp", "degC")
    for group, allowed in _UNITS_BY_GROUP.items():
        if group not in out:
            raise ConfigError(
                f"{source}: raw_units.{group} is missing; declare one of {', '.join(allowed)}"
            )
        unit = out[group]
        if not isinstance(unit, str) or unit not in allowed:
            hint = _suggest(str(unit), allowed)
            raise ConfigError(
                f"{source}: raw_units.{group} {unit!r} is not a known unit{hint}; "
                f"use one of {', '.join(allowed)}"
            )
    model = model or SENSOR_MODELS.get(sensor_model)
    if model is not None:
        for group, conv in (("acc", model.acc), ("gyr", model.gyr)):
            if out[group] != conv.raw_unit:
                raise ConfigError(
                    f"{source}: raw_units.{group} {out[group]!r} does not match sensor model "
                    f"{sensor_model!r}, which gives {conv.raw_unit!r}; fix raw_units or the "
                    "sensor_model"
                )
    return dict(sorted(out.items()))


def check_model_path(spec: str, *, source: str) -> None:
    """Refuse a sensor-model file path that would leave the project: absolute, or with ``..``."""
    if not is_model_file(spec):
        return
    parts = spec.replace("\\", "/").split("/")
    if spec.startswith(("/", "\\")) or ":" in parts[0] or ".." in parts:
        raise ConfigError(
            f"{source}: sensor-model file {spec!r} must be a relative path inside the session "
            "or project folder (no '..', not absolute); copy the file there"
        )


def parse_session_yaml(
    text: str | bytes,
    *,
    source: str,
    expect_unit: str | None = None,
    expect_session: str | None = None,
) -> SessionMeta:
    """Parse and validate a session.yaml document.

    Parameters
    ----------
    text
        The document (str or UTF-8 bytes).
    source
        The file it came from, named in every error message.
    expect_unit, expect_session
        The folder names the document was found under; ``unit``/``session`` must equal them.

    Returns
    -------
    SessionMeta

    Raises
    ------
    ConfigError
        One line naming the file and field: unknown key (with a did-you-mean), missing field,
        wrong type, unit/session id that is not a single path component, unknown raw unit.

    Examples
    --------
    >>> meta = parse_session_yaml(
    ...     "unit: imu-1\\nsession: s1\\ndate: '2026-01-02'\\nsensor_model: si\\n"
    ...     "raw_units: {acc: m/s^2, gyr: deg/s}\\nsample_rate_hz: 100\\nprotocol: none\\n",
    ...     source="session.yaml")
    >>> meta.sample_rate_hz, meta.raw_units["temp"]
    (100.0, 'degC')
    """
    doc = load_document(text, source=str(source))
    if not isinstance(doc, dict):
        raise ConfigError(
            f"{source}: expected a mapping of session fields, got {type(doc).__name__}"
        )
    for key in doc:
        if key not in _KEYS:
            raise ConfigError(
                f"{source}: unknown field {key!r}{_suggest(str(key), _KEYS)}; "
                f"allowed: {', '.join(_KEYS)}"
            )
    for key in _REQUIRED:
        if doc.get(key) is None:
            raise ConfigError(f"{source}: missing field {key!r}")
    schema = doc.get("schema", SESSION_SCHEMA_VERSION)
    if schema != SESSION_SCHEMA_VERSION:
        raise ConfigError(
            f"{source}: field 'schema' is {schema!r}; this strapcal reads schema "
            f"{SESSION_SCHEMA_VERSION}"
        )
    ids: dict[str, str] = {}
    for key, expected in (("unit", expect_unit), ("session", expect_session)):
        value = doc[key]
        if not isinstance(value, str | int) or isinstance(value, bool):
            raise _type_error(source, key, "a string", value)
        value = str(value)
        try:
            validate_id(value, what=f"{key} id")
        except ValueError as exc:
            raise ConfigError(f"{source}: field {key!r}: {exc}") from None
        if expected is not None and value != expected:
            raise ConfigError(
                f"{source}: field {key!r} is {value!r} but the folder is {expected!r}; "
                "make them equal"
            )
        ids[key] = value
    date = doc["date"]
    if isinstance(date, _dt.date | _dt.datetime):
        date = date.isoformat()
    if not isinstance(date, str):
        raise _type_error(source, "date", "an ISO 8601 date string", date)
    if date != DATE_UNKNOWN:
        try:
            _dt.datetime.fromisoformat(date)
        except ValueError:
            raise ConfigError(
                f"{source}: field 'date' {date!r} is not an ISO 8601 date (e.g. 2026-12-12) "
                f"or {DATE_UNKNOWN!r}"
            ) from None
    date_source = _opt_str(doc, "date_source", source)
    if date_source is not None and date_source not in DATE_SOURCES:
        raise ConfigError(
            f"{source}: field 'date_source' {date_source!r} is not known"
            f"{_suggest(date_source, DATE_SOURCES)}; use one of {', '.join(DATE_SOURCES)}"
        )
    device_id = doc.get("device_id")
    if device_id is not None and (
        isinstance(device_id, bool) or not isinstance(device_id, int) or device_id < 0
    ):
        raise _type_error(source, "device_id", "a non-negative integer", device_id)
    sensor_model = doc["sensor_model"]
    if not isinstance(sensor_model, str) or not sensor_model:
        raise _type_error(source, "sensor_model", "a non-empty string", sensor_model)
    check_model_path(sensor_model, source=f"{source}: field 'sensor_model'")
    raw_units = doc["raw_units"]
    if not isinstance(raw_units, dict):
        raise _type_error(source, "raw_units", "a mapping like {acc: g, gyr: deg/s}", raw_units)
    units = check_raw_units(raw_units, sensor_model=sensor_model, source=source)
    rate = _opt_float(doc, "sample_rate_hz", source)
    if rate is None or not rate > 0 or rate == float("inf"):
        raise ConfigError(
            f"{source}: field 'sample_rate_hz' must be a positive number, got {rate!r}"
        )
    protocol = doc["protocol"]
    if not isinstance(protocol, str) or not protocol:
        raise _type_error(source, "protocol", "a protocol name", protocol)
    hashes = doc.get("content_hashes") or {}
    if not isinstance(hashes, dict):
        raise _type_error(source, "content_hashes", "a mapping of file name to sha256", hashes)
    for name, digest in hashes.items():
        if not isinstance(digest, str) or not _HEX64.match(digest):
            raise ConfigError(
                f"{source}: content_hashes[{name!r}] is not a sha256 hex digest: {digest!r}"
            )
    return SessionMeta(
        unit=ids["unit"],
        session=ids["session"],
        date=date,
        sensor_model=sensor_model,
        raw_units=units,
        sample_rate_hz=rate,
        protocol=protocol,
        temperature_setpoint_c=_opt_float(doc, "temperature_setpoint_c", source),
        operator=_opt_str(doc, "operator", source),
        notes=_opt_str(doc, "notes", source),
        content_hashes={str(k): v for k, v in sorted(hashes.items())},
        device_id=device_id,
        sensor_temperature_c=_opt_float(doc, "sensor_temperature_c", source),
        date_source=date_source,
    )


def dump_session_yaml(meta: SessionMeta) -> str:
    """The session.yaml text of ``meta`` (fixed key order, block style)."""
    return yaml.safe_dump(meta.to_dict(), sort_keys=False, default_flow_style=False)


def check_dataset_link(path: str | Path, *, project: str | Path) -> None:
    """Refuse a folder under ``datasets/`` that is a symlink leading outside ``project``.

    The cache tracks a project's inputs by their path inside the project; data reached through a
    link to elsewhere could change or vanish with nothing in the project saying so.

    Raises
    ------
    ConfigError
        Naming the link, where it leads and what to do.
    """
    path = Path(path)
    if not path.is_symlink():
        return
    target = path.resolve()
    home = Path(project).resolve()
    if not target.is_relative_to(home):
        raise ConfigError(
            f"{path}: symlink to {target}, outside the project {home}; move or copy the data "
            "into the project (or link to a folder inside it)"
        )


def missing_session_file(session_dir: str | Path) -> ConfigError:
    """The error for a session folder that holds no session.yaml."""
    return ConfigError(
        f"{session_dir}: session folder without {SESSION_FILE}; import the recording with "
        "`strapcal import`, or rename the folder to start with '.' to keep it out of the project"
    )


def scan_datasets(
    root: str | Path, *, project: str | Path | None = None
) -> list[tuple[str, str, Path]]:
    """The sessions under a ``datasets/`` folder, sorted by unit then session.

    Parameters
    ----------
    root
        The ``datasets/`` folder of a project (a missing folder has no sessions).
    project
        The project folder (default: the parent of ``root``); unit and session folders must
        not be symlinks leading outside it.

    Returns
    -------
    list of (unit, session, path)
        One entry per ``<unit>/<session>/`` folder. Folders whose names start with ``.`` are
        skipped.

    Raises
    ------
    ConfigError
        A unit or session folder name is not a valid id, a session folder holds no
        session.yaml, or a folder is a symlink leading outside the project.
    """
    root = Path(root)
    home = Path(project) if project is not None else root.parent
    out: list[tuple[str, str, Path]] = []
    if not root.is_dir():
        return out
    for unit_dir in sorted(root.iterdir()):
        if unit_dir.name.startswith(".") or not unit_dir.is_dir():
            continue
        check_dataset_link(unit_dir, project=home)
        for session_dir in sorted(unit_dir.iterdir()):
            if session_dir.name.startswith(".") or not session_dir.is_dir():
                continue
            check_dataset_link(session_dir, project=home)
            for name, what in ((unit_dir.name, "unit id"), (session_dir.name, "session id")):
                try:
                    validate_id(name, what=what)
                except ValueError as exc:
                    raise ConfigError(f"{session_dir}: {exc}; rename the folder") from None
            if not (session_dir / SESSION_FILE).is_file():
                raise missing_session_file(session_dir)
            out.append((unit_dir.name, session_dir.name, session_dir))
    return out


def sha256_bytes(data: bytes) -> str:
    """Hex sha256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | Path, *, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's content, read in chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


def source_hash(files: Mapping[str, bytes]) -> str:
    """sha256 over the sorted ``(name, sha256(content))`` pairs of a session's files.

    Independent of the order the files are given in; a renamed file changes the hash.
    """
    h = hashlib.sha256(b"strapcal-source-hash-v1\n")
    for name in sorted(files):
        h.update(f"{name}\0{sha256_bytes(files[name])}\n".encode())
    return h.hexdigest()
