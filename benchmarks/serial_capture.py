"""Live capture benchmark: ``strapcal emulate`` at 1 kHz x 7 channels, 921600 baud, on a pty,
read with pyserial + the streaming decoder for ``--seconds`` (60 by default).

Usage: ``python benchmarks/serial_capture.py [--quick] [--seconds S] [--rate HZ]``; writes
``benchmarks/results/serial_capture.json``. Success: zero lost frames, zero CRC errors.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import serial

from strapcal.serial.decoder import BinaryDecoder


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="10 s smoke run")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--baud", type=int, default=921600)
    ap.add_argument("--preset", default="paper")
    args = ap.parse_args()
    seconds = 10.0 if args.quick else args.seconds
    emu = subprocess.Popen(
        [sys.executable, "-c", "from strapcal.cli import main; main()", "emulate",
         "--preset", args.preset, "--protocol", "eighteen_position", "--rate", str(args.rate),
         "--baud", str(args.baud), "--auto", "--seed", "1"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert emu.stdout is not None
        path = emu.stdout.readline().strip()
        if not path:
            raise SystemExit(f"emulator did not start: {emu.stderr.read() if emu.stderr else ''}")
        port = serial.Serial(path, args.baud, timeout=0.05, exclusive=True)
        dec = BinaryDecoder()
        port.reset_input_buffer()
        t0 = time.monotonic()
        first_seq = None
        frames = 0
        max_read = 0
        while time.monotonic() - t0 < seconds:
            data = port.read(max(1, port.in_waiting))
            max_read = max(max_read, len(data))
            f = dec.feed(data)
            if len(f) and first_seq is None:
                first_seq = int(f.seq[0])
            frames += len(f)
        elapsed = time.monotonic() - t0
        port.close()
    finally:
        emu.send_signal(signal.SIGTERM)
        try:
            _, err = emu.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            os.kill(emu.pid, signal.SIGKILL)
            err = ""
    st = dec.stats.as_dict()
    result = {
        "seconds": elapsed,
        "rate_hz": args.rate,
        "baud": args.baud,
        "frames": frames,
        "frames_per_s": frames / elapsed,
        "frames_lost": st["frames_lost"],
        "crc_errors": st["crc_errors"],
        "bytes_skipped": st["bytes_skipped"],
        "max_read_bytes": max_read,
        "emulator": err.strip().splitlines()[-1] if err.strip() else "",
    }
    print(f"{'seconds':>8} {'frames':>9} {'frames/s':>9} {'lost':>5} {'crc':>5} {'skipped':>8}")
    print(
        f"{elapsed:>8.1f} {frames:>9} {frames / elapsed:>9.1f} {st['frames_lost']:>5} "
        f"{st['crc_errors']:>5} {st['bytes_skipped']:>8}"
    )
    print(result["emulator"])
    out = Path(__file__).parent / "results" / "serial_capture.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    if st["frames_lost"] or st["crc_errors"]:
        raise SystemExit("frames were lost during live capture")


if __name__ == "__main__":
    main()
