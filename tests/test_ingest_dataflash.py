"""ArduPilot DataFlash reader on logs written with pymavlink's own DataFlash writer calls.

No real ``.bin`` log ships with an installed package (pymavlink carries none), so the logs here
are written by ``DFReader_binary.make_format_msgbuf`` / ``make_msgbuf`` -- the calls pymavlink's
``tools/extract_batch_imu.py`` writes DataFlash logs with -- in ArduPilot's message layouts.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
import pytest

from strapcal.errors import ConfigError, InputError
from strapcal.ingest import read_dataflash
from strapcal.ingest.recording import guess_format, read_recording

#: ArduPilot 4.x layouts (LogStructure.h).
IMU = ("QBffffffIIfBBHH", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz")
IMT = ("QBfffffffff", "TimeUS,I,DelT,DelvT,DelaT,DelAX,DelAY,DelAZ,DelVX,DelVY,DelVZ")
GPS = ("QBBIHBcLLeffffB", "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U")
PARM = ("QNf", "TimeUS,Name,Value")
RATE = 400.0
N = 800


class DataFlashWriter:
    """A DataFlash log written with pymavlink's message-buffer calls (FMT first, then data)."""

    def __init__(self, path: Path) -> None:
        from pymavlink import DFReader

        self.path = path
        path.write_bytes(b"\0")  # DFReader_binary needs a file to hold its format table
        self._df = DFReader
        self.reader = DFReader.DFReader_binary(str(path))
        self.buf = bytearray()
        self.formats: dict[str, object] = {}

    def write(self, name: str, layout: tuple[str, str], *values: object) -> None:
        if name not in self.formats:
            fmt = self.reader.add_format(self._df.DFFormat(0, name, 0, *layout))
            self.formats[name] = fmt
            self.buf += self.reader.make_format_msgbuf(fmt)
        self.buf += self.reader.make_msgbuf(self.formats[name], values)

    def close(self) -> Path:
        self.reader.close()
        self.path.write_bytes(bytes(self.buf))
        return self.path


def _truth(inst: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(inst)
    t_us = 5_000_000 + np.arange(N) * int(1e6 / RATE) + 7 * inst
    acc = np.array([0.1, -0.2, -9.8]) + rng.normal(0, 0.05, (N, 3))
    gyr = np.array([0.01, -0.02, 0.003]) * (inst + 1) + rng.normal(0, 0.002, (N, 3))
    temp = 30.0 + 5 * inst + np.linspace(0.0, 2.0, N)
    return t_us, acc, gyr, temp


def _write(path: Path, *, imu: bool = True, imt: bool = False, gps: bool = True) -> Path:
    w = DataFlashWriter(path)
    w.write("PARM", PARM, 1000, b"INS_ACC_ID", 2753028.0)
    w.write("PARM", PARM, 1001, b"INS_ACC2_ID", 3015682.0)
    w.write("PARM", PARM, 1002, b"INS_GYR_ID", 2753028.0)
    for k in range(N):
        for inst in (0, 1):
            t_us, acc, gyr, temp = _truth(inst)
            if imu:
                w.write("IMU", IMU, int(t_us[k]), inst, *gyr[k], *acc[k], 0, 0, temp[k], 1, 1, 400, 400)  # fmt: skip
            if imt:
                dt_s = 1.0 / RATE
                w.write("IMT", IMT, int(t_us[k]), inst, dt_s, dt_s, dt_s, *(gyr[k] * dt_s), *(acc[k] * dt_s))  # fmt: skip
        if gps and k == 100:
            # GPS week 2300, 100000 s into the week, 3D fix
            w.write("GPS", GPS, 5_250_000, 0, 3, 100_000_000, 2300, 12, 90, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 1)  # fmt: skip
    return w.close()


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _write(tmp_path_factory.mktemp("df") / "00000001.BIN")


@pytest.mark.parametrize("instance", [0, 1])
def test_imu_messages_per_instance(log: Path, instance: int) -> None:
    res = read_dataflash(log, instance=instance)
    t_us, acc, gyr, temp = _truth(instance)
    s = res.samples
    assert res.topic == f"IMU instance {instance}"
    assert s.height == N
    np.testing.assert_allclose(s["t"].to_numpy(), (t_us - t_us[0]) * 1e-6, atol=1e-12)
    # float32 in the log
    np.testing.assert_allclose(s.select("acc_x", "acc_y", "acc_z").to_numpy(), acc, rtol=1e-6)
    np.testing.assert_allclose(s.select("gyr_x", "gyr_y", "gyr_z").to_numpy(), gyr, rtol=1e-5)
    np.testing.assert_allclose(s["temp_c"].to_numpy(), temp, atol=1e-4)
    assert res.sample_rate_hz == pytest.approx(RATE, rel=1e-9)
    assert res.raw_units == {"acc": "m/s^2", "gyr": "rad/s", "temp": "degC"}
    assert res.sensor_model == "si_rad"
    assert res.device_id == (2753028 if instance == 0 else 3015682)


def test_start_time_from_gps_week(log: Path) -> None:
    res = read_dataflash(log)
    gps_epoch = dt.datetime(1980, 1, 6, tzinfo=dt.UTC)
    fix_utc = gps_epoch + dt.timedelta(weeks=2300, seconds=100_000) - dt.timedelta(seconds=18)
    first = fix_utc - dt.timedelta(seconds=5.25 - 5.0)  # the fix came 0.25 s after sample 0
    assert res.start_utc == first.isoformat(timespec="seconds")
    assert res.start_utc.startswith("2024-02-05T")
    no_gps = _write(log.parent / "nogps.bin", gps=False)
    assert read_dataflash(no_gps).start_utc is None


def test_imt_messages_with_imu_temperature(tmp_path: Path) -> None:
    path = _write(tmp_path / "imt.bin", imt=True)
    res = read_dataflash(path, topic="IMT", instance=1)
    _t, acc, gyr, temp = _truth(1)
    s = res.samples
    np.testing.assert_allclose(s.select("acc_x", "acc_y", "acc_z").to_numpy(), acc, rtol=1e-5)
    np.testing.assert_allclose(s.select("gyr_x", "gyr_y", "gyr_z").to_numpy(), gyr, rtol=1e-4)
    np.testing.assert_allclose(s["temp_c"].to_numpy(), temp, atol=1e-4)
    # a log with IMT only is read from IMT, without a temperature
    only = read_dataflash(_write(tmp_path / "imt_only.bin", imu=False, imt=True))
    assert only.topic == "IMT instance 0" and only.samples["temp_c"].null_count() == N


def test_recording_dispatch_and_bad_input(log: Path, tmp_path: Path) -> None:
    assert guess_format(log) == "dataflash"
    res = read_recording(log, instance=1)
    assert res.samples.height == N
    with pytest.raises(InputError, match="no IMU messages of instance 2; instances: 0, 1"):
        read_dataflash(log, instance=2)
    with pytest.raises(InputError, match="--topic IMT: not in the log; it has: IMU instance 0"):
        read_dataflash(log, topic="IMT")
    with pytest.raises(InputError, match="--topic 'ACC' is not a DataFlash IMU message"):
        read_dataflash(log, topic="ACC")
    with pytest.raises(ConfigError, match="holds gyr in rad/s, not deg/s"):
        read_recording(log, gyr_unit="deg/s")
    w = DataFlashWriter(tmp_path / "params.bin")
    w.write("PARM", PARM, 1000, b"INS_ACC_ID", 1.0)
    w.write("GPS", GPS, 2000, 0, 3, 1, 2300, 12, 90, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 1)
    with pytest.raises(InputError, match="no IMU or IMT messages; the log has: GPS, PARM"):
        read_dataflash(w.close())
    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"not a dataflash log" * 50)
    with pytest.raises(InputError, match="junk.bin: no IMU or IMT messages"):
        read_dataflash(junk)
    (tmp_path / "empty.bin").write_bytes(b"")
    with pytest.raises(InputError, match="empty.bin: the file is empty"):
        read_dataflash(tmp_path / "empty.bin")
