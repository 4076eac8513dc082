"""The device emulator: a fake unit on a real pseudo-terminal.

:class:`Emulator` opens a pty pair (``os.openpty``, raw mode), streams frames of a
:class:`~strapcal.serial.sources.SampleSource` on the master side at the configured sample rate,
follows the protocol steps, listens for host commands and injects faults. The slave name (the
device path, e.g. ``/dev/pts/7``) is what a recorder opens.

Host -> device commands (ASCII lines, case-insensitive, unknown lines ignored)::

    NEXT        advance to the next protocol step (stays on the last one)
    STEP <i>    (re)start step i (0-based) from its beginning
    PING        no-op (keeps a line alive)

Faults (per frame, independent): ``fault_bitflip`` is the probability that one random bit of the
frame is flipped, ``fault_drop`` the probability that one random byte of it is dropped.
``disconnect_after_s`` closes the master (the device vanishes) after that many seconds.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import threading
import time
import tty
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from strapcal.errors import ConfigError
from strapcal.serial.sources import SampleSource
from strapcal.serial.wire import encode_ascii, encode_binary, max_rate_hz

__all__ = ["Emulator", "EmulatorConfig", "EmulatorReport", "apply_faults"]

_BATCH_S = 0.01


@dataclass(frozen=True)
class EmulatorConfig:
    """Settings of an emulated unit (see module docstring)."""

    n_steps: int
    step_durations_s: tuple[float, ...]
    baud: int = 921600
    mode: Literal["binary", "ascii"] = "binary"
    auto: bool = False
    fault_bitflip: float = 0.0
    fault_drop: float = 0.0
    disconnect_after_s: float | None = None
    seed: int = 0

    def check_rate(self, rate_hz: float) -> None:
        """Raise :class:`ConfigError` if the baud cannot carry ``rate_hz``."""
        top = max_rate_hz(baud=self.baud, mode=self.mode)
        if rate_hz > top:
            raise ConfigError(
                f"--rate {rate_hz:g} Hz is more than {self.baud} baud can carry in {self.mode} "
                f"mode (at most {top:.0f} Hz); lower --rate or raise --baud"
            )
        for name, p in (("--fault-bitflip", self.fault_bitflip), ("--fault-drop", self.fault_drop)):
            if not 0.0 <= p <= 1.0:
                raise ConfigError(f"{name} {p!r} is not a probability; give a value in [0, 1]")


@dataclass
class EmulatorReport:
    """What an emulator run did."""

    frames_sent: int = 0
    bytes_sent: int = 0
    bytes_dropped_unread: int = 0
    frames_bitflipped: int = 0
    frames_byte_dropped: int = 0
    commands: list[str] = field(default_factory=list)
    disconnected: bool = False


def apply_faults(
    data: bytes,
    *,
    starts: NDArray[np.int64],
    lengths: NDArray[np.int64],
    p_flip: float,
    p_drop: float,
    rng: np.random.Generator,
) -> tuple[bytes, int, int]:
    """Flip one bit / drop one byte in each frame with probabilities ``p_flip`` / ``p_drop``.

    Returns the faulty bytes and the numbers of flipped and byte-dropped frames.
    """
    n = starts.shape[0]
    buf: NDArray[np.uint8] = np.frombuffer(data, dtype=np.uint8).copy()
    flip: NDArray[np.bool_] = np.asarray(rng.random(n)) < p_flip
    drop: NDArray[np.bool_] = np.asarray(rng.random(n)) < p_drop
    pos_f = starts + np.floor(rng.random(n) * lengths).astype(np.int64)
    bits: NDArray[np.uint8] = np.asarray(rng.integers(0, 8, n)).astype(np.uint8)
    pos_d = starts + np.floor(rng.random(n) * lengths).astype(np.int64)
    if flip.any():
        buf[pos_f[flip]] ^= np.left_shift(np.uint8(1), bits[flip])
    if drop.any():
        keep = np.ones(buf.shape[0], dtype=bool)
        keep[pos_d[drop]] = False
        buf = buf[keep]
    return buf.tobytes(), int(flip.sum()), int(drop.sum())


class Emulator:
    """Stream ``source`` on a fresh pty; call :meth:`open` then :meth:`run`."""

    def __init__(self, *, source: SampleSource, config: EmulatorConfig) -> None:
        config.check_rate(source.sample_rate_hz)
        self.source = source
        self.config = config
        self.report = EmulatorReport()
        self.stop = threading.Event()
        self._master: int | None = None
        self._slave: int | None = None
        self.device_path = ""
        self.step = 0

    def open(self) -> str:
        """Create the pty pair in raw mode; return the device path (slave name)."""
        master, slave = os.openpty()
        tty.setraw(slave)
        tty.setraw(master)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.device_path = os.ttyname(slave)
        return self.device_path

    def close(self) -> None:
        """Close both ends (the device disappears)."""
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None

    # -- streaming -------------------------------------------------------------------------
    def run(self) -> EmulatorReport:
        """Stream until :attr:`stop` is set or the disconnect time is reached."""
        if self._master is None:
            self.open()
        master = self._master
        if master is None:  # pragma: no cover - open() sets it
            return self.report
        cfg = self.config
        rate = self.source.sample_rate_hz
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0xFA017]))
        t0 = time.monotonic()
        sample_index = 0
        step_start = 0  # sample index at which the current step started
        block = 0
        pending = np.zeros((0, 7))
        out = b""
        cmd_buf = b""
        max_pending = int(max(rate, 1) * 1.0)  # ~1 s of unread data, then the line drops it
        try:
            while not self.stop.is_set():
                now = time.monotonic() - t0
                if cfg.disconnect_after_s is not None and now >= cfg.disconnect_after_s:
                    self.report.disconnected = True
                    break
                # host commands
                cmd_buf, new_step = self._read_commands(master, cmd_buf)
                if new_step is not None:
                    self.step, step_start, block = new_step, sample_index, 0
                    pending = np.zeros((0, 7))
                if (
                    cfg.auto
                    and self.step < cfg.n_steps - 1
                    and (sample_index - step_start) >= cfg.step_durations_s[self.step] * rate
                ):
                    self.step, step_start, block = self.step + 1, sample_index, 0
                    pending = np.zeros((0, 7))
                due = int(now * rate) + 1 - sample_index
                if due > 0:
                    while pending.shape[0] < due:
                        more = self.source.block(step=self.step, block=block)
                        block += 1
                        pending = np.concatenate([pending, more]) if pending.size else more
                    take, pending = pending[:due], pending[due:]
                    idx = np.arange(sample_index, sample_index + due)
                    out += self._encode(idx, take, rate, rng)
                    sample_index += due
                    self.report.frames_sent += due
                if out:
                    out = self._write(master, out, max_bytes=max_pending * 64)
                self.stop.wait(_BATCH_S)
        finally:
            self.close()
        return self.report

    def _encode(
        self,
        idx: NDArray[np.int64],
        values: NDArray[np.float64],
        rate: float,
        rng: np.random.Generator,
    ) -> bytes:
        cfg = self.config
        t_us = np.round(idx * (1e6 / rate)).astype(np.int64)
        if cfg.mode == "ascii":
            data = encode_ascii(seq=idx, t_us=t_us, values=values)
            ends = np.flatnonzero(np.frombuffer(data, dtype=np.uint8) == 10)
            starts = np.concatenate([[0], ends[:-1] + 1]).astype(np.int64)
            lengths = (ends - starts).astype(np.int64)  # the newline itself is kept intact
        else:
            data = encode_binary(seq=idx, t_us=t_us, values=values)
            flen = len(data) // idx.shape[0]
            starts = np.arange(idx.shape[0], dtype=np.int64) * flen
            lengths = np.full(idx.shape[0], flen, dtype=np.int64)
        if cfg.fault_bitflip > 0 or cfg.fault_drop > 0:
            data, nf, nd = apply_faults(
                data,
                starts=starts,
                lengths=lengths,
                p_flip=cfg.fault_bitflip,
                p_drop=cfg.fault_drop,
                rng=rng,
            )
            self.report.frames_bitflipped += nf
            self.report.frames_byte_dropped += nd
        return data

    def _write(self, fd: int, data: bytes, *, max_bytes: int) -> bytes:
        try:
            n = os.write(fd, data)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            if exc.errno in (errno.EIO, errno.EAGAIN):
                n = 0
            else:
                raise
        self.report.bytes_sent += n
        rest = data[n:]
        if len(rest) > max_bytes:  # nobody reads: the line loses the oldest bytes
            self.report.bytes_dropped_unread += len(rest) - max_bytes
            rest = rest[-max_bytes:]
        return rest

    def _read_commands(self, fd: int, buf: bytes) -> tuple[bytes, int | None]:
        new_step: int | None = None
        try:
            ready, _, _ = select.select([fd], [], [], 0)
            if ready:
                buf += os.read(fd, 4096)
        except OSError:
            return buf, None
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            words = line.strip().decode("ascii", "replace").upper().split()
            if not words:
                continue
            self.report.commands.append(" ".join(words))
            if words[0] == "NEXT":
                new_step = min(self.step + 1, self.config.n_steps - 1)
                self.step = new_step
            elif words[0] == "STEP" and len(words) == 2 and words[1].isdigit():
                new_step = min(int(words[1]), self.config.n_steps - 1)
                self.step = new_step
        if len(buf) > 1024:
            buf = b""
        return buf, new_step
