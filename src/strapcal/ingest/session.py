"""A session folder's files (bytes) to checked samples and a SESSIONS row; no file I/O.

This is what the ``ingest.datasets`` stage computes per session, and what ``strapcal import``
validates before it writes anything.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from typing import Any

import polars as pl

from strapcal.datasets import (
    DATE_UNKNOWN,
    NO_PROTOCOL,
    SAMPLES_FILE,
    SESSION_FILE,
    SessionMeta,
    check_raw_units,
    parse_session_yaml,
    sha256_bytes,
    source_hash,
)
from strapcal.errors import ConfigError, InputError
from strapcal.ingest import checks
from strapcal.ingest.readers import SAMPLE_COLUMNS
from strapcal.schemas import ACC, GYR
from strapcal.sensors import (
    SENSOR_MODELS,
    SensorModel,
    dump_sensor_model,
    is_model_file,
    parse_sensor_model,
)

__all__ = [
    "PROTOCOL_FILE",
    "SENSOR_MODEL_FILE",
    "load_session",
    "read_samples_parquet",
    "resolve_protocol_yaml",
    "resolve_session_sensor_model",
    "session_row",
]

PROTOCOL_FILE = "protocol.yaml"
#: Name of the sensor-model file ``strapcal import --sensor-model FILE`` copies into a session.
SENSOR_MODEL_FILE = "sensor_model.yaml"


def resolve_session_sensor_model(
    spec: str,
    *,
    session_files: Mapping[str, bytes],
    project_files: Mapping[str, bytes] | None = None,
    source: str,
) -> SensorModel | None:
    """The sensor model a session's ``sensor_model`` field names, or ``None`` for none.

    A shipped name gives the shipped model; a ``.yaml``/``.yml`` path is looked up in the
    session's files (``session_files``, names relative to the session folder), then in
    ``project_files`` (paths relative to the project folder); ``none`` and free labels give
    ``None``.

    Raises
    ------
    ConfigError
        The file is in neither place, or is not a valid sensor-model document.
    """
    if not is_model_file(spec):
        return SENSOR_MODELS.get(spec)
    if spec in session_files:
        return parse_sensor_model(session_files[spec], source=f"{source}/{spec}")
    project = project_files or {}
    if spec in project:
        return parse_sensor_model(project[spec], source=spec)
    raise ConfigError(
        f"{source}/{SESSION_FILE}: field 'sensor_model': sensor-model file {spec!r} is neither "
        f"in the session folder nor in the project files read here; copy it into {source}/ "
        "(or re-import with --sensor-model FILE, which does)"
    )


def resolve_protocol_yaml(
    name: str,
    *,
    session_protocol: bytes | None = None,
    project_protocols: Mapping[str, bytes] | None = None,
    source: str,
) -> str | None:
    """The YAML text of a session's protocol, validated.

    Looked up in order: the session's own ``protocol.yaml`` (``session_protocol``), the project's
    ``protocols/<name>.yaml`` (``project_protocols`` maps ``name`` to bytes), the shipped protocol
    ``name`` (as :func:`strapcal.protocols.dump` writes it). ``"none"`` gives ``None``.

    Raises
    ------
    ConfigError
        Unknown protocol, an invalid protocol document, or a session protocol.yaml whose ``name``
        differs from the session's ``protocol`` field.
    """
    from strapcal import protocols

    if session_protocol is not None:
        text = _text(session_protocol, source=f"{source}/{PROTOCOL_FILE}")
        proto = protocols.parse(text, source=f"{source}/{PROTOCOL_FILE}")
        if name not in (proto.name, PROTOCOL_FILE):
            raise ConfigError(
                f"{source}/{SESSION_FILE}: field 'protocol' is {name!r} but the session's "
                f"{PROTOCOL_FILE} is named {proto.name!r}; make them equal"
            )
        return text
    if name == NO_PROTOCOL:
        return None
    project = project_protocols or {}
    if name in project:
        where = f"protocols/{name}.yaml"
        text = _text(project[name], source=where)
        proto = protocols.parse(text, source=where)
        if proto.name != name:
            raise ConfigError(f"{where}: name {proto.name!r} does not match the file name")
        return text
    try:
        return protocols.dump(protocols.get(name))
    except ConfigError as exc:
        extra = f"; project protocols: {', '.join(sorted(project))}" if project else ""
        raise ConfigError(f"{source}/{SESSION_FILE}: field 'protocol': {exc}{extra}") from None


def _text(data: bytes, *, source: str) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{source}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None


def read_samples_parquet(data: bytes, *, source: str) -> pl.DataFrame:
    """A samples.parquet document to the SAMPLE_COLUMNS frame (extra columns are dropped).

    ``temp_c`` and ``step`` are optional (null when absent); the other columns are required.
    """
    try:
        frame = pl.read_parquet(io.BytesIO(data))
    except Exception as exc:  # polars/pyarrow raise many kinds on truncated files
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise InputError(
            f"{source}: not a readable Parquet file (truncated or corrupt?): {first}"
        ) from None
    checks.check_columns(frame.columns, required=("t", *ACC, *GYR), source=source, allow_extra=True)
    present = [c for c in ("t", *ACC, *GYR, "temp_c") if c in frame.columns]
    checks.check_numeric(frame.schema, columns={c: c for c in present}, source=source)
    try:
        return frame.select(
            [
                pl.col(c).cast(dtype) if c in frame.columns else pl.lit(None, dtype).alias(c)
                for c, dtype in SAMPLE_COLUMNS.items()
            ]
        )
    except pl.exceptions.PolarsError as exc:
        raise InputError(f"{source}: a column has the wrong type ({exc})") from None


def session_row(
    meta: SessionMeta,
    *,
    protocol_yaml: str | None,
    files: Mapping[str, bytes],
    sensor_model: SensorModel | None = None,
) -> dict[str, Any]:
    """The SESSIONS row of a session (``source_hash`` over all of its files).

    ``sensor_model`` is the session's resolved model; when not given it is resolved from
    ``meta.sensor_model`` and the session's own ``files``
    (:func:`resolve_session_sensor_model`). The row's ``sensor_model`` is the model's name
    (``meta.sensor_model`` when there is no model) and ``sensor_model_yaml`` its document;
    ``date`` is null for an unknown date (so a date filter or sort never takes it for a day).
    """
    if sensor_model is None:
        sensor_model = resolve_session_sensor_model(
            meta.sensor_model, session_files=files, source=f"datasets/{meta.unit}/{meta.session}"
        )
    return {
        "unit": meta.unit,
        "session": meta.session,
        "date": None if meta.date == DATE_UNKNOWN else meta.date,
        "sensor_model": sensor_model.name if sensor_model is not None else meta.sensor_model,
        "sensor_model_yaml": dump_sensor_model(sensor_model) if sensor_model is not None else None,
        "acc_raw_unit": meta.raw_units["acc"],
        "gyr_raw_unit": meta.raw_units["gyr"],
        "sample_rate_hz": meta.sample_rate_hz,
        "protocol": meta.protocol,
        "protocol_yaml": protocol_yaml,
        "temperature_setpoint_c": meta.temperature_setpoint_c,
        "operator": meta.operator,
        "notes": meta.notes,
        "source_hash": source_hash(files),
        "device_id": meta.device_id,
    }


def load_session(
    files: Mapping[str, bytes],
    *,
    unit: str,
    session: str,
    project_protocols: Mapping[str, bytes] | None = None,
    project_files: Mapping[str, bytes] | None = None,
    check_rate: bool = True,
) -> tuple[pl.DataFrame, dict[str, Any]]:
    """Check one session's files and return its samples and SESSIONS row.

    Parameters
    ----------
    files
        File name (within the session folder) to bytes; needs session.yaml and samples.parquet.
    unit, session
        The folder names; session.yaml must agree.
    project_protocols
        Protocol name to the bytes of the project's ``protocols/<name>.yaml``.
    project_files
        Project-relative path to bytes, where a ``sensor_model`` file path that is not in the
        session folder is looked up.
    check_rate
        Refuse a declared ``sample_rate_hz`` the timestamps contradict by more than 1 %.

    Returns
    -------
    samples, row
        Samples with ``unit``/``session`` columns first (the SAMPLES contract), and the SESSIONS row.
    """
    where = f"datasets/{unit}/{session}"
    for name in (SESSION_FILE, SAMPLES_FILE):
        if name not in files:
            raise InputError(
                f"{where}: missing {name} (have {', '.join(sorted(files)) or 'nothing'})"
            )
    meta = parse_session_yaml(
        files[SESSION_FILE],
        source=f"{where}/{SESSION_FILE}",
        expect_unit=unit,
        expect_session=session,
    )
    for name, digest in meta.content_hashes.items():
        if name not in files:
            raise InputError(
                f"{where}/{SESSION_FILE}: content_hashes names {name!r}, which is missing"
            )
        actual = sha256_bytes(files[name])
        if actual != digest:
            raise InputError(
                f"{where}/{name}: content changed since it was recorded (sha256 {actual[:12]}... "
                f"!= {digest[:12]}... in session.yaml); re-import the session or fix content_hashes"
            )
    model = resolve_session_sensor_model(
        meta.sensor_model, session_files=files, project_files=project_files, source=where
    )
    if model is not None:
        check_raw_units(
            meta.raw_units,
            sensor_model=meta.sensor_model,
            source=f"{where}/{SESSION_FILE}",
            model=model,
        )
    source = f"{where}/{SAMPLES_FILE}"
    frame = read_samples_parquet(files[SAMPLES_FILE], source=source)
    t = frame["t"].to_numpy()
    checks.check_time(t, source=source)
    checks.check_finite(frame, columns=(*ACC, *GYR), source=source)
    if check_rate:
        checks.check_rate(t, declared_hz=meta.sample_rate_hz, source=source)
    protocol_yaml = resolve_protocol_yaml(
        meta.protocol,
        session_protocol=files.get(PROTOCOL_FILE),
        project_protocols=project_protocols,
        source=where,
    )
    samples = frame.select(
        pl.lit(unit, pl.String).alias("unit"), pl.lit(session, pl.String).alias("session"), pl.all()
    )
    row = session_row(meta, protocol_yaml=protocol_yaml, files=files, sensor_model=model)
    return samples, row
