"""Simulation throughput of every preset on a long protocol.

Usage::

    python benchmarks/sim.py [--quick] [--runs N] [--out benchmarks/results/sim.json]

For each preset, simulates the ``thermal_ramp`` protocol (about 40 min of recording, every motion,
noise and temperature path active) and the stage's default schedule (tilt sweep + rate table +
18 positions + 18 rates), and reports the median samples per second over ``--runs`` runs
(``--quick``: a shorter protocol and fewer runs). Also reports the estimated time of the
1000-unit default fleet on one core. Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from strapcal import protocols
from strapcal.sim import draw_unit, get_preset, preset_names, simulate_session

DEFAULT_SCHEDULE = ("paper_tilt_sweep", "paper_rate_table", "eighteen_position", "eighteen_rate")


def _throughput(preset: str, names: tuple[str, ...], *, runs: int, rate: float) -> dict[str, float]:
    truth = draw_unit(get_preset(preset), unit="bench-0001", seed=1)
    speeds, times, n = [], [], 0
    for run in range(runs):
        start = time.perf_counter()
        n = 0
        for name in names:
            sim = simulate_session(
                truth, protocols.get(name), session=f"{name}-{run}", seed=run, sample_rate_hz=rate
            )
            n += sim.samples.height
        elapsed = time.perf_counter() - start
        speeds.append(n / elapsed)
        times.append(elapsed)
    return {
        "samples": float(n),
        "median_s": statistics.median(times),
        "median_samples_per_s": statistics.median(speeds),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short smoke run")
    parser.add_argument("--runs", type=int, default=None)
    parser.add_argument("--rate", type=float, default=200.0, help="sample rate, Hz")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/sim.json"))
    args = parser.parse_args()
    runs = args.runs or (2 if args.quick else 5)
    long_protocol = ("handheld",) if args.quick else ("thermal_ramp",)
    # warm-up: imports and first-call overheads
    simulate_session(
        draw_unit(get_preset("paper"), unit="warm", seed=0),
        protocols.get("ferraris"),
        session="warm",
        seed=0,
    )
    results = []
    for preset in preset_names():
        for label, names in (("long", long_protocol), ("default_schedule", DEFAULT_SCHEDULE)):
            r = _throughput(preset, names, runs=runs, rate=args.rate)
            r.update({"preset": preset, "case": label, "protocols": list(names)})
            results.append(r)
    print(f"{'preset':<15} {'case':<17} {'samples':>9} {'median s':>9} {'samples/s':>11}")
    for r in results:
        print(
            f"{r['preset']:<15} {r['case']:<17} {int(r['samples']):>9d} {r['median_s']:>9.3f} "
            f"{r['median_samples_per_s']:>11.3g}"
        )
    fleet = [r for r in results if r["case"] == "default_schedule" and r["preset"] == "paper"][0]
    fleet_s = 1000 * fleet["median_s"]
    print(f"estimated 1000-unit default fleet (paper, {args.rate:g} Hz, one core): {fleet_s:.0f} s")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "benchmark": "sim",
        "quick": args.quick,
        "runs": runs,
        "sample_rate_hz": args.rate,
        "results": results,
        "fleet_1000_default_s": fleet_s,
    }
    args.out.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
