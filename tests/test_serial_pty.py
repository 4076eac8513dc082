"""Emulator + recorder end to end over a real pseudo-terminal (pyserial, never mocked)."""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import serial
import yaml

from strapcal import protocols
from strapcal.datasets import SessionMeta
from strapcal.errors import StrapcalError
from strapcal.models import ACC_PARAMS, G0, acc_inverse
from strapcal.protocols.model import Protocol
from strapcal.schemas import SAMPLES
from strapcal.serial.decoder import BinaryDecoder
from strapcal.serial.emulator import Emulator, EmulatorConfig
from strapcal.serial.recorder import ChunkWriter, Recorder, open_port
from strapcal.serial.sources import NominalSource, SimSource

pytestmark = pytest.mark.timeout(120)

FAST = ["--min-static-s", "0.15", "--settle-s", "0.05", "--wait-timeout", "8"]


def _short(protocol: Protocol, *, n: int | None = None, duration_s: float = 0.5) -> Protocol:
    steps = protocol.steps if n is None else protocol.steps[:n]
    return dataclasses.replace(
        protocol, steps=tuple(dataclasses.replace(s, duration_s=duration_s) for s in steps)
    )


@contextlib.contextmanager
def _emulator(source: object, protocol: Protocol, **cfg: object) -> Iterator[Emulator]:
    config = EmulatorConfig(
        n_steps=len(protocol.steps),
        step_durations_s=tuple(s.duration_s for s in protocol.steps),
        **cfg,  # type: ignore[arg-type]
    )
    emu = Emulator(source=source, config=config)  # type: ignore[arg-type]
    emu.open()
    worker = threading.Thread(target=emu.run, daemon=True)
    worker.start()
    try:
        yield emu
    finally:
        emu.stop.set()
        worker.join(5)


def _cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", "from strapcal.cli import main; main()", *args],
        capture_output=True,
        text=True,
        timeout=110,
        cwd=cwd,
    )


def _cli_fast(*args: str) -> subprocess.CompletedProcess[str]:
    """The same command line in-process (typer's runner): for the quick error paths."""
    from typer.testing import CliRunner

    from strapcal.cli import app

    res = CliRunner().invoke(app, list(args))
    return subprocess.CompletedProcess(list(args), res.exit_code, res.stdout, res.stderr)


def _one_line_error(proc: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert proc.returncode != 0
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert lines and lines[-1].startswith("error: "), proc.stderr
    for needle in needles:
        assert needle in lines[-1], lines[-1]


def _write_protocol(tmp_path: Path, protocol: Protocol) -> Path:
    path = tmp_path / f"{protocol.name}.yaml"
    path.write_text(protocols.dump(protocol))
    return path


@pytest.fixture(scope="module")
def eighteen() -> Protocol:
    return _short(protocols.get("eighteen_position"), duration_s=0.4)


@pytest.fixture(scope="module")
def sim_source(eighteen: Protocol) -> SimSource:
    return SimSource(preset="paper", unit="U7", seed=11, protocol=eighteen, hold_s=10.0)


def test_record_auto_end_to_end_matches_emulator_truth(
    tmp_path: Path, eighteen: Protocol, sim_source: SimSource
) -> None:
    proto_file = _write_protocol(tmp_path, eighteen)
    with _emulator(sim_source, eighteen) as emu:
        proc = _cli(
            "record", "--port", emu.device_path, "--protocol", str(proto_file),
            "--unit", "U7", "--session", "s1", "--project", str(tmp_path), "--auto", *FAST,
        )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    d = tmp_path / "datasets" / "U7" / "s1"
    assert sorted(p.name for p in d.iterdir()) == [
        "protocol.yaml",
        "samples.parquet",
        "session.yaml",
    ]
    meta = SessionMeta(
        **{k: v for k, v in yaml.safe_load((d / "session.yaml").read_text()).items()}
    )
    assert meta.protocol == "eighteen_position" and meta.sensor_model == sim_source.sensor_model
    assert meta.raw_units == sim_source.raw_units
    assert meta.sample_rate_hz == pytest.approx(sim_source.sample_rate_hz)
    # the ingest stage reads the recording like any other dataset
    from strapcal.ingest import load_session

    ingested, row = load_session(
        {p.name: p.read_bytes() for p in d.iterdir()}, unit="U7", session="s1"
    )
    assert row["protocol"] == "eighteen_position" and row["acc_raw_unit"] == "duty_cycle"
    samples = pl.read_parquet(d / "samples.parquet")
    assert ingested.height == samples.height
    for col, dtype in SAMPLES.items():
        if col not in ("unit", "session"):
            assert samples.schema[col] == dtype, col
    assert bool((samples["t"].diff().drop_nulls() > 0).all())
    assert samples["step"].unique().sort().to_list() == list(range(18))
    # each step's recorded mean equals what the emulated unit's truth predicts for its true pose:
    # F_o from the true triad (inverse of Eq. 14), then D = b_raw + S_f F_o / g0 (Eq. 10)
    coef = sim_source.truth_coefficients(session="s1").filter(pl.col("sensor") == "acc")
    value = dict(zip(coef["parameter"], coef["value"], strict=True))
    sf = np.array([value[f"S_f_{a}"] for a in "xyz"])
    b = np.array([value[f"b_raw_{a}"] for a in "xyz"])
    p_true = np.array([value[name] for name in ACC_PARAMS])
    for i in range(18):
        seg = sim_source.sim_session(step=i, block=0).segments.row(0, named=True)
        grav = np.array([seg["grav_x"], seg["grav_y"], seg["grav_z"]])
        expected = b + sf * acc_inverse(p_true, grav[None, :])[0] / G0
        got = samples.filter(pl.col("step") == i).select("acc_x", "acc_y", "acc_z").mean()
        # tolerance 2 mg: the 0.5 s mean's noise is ~0.2 mg, the thermal drift below 1 mg
        np.testing.assert_allclose(got.to_numpy()[0], expected, atol=0.002 * sf.max())
        nominal = 0.5 + 0.125 * grav / G0
        assert np.max(np.abs(got.to_numpy()[0] - nominal)) > 0.004 * sf.max()
    # and the recording calibrates back to the truth: the triad fit (Eq. 14) of the recorded
    # static means, converted per axis with the true S_f/b_raw (Eq. 10), finds the true
    # 12 parameters within 4 standard errors (sigma of band-limited noise: 2.5 x std/sqrt(n))
    from strapcal.fit import fit_acc_triad

    stats = (
        samples.group_by("step")
        .agg(
            *[pl.col(c).mean().alias(f"m_{c}") for c in ("acc_x", "acc_y", "acc_z")],
            *[pl.col(c).std().alias(f"s_{c}") for c in ("acc_x", "acc_y", "acc_z")],
            pl.len().alias("n"),
        )
        .sort("step")
    )
    mean = stats.select("m_acc_x", "m_acc_y", "m_acc_z").to_numpy()
    se = stats.select("s_acc_x", "s_acc_y", "s_acc_z").to_numpy() * 2.5
    se /= np.sqrt(stats["n"].to_numpy())[:, None]
    fit = fit_acc_triad(G0 * (mean - b) / sf, sigma=G0 * se / sf, g_local=G0)
    for name in ACC_PARAMS:
        assert fit.params[name] is not None and fit.se[name] is not None, name
        assert abs(fit.params[name] - value[name]) <= 4 * fit.se[name], name


def test_faults_are_counted_and_the_session_completes(tmp_path: Path) -> None:
    proto = _short(protocols.get("eighteen_position"), n=4, duration_s=0.6)
    source = NominalSource(protocol=proto, sensor_model="mpu6050", sample_rate_hz=500.0, seed=2)
    with _emulator(source, proto, fault_bitflip=0.01, fault_drop=0.01, seed=5) as emu:
        port = open_port(emu.device_path, baud=921600)
        try:
            rec = Recorder(
                port=port, port_name=emu.device_path, directory=tmp_path / "U" / "S",
                protocol=proto, protocol_yaml=None, unit="U", session="S",
                sensor_model="mpu6050", auto=True, settle_s=0.1, wait_timeout_s=8.0,
            )  # fmt: skip
            result = rec.run()
        finally:
            port.close()
        sent = emu.report
    assert result.completed and result.steps_done == 4
    assert sent.frames_bitflipped > 0 and sent.frames_byte_dropped > 0
    assert result.stats["crc_errors"] > 0
    assert result.stats["frames_lost"] >= result.stats["crc_errors"] // 2
    assert result.stats["frames_lost"] <= sent.frames_bitflipped + sent.frames_byte_dropped
    samples = pl.read_parquet(tmp_path / "U" / "S" / "samples.parquet")
    acc_g = samples.group_by("step").agg(pl.col("acc_z").mean() / 16384.0).sort("step")
    assert acc_g["acc_z"].to_list() == pytest.approx([0, 0, 0, 0], abs=0.01)  # +-x, +-y up


def test_interactive_session_prompts_and_waits_for_the_operator(tmp_path: Path) -> None:
    proto = _short(protocols.get("eighteen_position"), n=2, duration_s=0.4)
    source = NominalSource(protocol=proto, sensor_model="mpu6050", sample_rate_hz=200.0, seed=6)
    with _emulator(source, proto) as emu:
        proc = subprocess.run(
            [sys.executable, "-c", "from strapcal.cli import main; main()", "record",
             "--port", emu.device_path, "--protocol", str(_write_protocol(tmp_path, proto)),
             "--unit", "U", "--session", "i", "--project", str(tmp_path),
             "--sensor-model", "mpu6050", *FAST],
            input="\n\n", capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "Place the unit with +X up and keep it still" in proc.stderr
    assert proc.stderr.count("press Enter") == 2
    assert (tmp_path / "datasets" / "U" / "i" / "session.yaml").exists()


def test_emulate_cli_prints_device_and_stops_on_sigterm() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-c", "from strapcal.cli import main; main()", "emulate",
         "--preset", "nominal:mpu6050", "--rate", "100", "--auto"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        with serial.Serial(path, 115200, timeout=0.5) as port:
            data = port.read(39 * 20)
        assert len(BinaryDecoder().feed(data)) >= 15  # frames stream at the rate
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0
    assert "emulator stopped" in err


def test_ascii_mode_records(tmp_path: Path) -> None:
    proto = _short(protocols.get("eighteen_position"), n=2, duration_s=0.4)
    source = NominalSource(protocol=proto, sensor_model="mpu6050", sample_rate_hz=200.0, seed=4)
    with _emulator(source, proto, mode="ascii") as emu:
        proc = _cli(
            "record", "--port", emu.device_path, "--protocol", str(_write_protocol(tmp_path, proto)),
            "--unit", "U", "--session", "a", "--project", str(tmp_path), "--auto",
            "--mode", "ascii", "--sensor-model", "mpu6050", *FAST,
        )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    samples = pl.read_parquet(tmp_path / "datasets" / "U" / "a" / "samples.parquet")
    x = samples.group_by("step").agg(pl.col("acc_x").mean()).sort("step")["acc_x"].to_list()
    assert x == pytest.approx([16384.0, -16384.0], abs=200)


def test_disconnect_keeps_chunks_and_resume_completes(tmp_path: Path) -> None:
    proto = _short(protocols.get("eighteen_position"), n=8, duration_s=0.5)
    pfile = _write_protocol(tmp_path, proto)
    source = NominalSource(
        protocol=proto, sensor_model="adxl202_adxrs150", sample_rate_hz=200.0, seed=1
    )
    args = ["--protocol", str(pfile), "--unit", "U", "--session", "d", "--project", str(tmp_path)]
    with _emulator(source, proto, disconnect_after_s=4.5) as emu:
        first = _cli("record", "--port", emu.device_path, *args, "--auto", *FAST)
    _one_line_error(first, "disconnected", "--resume")
    work = tmp_path / "datasets" / "U" / "d" / ".recording"
    chunks = sorted(work.glob("chunk-*.parquet"))
    assert chunks, "recorded chunks must survive the disconnect"
    state = yaml.safe_load((work / "state.json").read_text())
    done = len(state["accepted"])
    assert 1 <= done < 8
    # without --resume the interrupted recording is refused and left alone
    with _emulator(source, proto) as emu:
        refused = _cli_fast("record", "--port", emu.device_path, *args, "--auto", *FAST)
        _one_line_error(refused, "--resume")
        assert sorted(work.glob("chunk-*.parquet")) == chunks
        second = _cli("record", "--port", emu.device_path, *args, "--auto", "--resume", *FAST)
        assert second.returncode == 0, second.stderr
        steps_sent = [c for c in emu.report.commands if c.startswith("STEP")]
    assert steps_sent[0] == f"STEP {done}"  # resumed at the first incomplete step
    samples = pl.read_parquet(tmp_path / "datasets" / "U" / "d" / "samples.parquet")
    assert samples["step"].unique().sort().to_list() == list(range(8))
    assert bool((samples["t"].diff().drop_nulls() > 0).all())
    assert not work.exists()
    again = _cli_fast("record", "--port", "/dev/null", *args, "--auto")
    _one_line_error(again, "already exists")


def test_port_missing_and_busy(tmp_path: Path) -> None:
    common = [
        "--protocol",
        "eighteen_position",
        "--unit",
        "U",
        "--session",
        "s",
        "--project",
        str(tmp_path),
    ]
    missing = _cli_fast("record", "--port", "/dev/pts/does-not-exist", *common, "--auto")
    _one_line_error(missing, "not found")
    proto = _short(protocols.get("eighteen_position"), n=1)
    source = NominalSource(protocol=proto, sensor_model="mpu6050", sample_rate_hz=100.0, seed=1)
    with _emulator(source, proto) as emu:
        holder = serial.Serial(emu.device_path, 921600, exclusive=True)
        try:
            busy = _cli_fast("record", "--port", emu.device_path, *common, "--auto")
        finally:
            holder.close()
    _one_line_error(busy, "busy")
    assert not (tmp_path / "datasets").exists()


def test_permission_denied(tmp_path: Path) -> None:
    if os.geteuid() == 0:
        pytest.skip("running as root: root opens a mode-000 device anyway, so it cannot fail")
    master, slave = os.openpty()
    try:
        path = os.ttyname(slave)
        os.chmod(path, 0)
        proc = _cli("record", "--port", path, "--protocol", "eighteen_position", "--unit", "U",
                    "--session", "s", "--project", str(tmp_path), "--auto")  # fmt: skip
        _one_line_error(proc, "permission denied")
    finally:
        os.close(slave)
        os.close(master)


def test_wrong_baud_garbage_only(tmp_path: Path) -> None:
    master, slave = os.openpty()
    import tty

    tty.setraw(slave)
    os.set_blocking(master, False)
    path = os.ttyname(slave)
    stop = threading.Event()

    def noise() -> None:
        rng = np.random.default_rng(0)
        while not stop.is_set():
            with contextlib.suppress(OSError):
                os.write(master, rng.integers(0, 256, 512, dtype=np.uint8).tobytes())
            time.sleep(0.01)

    t = threading.Thread(target=noise, daemon=True)
    t.start()
    try:
        proc = _cli_fast("record", "--port", path, "--protocol", "eighteen_position", "--unit", "U",
                    "--session", "s", "--project", str(tmp_path), "--auto", "--baud", "115200")  # fmt: skip
    finally:
        stop.set()
        t.join()
        os.close(slave)
        os.close(master)
    _one_line_error(proc, "no valid binary frame", "--baud")
    assert not (tmp_path / "datasets").exists()


def test_protocol_with_unknown_step_kind(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "name: bad\nversion: 1\ndescription: x\nsteps:\n  - {kind: wobble, duration_s: 1}\n"
    )
    proc = _cli_fast("record", "--port", "/dev/null", "--protocol", str(bad), "--unit", "U",
                "--session", "s", "--project", str(tmp_path), "--auto")  # fmt: skip
    _one_line_error(proc, "wobble")
    emu = _cli_fast("emulate", "--protocol", str(bad))
    _one_line_error(emu, "wobble")
    assert not (tmp_path / "datasets").exists()


def test_rate_beyond_baud_is_refused() -> None:
    proc = _cli_fast("emulate", "--preset", "nominal:mpu6050", "--rate", "1000", "--baud", "115200")
    _one_line_error(proc, "at most 295 Hz")


class _FullDisk(ChunkWriter):
    """The chunk writer seam: the third chunk hits ENOSPC (as a full disk would)."""

    def write(self, *, name: str, frame: pl.DataFrame) -> Path:
        if len(self.written) >= 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        return super().write(name=name, frame=frame)


def test_disk_full_injected_at_the_chunk_writer(tmp_path: Path) -> None:
    proto = _short(protocols.get("eighteen_position"), n=4, duration_s=0.5)
    source = NominalSource(protocol=proto, sensor_model="mpu6050", sample_rate_hz=200.0, seed=3)
    d = tmp_path / "U" / "S"
    with _emulator(source, proto) as emu:
        port = open_port(emu.device_path, baud=921600)
        try:
            rec = Recorder(
                port=port, port_name=emu.device_path, directory=d, protocol=proto,
                protocol_yaml=None, unit="U", session="S", sensor_model="mpu6050", auto=True,
                settle_s=0.1, wait_timeout_s=8.0, writer_factory=_FullDisk,
            )  # fmt: skip
            with pytest.raises(StrapcalError, match="disk full.*--resume"):
                rec.run()
        finally:
            port.close()
    kept = sorted((d / ".recording").glob("chunk-*.parquet"))
    assert len(kept) == 2 and all(pl.read_parquet(p).height > 0 for p in kept)
    assert not (d / "samples.parquet").exists()


def test_disk_full_on_a_small_tmpfs(tmp_path: Path) -> None:
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    mnt = tmp_path / "small"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=96k", "tmpfs", str(mnt)]).returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        proto = _short(protocols.get("eighteen_position"), n=18, duration_s=1.0)
        source = NominalSource(
            protocol=proto, sensor_model="mpu6050", sample_rate_hz=2000.0, seed=3
        )
        with _emulator(source, proto) as emu:
            proc = _cli("record", "--port", emu.device_path, "--protocol", str(_write_protocol(tmp_path, proto)),
                        "--unit", "U", "--session", "s", "--project", str(mnt), "--auto",
                        "--sensor-model", "mpu6050", *FAST)  # fmt: skip
        _one_line_error(proc, "disk full", "--resume")
        kept = sorted((mnt / "datasets" / "U" / "s" / ".recording").glob("chunk-*.parquet"))
        assert kept and all(pl.read_parquet(p).height > 0 for p in kept)
    finally:
        subprocess.run(["umount", str(mnt)])
