"""``strapcal emulate`` (a fake unit on a pseudo-terminal) and ``strapcal record`` (guided
recording over a serial port)."""

from __future__ import annotations

import signal
import sys
import threading
from pathlib import Path
from typing import Any

import typer

from strapcal.cli._common import fail

__all__ = ["register"]


def _load_protocol(spec: str) -> tuple[Any, str | None]:
    """A shipped protocol by name, or a YAML file (its text is kept with the session)."""
    from strapcal import protocols

    path = Path(spec)
    if spec.endswith((".yaml", ".yml")) or path.is_file():
        try:
            text = path.read_text()
        except OSError as exc:
            from strapcal.errors import ConfigError

            raise ConfigError(f"cannot read protocol file {spec}: {exc.strerror}") from None
        return protocols.parse(text, source=str(path)), text
    return protocols.get(spec), None


def emulate(
    preset: str = typer.Option("paper", help="simulator preset, or nominal:<sensor_model>"),
    protocol: str = typer.Option("eighteen_position", help="protocol name or YAML file"),
    unit: str = typer.Option("U001", help="unit id (selects the simulated unit)"),
    seed: int = typer.Option(0, help="seed of the unit and of the noise"),
    rate: float | None = typer.Option(None, help="sample rate, Hz (default: the preset's)"),
    baud: int = typer.Option(921600, help="line speed; rates it cannot carry are refused"),
    mode: str = typer.Option("binary", help="binary | ascii"),
    auto: bool = typer.Option(False, help="advance after each step's duration"),
    fault_bitflip: float = typer.Option(0.0, help="per-frame probability of one flipped bit"),
    fault_drop: float = typer.Option(0.0, help="per-frame probability of one dropped byte"),
    disconnect_after: float | None = typer.Option(
        None, "--disconnect-after", help="close the line after SECONDS"
    ),
) -> None:
    """Emulate a unit on a pseudo-terminal; prints the device path, streams until Ctrl-C.

    Host commands on the line: ``NEXT``, ``STEP <i>`` (see docs/wire-protocol.md).
    """
    from strapcal.errors import StrapcalError
    from strapcal.serial.emulator import Emulator, EmulatorConfig
    from strapcal.serial.sources import NominalSource, SimSource

    if mode not in ("binary", "ascii"):
        fail(f"--mode {mode!r} is not known; use binary or ascii")
    try:
        proto, _ = _load_protocol(protocol)
        if preset.startswith("nominal:"):
            source: Any = NominalSource(
                protocol=proto,
                sensor_model=preset.split(":", 1)[1],
                sample_rate_hz=rate or 100.0,
                seed=seed,
            )
            source.raw_units  # noqa: B018 - validates the sensor model
        else:
            source = SimSource(
                preset=preset, unit=unit, seed=seed, protocol=proto, sample_rate_hz=rate
            )
        cfg = EmulatorConfig(
            n_steps=len(proto.steps),
            step_durations_s=tuple(s.duration_s for s in proto.steps),
            baud=baud,
            mode=mode,  # type: ignore[arg-type]
            auto=auto,
            fault_bitflip=fault_bitflip,
            fault_drop=fault_drop,
            disconnect_after_s=disconnect_after,
            seed=seed,
        )
        emu = Emulator(source=source, config=cfg)
    except (StrapcalError, ValueError) as exc:
        fail(str(exc))
    path = emu.open()
    print(path, flush=True)
    print(
        f"emulating {unit} ({source.sensor_model}, {source.sample_rate_hz:g} Hz, {mode}, "
        f"{baud} baud) on {path}; Ctrl-C to stop",
        file=sys.stderr,
        flush=True,
    )

    def _stop(signum: int, frame: Any) -> None:
        emu.stop.set()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    worker = threading.Thread(target=emu.run, daemon=True)
    worker.start()
    while worker.is_alive():
        worker.join(0.2)
    r = emu.report
    print(
        f"emulator stopped: {r.frames_sent} frames, {r.frames_bitflipped} bit-flipped, "
        f"{r.frames_byte_dropped} with a dropped byte, {r.bytes_dropped_unread} bytes unread"
        + (", disconnected" if r.disconnected else ""),
        file=sys.stderr,
        flush=True,
    )


def _rich_ui(*, auto: bool) -> Any:
    """The operator interface (rich, on stderr); ``auto`` never waits for input."""
    from strapcal.serial.recorder import RecorderUI

    class _RichUI(RecorderUI):
        def __init__(self, *, auto: bool) -> None:
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            self.console = Console(stderr=True)
            self.auto = auto
            self._progress = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                TextColumn("{task.percentage:>3.0f}%"),
                TimeRemainingColumn(),
                console=self.console,
                transient=True,
            )
            self._task: Any = None

        def prompt(self, index: int, total: int, step: Any, attempt: int) -> None:
            text = step.prompt or f"{step.kind} step {step.label}".strip()
            again = f" (take {attempt})" if attempt > 1 else ""
            self.console.print(f"[bold]step {index + 1}/{total}[/bold]{again}: {text}")

        def wait_ready(self) -> None:
            self.console.input("press Enter when the unit is in place ")

        def progress(self, fraction: float, text: str) -> None:
            if self._task is None:
                self._progress.start()
                self._task = self._progress.add_task(f"recording {text}", total=1.0)
            self._progress.update(self._task, completed=fraction)

        def done_take(self, ok: bool, reason: str) -> None:
            if self._task is not None:
                self._progress.stop()
                self._progress.remove_task(self._task)
                self._task = None
            self.console.print("  ok" if ok else f"  [red]bad take:[/red] {reason}")

        def ask_repeat(self, reason: str) -> bool:
            answer = self.console.input("repeat this step? [Y/n] ").strip().lower()
            return answer in ("", "y", "yes")

    class _AutoUI(_RichUI):
        def __init__(self, inner: _RichUI) -> None:  # share console and progress
            self.__dict__.update(inner.__dict__)

        def wait_ready(self) -> None:
            return None

        def ask_repeat(self, reason: str) -> bool:
            return True

    ui = _RichUI(auto=auto)
    return _AutoUI(ui) if auto else ui


def record(
    port: str = typer.Option(..., help="serial device, e.g. /dev/ttyUSB0 or a pty path"),
    baud: int = typer.Option(921600, help="line speed"),
    protocol: str = typer.Option(..., help="protocol name or YAML file"),
    unit: str = typer.Option(..., help="unit id"),
    session: str = typer.Option(..., help="session id"),
    project: Path = typer.Option(
        Path("."), "--project", "-C", help="project folder (holds datasets/)"
    ),
    auto: bool = typer.Option(False, help="scripted station: advance the device, no prompts"),
    resume: bool = typer.Option(False, help="continue an interrupted recording"),
    mode: str = typer.Option("binary", help="binary | ascii frames on the line"),
    sensor_model: str = typer.Option("adxl202_adxrs150", help="sensor model of the unit"),
    min_static_s: float = typer.Option(0.5, help="stillness required before recording, s"),
    max_repeats: int = typer.Option(3, help="--auto: repeats of a bad step before failing"),
    max_drop: float = typer.Option(0.05, help="largest fraction of dropped frames in a take"),
    wait_timeout: float = typer.Option(20.0, help="seconds to wait for a still unit"),
    settle_s: float = typer.Option(0.3, help="seconds skipped after each step command"),
    operator: str | None = typer.Option(None, help="operator name for session.yaml"),
) -> None:
    """Guided recording session into datasets/UNIT/SESSION (loss-free, resumable)."""
    from strapcal.datasets import validate_id
    from strapcal.errors import StrapcalError
    from strapcal.serial.quality import StaticCriteria
    from strapcal.serial.recorder import Recorder, open_port

    if mode not in ("binary", "ascii"):
        fail(f"--mode {mode!r} is not known; use binary or ascii")
    try:
        validate_id(unit, what="unit id")
        validate_id(session, what="session id")
    except ValueError as exc:
        fail(str(exc))
    try:
        proto, proto_yaml = _load_protocol(protocol)
        from strapcal.sensors import get_sensor_model

        get_sensor_model(sensor_model)
        directory = project / "datasets" / unit / session
        if (directory / "session.yaml").exists():
            fail(f"session {directory} already exists; choose another --session or delete it")
        if (directory / ".recording").exists() and not resume:
            fail(
                f"an interrupted recording exists in {directory / '.recording'}; "
                "continue it with --resume or delete that folder"
            )
        ser = open_port(port, baud=baud)
    except StrapcalError as exc:
        fail(str(exc))
    ui = _rich_ui(auto=auto)
    try:
        rec = Recorder(
            port=ser,
            port_name=port,
            directory=directory,
            protocol=proto,
            protocol_yaml=proto_yaml,
            unit=unit,
            session=session,
            sensor_model=sensor_model,
            mode=mode,
            auto=auto,
            resume=resume,
            criteria=StaticCriteria(min_static_s=min_static_s, max_drop_frac=max_drop),
            max_repeats=max_repeats,
            wait_timeout_s=wait_timeout,
            settle_s=settle_s,
            operator=operator,
            ui=ui,
        )
        result = rec.run()
    except StrapcalError as exc:
        fail(str(exc))
    except KeyboardInterrupt:
        fail(
            f"interrupted; the steps recorded so far are kept in {directory / '.recording'}: "
            "rerun with --resume",
            code=130,
        )
    finally:
        ser.close()
    st = result.stats
    ui.console.print(
        f"recorded {result.steps_done} steps into {result.directory}: {st.get('frames', 0)} "
        f"frames, {st.get('crc_errors', 0)} CRC errors, {st.get('frames_lost', 0)} lost, "
        f"{result.takes_rejected} takes repeated"
    )


def register(app: typer.Typer) -> None:
    """Add ``emulate`` and ``record``."""
    app.command("emulate")(emulate)
    app.command("record")(record)
