"""Guided, loss-free recording sessions over a serial port (the I/O side of ``strapcal record``).

Layout while recording (``datasets/<unit>/<session>/``)::

    .recording/state.json                  settings and accepted takes (atomic rewrite)
    .recording/chunk-<step>-<take>-<k>.parquet   raw frames, written + fsynced every <= 1 s

On completion the accepted takes are consolidated into ``samples.parquet`` and ``session.yaml``
(:class:`~strapcal.datasets.SessionMeta`), then ``.recording/`` is removed. A crash, Ctrl-C,
unplug or full disk leaves the chunks and the state on disk (at most the last second of a take
is lost) and ``--resume`` continues from the first step without an accepted take.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import yaml

from strapcal.datasets import SessionMeta
from strapcal.errors import InputError, StrapcalError
from strapcal.protocols.model import Protocol, Step
from strapcal.sensors import get_sensor_model
from strapcal.serial.decoder import Frames, make_decoder
from strapcal.serial.quality import StaticCriteria, assess_take, static_since
from strapcal.serial.wire import CHANNELS

__all__ = ["ChunkWriter", "RecordResult", "Recorder", "RecorderUI", "open_port"]

STATE_VERSION = 1
_FLUSH_S = 1.0


def _fsync_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    with contextlib.suppress(OSError):
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


class ChunkWriter:
    """Writes numbered Parquet chunks of raw frames, each atomically and fsynced (the seam
    where a full disk shows up as ``OSError(ENOSPC)``)."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.written: list[Path] = []

    def write(self, *, name: str, frame: pl.DataFrame) -> Path:
        import io

        buf = io.BytesIO()
        frame.write_parquet(buf, compression="zstd", statistics=False)
        path = self.directory / name
        _fsync_write(path, buf.getvalue())
        self.written.append(path)
        return path


def open_port(port: str, *, baud: int) -> Any:
    """Open ``port`` exclusively with pyserial; failures are one-line :class:`InputError`."""
    import serial

    if not Path(port).exists():
        raise InputError(f"serial port {port} not found; check the cable and the device name")
    try:
        return serial.Serial(port, baudrate=baud, timeout=0.05, exclusive=True)
    except serial.SerialException as exc:
        text = str(exc)
        code = getattr(exc, "errno", None)
        if code == errno.EACCES or "Permission denied" in text:
            raise InputError(
                f"permission denied opening {port}; add your user to the 'dialout' group "
                "or fix the device permissions"
            ) from None
        if "exclusively lock" in text or code in (errno.EBUSY, errno.EAGAIN):
            raise InputError(
                f"serial port {port} is busy (opened by another program); close it and retry"
            ) from None
        if code == errno.ENOENT:
            raise InputError(f"serial port {port} not found; check the device name") from None
        raise InputError(f"cannot open serial port {port}: {text}") from None
    except ValueError as exc:
        raise InputError(f"cannot open serial port {port} at {baud} baud: {exc}") from None


class RecorderUI:
    """Operator interaction; the default is non-interactive (``--auto``)."""

    def prompt(self, index: int, total: int, step: Step, attempt: int) -> None:
        """Show the step's instruction."""

    def wait_ready(self) -> None:
        """Block until the operator confirms the pose (interactive only)."""

    def progress(self, fraction: float, text: str) -> None:
        """Update the recording progress of the current take."""

    def done_take(self, ok: bool, reason: str) -> None:
        """A take ended."""

    def ask_repeat(self, reason: str) -> bool:
        """Whether to repeat a bad take (interactive only)."""
        return True


@dataclass
class RecordResult:
    """Outcome of a recording run."""

    directory: Path
    completed: bool
    steps_done: int
    stats: dict[str, int] = field(default_factory=dict)
    takes_rejected: int = 0


class Recorder:
    """One guided session: ``run()`` records every step of ``protocol`` not yet accepted.

    Parameters
    ----------
    port
        An open pyserial port (see :func:`open_port`).
    directory
        ``datasets/<unit>/<session>``.
    protocol, unit, session, sensor_model, mode
        What is recorded and how frames are encoded on the line.
    auto
        Advance the device with ``STEP i`` commands and never wait for the operator; bad takes
        are repeated automatically up to ``max_repeats`` times.
    resume
        Continue an interrupted recording in ``directory``.
    """

    def __init__(
        self,
        *,
        port: Any,
        port_name: str,
        directory: Path,
        protocol: Protocol,
        protocol_yaml: str | None,
        unit: str,
        session: str,
        sensor_model: str,
        mode: str = "binary",
        auto: bool = False,
        resume: bool = False,
        criteria: StaticCriteria | None = None,
        max_repeats: int = 3,
        settle_s: float = 0.3,
        wait_timeout_s: float = 20.0,
        garbage_limit_bytes: int = 4096,
        operator: str | None = None,
        ui: RecorderUI | None = None,
        writer_factory: Callable[[Path], ChunkWriter] = ChunkWriter,
        clock: Callable[[], float] = time.time,
    ) -> None:
        get_sensor_model(sensor_model)
        self.port = port
        self.port_name = port_name
        self.directory = directory
        self.protocol = protocol
        self.protocol_yaml = protocol_yaml
        self.unit = unit
        self.session = session
        self.sensor_model = sensor_model
        self.mode = mode
        self.auto = auto
        self.criteria = criteria or StaticCriteria()
        self.max_repeats = max_repeats
        self.settle_s = settle_s
        self.wait_timeout_s = wait_timeout_s
        self.garbage_limit = garbage_limit_bytes
        self.operator = operator
        self.ui = ui or RecorderUI()
        self.clock = clock
        self.work = directory / ".recording"
        self._created: list[Path] = []
        self._check_layout(resume=resume)
        self.writer = writer_factory(self.work)
        self.decoder = make_decoder(mode)
        self._buffer: list[Frames] = []
        self._host_ref: tuple[float, int] | None = None
        self.rate_hz: float | None = None
        self._t_hist: list[int] = []

    # -- session state ----------------------------------------------------------------------
    def _check_layout(self, *, resume: bool) -> None:
        d = self.directory
        if (d / "session.yaml").exists() or (d / "samples.parquet").exists():
            raise InputError(f"session {d} already exists; choose another --session or delete it")
        if self.work.exists() and not resume:
            raise InputError(
                f"an interrupted recording exists in {self.work}; continue it with --resume "
                "or delete that folder"
            )
        if resume and not (self.work / "state.json").exists():
            raise InputError(f"nothing to resume: {self.work / 'state.json'} does not exist")
        if resume:
            state = self._load_state()
            if state.get("protocol") != self.protocol.name:
                raise InputError(
                    f"--resume: {self.work / 'state.json'} was recorded with protocol "
                    f"{state.get('protocol')!r}, not {self.protocol.name!r}"
                )
            self.state = state
        else:
            self._created = [p for p in (self.work, *self.work.parents) if not p.exists()]
            self.work.mkdir(parents=True, exist_ok=False)
            self.state = {
                "version": STATE_VERSION,
                "protocol": self.protocol.name,
                "unit": self.unit,
                "session": self.session,
                "sensor_model": self.sensor_model,
                "mode": self.mode,
                "started": _dt.datetime.fromtimestamp(self.clock(), _dt.UTC).isoformat(
                    timespec="seconds"
                ),
                "accepted": {},
                "rejected": 0,
                "connections": 0,
                "stats": {},
            }
        self.state["connections"] = int(self.state.get("connections", 0)) + 1
        self._save_state()

    def _load_state(self) -> dict[str, Any]:
        try:
            return dict(json.loads((self.work / "state.json").read_text()))
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read {self.work / 'state.json'}: {exc}") from None

    def _save_state(self) -> None:
        self.work.mkdir(parents=True, exist_ok=True)
        _fsync_write(self.work / "state.json", json.dumps(self.state, indent=1).encode())

    # -- reading the line -------------------------------------------------------------------
    def _pump(self) -> Frames:
        """Read what the port has, decode it; detect disconnects and a wrong baud."""
        import serial

        try:
            data = self.port.read(max(1, self.port.in_waiting))
        except (serial.SerialException, OSError) as exc:
            raise _Disconnected(str(exc)) from None
        frames = self.decoder.feed(data)
        st = self.decoder.stats
        if st.frames == 0 and st.bytes_in >= self.garbage_limit:
            raise InputError(
                f"no valid {self.mode} frame in the first {st.bytes_in} bytes from "
                f"{self.port_name}; check the baud rate (--baud) and the frame mode (--mode)"
            )
        if len(frames) and self._host_ref is None:
            self._host_ref = (self.clock(), int(frames.t_us[0]))
        if len(frames) and self.rate_hz is None:
            # The device rate from its own timestamps, gathered across reads: a fast host loop
            # reads a frame or two at a time, so one read alone cannot tell it.
            self._t_hist.extend(int(t) for t in frames.t_us)
            if len(self._t_hist) >= 16:
                dt = np.mod(np.diff(np.asarray(self._t_hist, dtype=np.int64)), 1 << 32)  # wraps
                step = float(np.median(dt))
                if step > 0:
                    self.rate_hz = 1e6 / step
        return frames

    def _send(self, text: str) -> None:
        import serial

        try:
            self.port.write(text.encode("ascii"))
            self.port.flush()
        except (serial.SerialException, OSError) as exc:
            raise _Disconnected(str(exc)) from None

    def _collect_until(self, predicate: Callable[[Frames], bool], *, timeout_s: float) -> Frames:
        """Read frames until ``predicate(all so far)`` holds or ``timeout_s`` passes."""
        parts: list[Frames] = []
        start = time.monotonic()
        last_data = start
        while True:
            f = self._pump()
            if len(f):
                parts.append(f)
                last_data = time.monotonic()
                allf = Frames.concat(parts)
                parts = [allf]
                if predicate(allf):
                    return allf
            now = time.monotonic()
            if now - last_data > 5.0:
                raise InputError(
                    f"no data from {self.port_name} for 5 s; is the device streaming "
                    "(check power, cable, --baud and --mode)?"
                )
            if now - start > timeout_s:
                return Frames.concat(parts)

    # -- one step ---------------------------------------------------------------------------
    def _record_take(self, i: int, take: int) -> tuple[bool, str, int]:
        step = self.protocol.steps[i]
        self._send(f"STEP {i}\n")
        # settle: skip what the line still holds from before the command
        first = self._collect_until(lambda f: len(f) > 0, timeout_s=self.wait_timeout_s)
        if not len(first):
            return False, "no data", 0
        t_settle = int(first.t_us[0]) + int(self.settle_s * 1e6)
        self._collect_until(lambda f: int(f.t_us[-1]) >= t_settle, timeout_s=self.wait_timeout_s)
        rate = self.rate_hz or 100.0
        if step.kind in ("static", "rate"):

            def still(f: Frames) -> bool:
                return (
                    static_since(
                        f.values,
                        step=step,
                        sensor_model=self.sensor_model,
                        rate_hz=rate,
                        criteria=self.criteria,
                    )
                    is not None
                )

            got = self._collect_until(still, timeout_s=self.wait_timeout_s)
            ok_wait = len(got) > 0 and still(got)
            if not ok_wait:
                return (
                    False,
                    (
                        f"the unit was not still in the commanded pose within "
                        f"{self.wait_timeout_s:g} s"
                    ),
                    0,
                )
        # record the step's duration, flushing a chunk at least every second
        lost0 = self.decoder.stats.frames_lost
        need_us = int(step.duration_s * 1e6)
        t_begin: int | None = None
        chunk: list[Frames] = []
        all_vals: list[Frames] = []
        k = 0
        last_flush = time.monotonic()
        done = False
        start = time.monotonic()
        while not done:
            try:
                f = self._pump()
            except (_Disconnected, KeyboardInterrupt):
                if chunk:  # keep the frames read so far: nothing received is lost
                    self._flush(Frames.concat(chunk), i, take, k)
                raise
            if len(f):
                if t_begin is None:
                    t_begin = int(f.t_us[0])
                keep = f.t_us < t_begin + need_us
                if not bool(keep.all()):
                    done = True
                f = Frames(seq=f.seq[keep], t_us=f.t_us[keep], values=f.values[keep])
                chunk.append(f)
                all_vals.append(f)
                span = (int(f.t_us[-1]) - t_begin) if len(f) else 0
                self.ui.progress(min(1.0, span / max(need_us, 1)), step.label or step.kind)
            if chunk and (done or time.monotonic() - last_flush >= _FLUSH_S * 0.9):
                self._flush(Frames.concat(chunk), i, take, k)
                chunk, k, last_flush = [], k + 1, time.monotonic()
            if time.monotonic() - start > step.duration_s * 3 + self.wait_timeout_s:
                break
        lost = self.decoder.stats.frames_lost - lost0
        take_frames = Frames.concat(all_vals)
        verdict = assess_take(
            take_frames.values,
            step=step,
            sensor_model=self.sensor_model,
            rate_hz=rate,
            frames_lost=lost,
            criteria=self.criteria,
        )
        return verdict.ok, verdict.reason, k

    def _flush(self, frames: Frames, step: int, take: int, k: int) -> None:
        if not len(frames):
            return
        host_t0, dev_t0 = self._host_ref or (self.clock(), int(frames.t_us[0]))
        cols: dict[str, Any] = {
            "t_host": host_t0 + (frames.t_us - dev_t0) / 1e6,
            "t_us": frames.t_us,
            "seq": frames.seq.astype(np.int32),
        }
        for j, c in enumerate(CHANNELS):
            cols[c] = frames.values[:, j]
        name = f"chunk-{step:04d}-{take:02d}-{self.state['connections']:02d}-{k:05d}.parquet"
        try:
            self.writer.write(name=name, frame=pl.DataFrame(cols))
        except OSError as exc:
            reason = "disk full" if exc.errno == errno.ENOSPC else f"write failed ({exc})"
            raise StrapcalError(
                f"{reason} while writing {self.work / name}; recording stopped, the chunks "
                f"written so far are kept in {self.work}: free space and rerun with --resume"
            ) from None

    # -- the session ------------------------------------------------------------------------
    def run(self) -> RecordResult:
        """Record all remaining steps, then consolidate; see the module docstring."""
        accepted: dict[str, Any] = self.state["accepted"]
        n = len(self.protocol.steps)
        with contextlib.suppress(Exception):  # a port without buffer control is still usable
            self.port.reset_input_buffer()
        try:
            for i in range(n):
                if str(i) in accepted:
                    continue
                step = self.protocol.steps[i]
                attempt = 0
                while True:
                    attempt += 1
                    take = int(self.state.get("next_take", 0))
                    self.state["next_take"] = take + 1
                    self.ui.prompt(i, n, step, attempt)
                    if not self.auto:
                        self.ui.wait_ready()
                    ok, reason, nchunks = self._record_take(i, take)
                    self.ui.done_take(ok, reason)
                    if ok:
                        accepted[str(i)] = {
                            "take": take,
                            "connection": self.state["connections"],
                            "chunks": nchunks,
                        }
                        self._save_state()
                        break
                    self.state["rejected"] = int(self.state.get("rejected", 0)) + 1
                    self._save_state()
                    again = attempt <= self.max_repeats if self.auto else self.ui.ask_repeat(reason)
                    if not again:
                        raise InputError(
                            f"step {i} ({step.label or step.kind}) failed after {attempt} "
                            f"take(s): {reason}; the accepted steps are kept, rerun with --resume"
                        )
        except InputError:
            self._merge_stats()
            self._discard_if_empty()
            raise
        except _Disconnected as exc:
            self._merge_stats()
            raise InputError(
                f"device on {self.port_name} disconnected ({exc}); "
                f"{len(accepted)} of {n} steps are kept in {self.work}: reconnect and rerun "
                "with --resume"
            ) from None
        finally:
            self._merge_stats()
        self._consolidate()
        return RecordResult(
            directory=self.directory,
            completed=True,
            steps_done=n,
            stats=dict(self.state["stats"]),
            takes_rejected=int(self.state.get("rejected", 0)),
        )

    def _discard_if_empty(self) -> None:
        """A fresh recording that wrote no data leaves nothing behind."""
        if not self._created or self.writer.written:
            return
        shutil.rmtree(self.work, ignore_errors=True)
        for p in self._created[1:]:
            with contextlib.suppress(OSError):
                p.rmdir()

    def _merge_stats(self) -> None:
        if getattr(self, "_merged", False):
            return
        self._merged = True
        total = dict(self.state.get("stats", {}))
        for key, value in self.decoder.stats.as_dict().items():
            total[key] = int(total.get(key, 0)) + int(value)
        self.state["stats"] = total
        with contextlib.suppress(OSError):
            self._save_state()

    def _consolidate(self) -> None:
        accepted: dict[str, Any] = self.state["accepted"]
        parts: list[pl.DataFrame] = []
        t_end = None
        if self.rate_hz is None:
            raise InputError(
                f"{self.port_name}: too few frames to tell the device's sample rate from its "
                "timestamps; record again"
            )
        rate = self.rate_hz
        for i in range(len(self.protocol.steps)):
            info = accepted[str(i)]
            pattern = (
                f"chunk-{i:04d}-{int(info['take']):02d}-{int(info['connection']):02d}-*.parquet"
            )
            files = sorted(self.work.glob(pattern))
            if not files:
                raise InputError(f"step {i}: accepted take has no chunk files in {self.work}")
            df = pl.concat([pl.read_parquet(f) for f in files])
            t_dev = (df["t_us"].to_numpy() - int(df["t_us"][0])) / 1e6
            host0 = float(df["t_host"][0])
            if t_end is None:
                offset, t_host_first = 0.0, host0
            else:
                offset = max(host0 - t_host_first, t_end + 1.0 / rate)
            t = offset + t_dev
            t_end = float(t[-1])
            parts.append(
                pl.DataFrame(
                    {
                        "t": t,
                        **{c: df[c].cast(pl.Float64) for c in CHANNELS},
                        "step": pl.Series([i] * df.height, dtype=pl.Int32),
                    }
                )
            )
        samples = pl.concat(parts)
        import io

        buf = io.BytesIO()
        samples.write_parquet(buf, compression="zstd", statistics=True)
        data = buf.getvalue()
        hashes = {"samples.parquet": hashlib.sha256(data).hexdigest()}
        if self.protocol_yaml is not None:
            proto_bytes = self.protocol_yaml.encode()
            hashes["protocol.yaml"] = hashlib.sha256(proto_bytes).hexdigest()
        model = get_sensor_model(self.sensor_model)
        st = self.state["stats"]
        meta = SessionMeta(
            unit=self.unit,
            session=self.session,
            date=str(self.state["started"]),
            sensor_model=self.sensor_model,
            raw_units={"acc": model.acc.raw_unit, "gyr": model.gyr.raw_unit, "temp": "degC"},
            sample_rate_hz=float(round(rate, 6)),
            protocol=self.protocol.name,
            operator=self.operator,
            notes=(
                f"recorded by strapcal record over {self.port_name} ({self.mode}): "
                f"{st.get('frames', 0)} frames, {st.get('crc_errors', 0)} CRC errors, "
                f"{st.get('frames_lost', 0)} frames lost, "
                f"{self.state.get('rejected', 0)} takes repeated, "
                f"{self.state['connections']} connection(s)"
            ),
            content_hashes=hashes,
        )
        _fsync_write(self.directory / "samples.parquet", data)
        if self.protocol_yaml is not None:
            _fsync_write(self.directory / "protocol.yaml", self.protocol_yaml.encode())
        _fsync_write(
            self.directory / "session.yaml",
            yaml.safe_dump(meta.to_dict(), sort_keys=False).encode(),
        )
        shutil.rmtree(self.work, ignore_errors=True)


class _Disconnected(Exception):
    """The port vanished while reading or writing."""
