"""Does the Allan fit recover known N, B and K within its stated uncertainty?

Each trial simulates one seeded static record of a single channel with known terms and fits it
with :func:`strapcal.noise.terms.noise_terms`:

* white noise of density ``N`` (two-sided, ``sigma(tau) = N / sqrt(tau)``): the simulator's
  band noise :func:`strapcal.sim.session._band_noise` at full bandwidth, whose density is
  one-sided, so it is given ``N sqrt(2)``;
* random walk ``K`` (``sigma(tau) = K sqrt(tau / 3)``): the simulator's
  :func:`strapcal.sim.session._drift_noise` with ``random_walk = K``;
* bias instability ``B`` (flicker floor ``sigma_min = 0.664 B``): generated here by spectral
  synthesis of 1/f noise (white noise shaped by ``f^-1/2`` in the frequency domain over twice the
  record, the first half kept). The simulator's own bias instability (three Gauss-Markov terms at
  ``T / 10``, ``T`` and ``10 T``) is flat only within about 10 % over ``0.1 T .. 35 T``, a ripple
  that a three-hour record resolves and that is not flicker noise; fitting the IEEE flicker
  model to it would test the simulator, not the fit.

Two configurations, each over ``--trials`` seeds (default 200):

* ``consumer``: a consumer accelerometer, 3 h at 50 Hz: ``N`` = 2.83e-3 m/s^2 sqrt(s)
  (400 ug/sqrt(Hz) one-sided), ``B`` = 1e-3 m/s^2 (about 100 ug), ``K`` = 1e-4 m/s^2/sqrt(s);
* ``short_floor``: 1 h at 50 Hz, ``N`` = 1e-3, ``B`` = 1.5e-3, ``K`` = 3e-4 (the floor between
  about 1 s and 30 s, the turn-up well inside the record).

Reported per term (``N``, ``B``, ``K`` and the floor's ``tau = sqrt(3) N / K``): the fraction of
trials that resolve it; ``within``, the fraction of all trials whose statement holds the truth
(resolved: ``|estimate - truth| <= 2 se``; unresolved: the stated 95 % upper bound is at least
the truth); the coverage among resolved trials alone; and the ratio of the RMSE to the median
stated se among them (1 = honest). Acceptance (issue 15): ``within >= 90 %`` for N, B and K in
every configuration.

Result (200 trials each; within / coverage among resolved / RMSE over median se):

* ``consumer``: N 99.0 % / 99.5 % / 0.68, B 94.5 % / 94.5 % / 1.01, K 92.5 % / 93.4 % / 1.12
  (resolved in 98.5 %), tau 92.5 % / 93.9 % / 1.34; the misfit rule fired in 0.5 %. Accepted.
* ``short_floor``: N 96.5 % / 96.5 % / 1.06, B 97.5 % / 97.5 % / 0.92, K 92.5 % / 92.5 % / 1.11,
  tau 96.5 % / 96.5 % / 1.23. Accepted.

K's stated se is about 10 % small and the floor's tau (a ratio of two fitted terms, its se to
first order) about 25-35 % small; N in ``short_floor`` sits 0.66 se high (the sampled flicker
noise's excess at the first taus, see :mod:`strapcal.noise.terms`).

Run: ``python benchmarks/allan_fit.py [--trials 200]`` (about 4 min); writes
``benchmarks/results/allan_fit.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from strapcal.noise.terms import FLICKER_FACTOR, NoiseTerm, noise_terms
from strapcal.sim.session import _band_noise, _drift_noise

CONFIGS: dict[str, dict[str, float]] = {
    "consumer": {"hours": 3.0, "rate": 50.0, "N": 4e-3 / math.sqrt(2.0), "B": 1e-3, "K": 1e-4},
    "short_floor": {"hours": 1.0, "rate": 50.0, "N": 1e-3, "B": 1.5e-3, "K": 3e-4},
}
TERMS = ("N", "B", "K", "tau")
ACCEPT = 0.90


def flicker(rng: np.random.Generator, n: int, rate: float, floor: float) -> np.ndarray:
    """1/f noise whose Allan deviation floor is ``floor`` (module docstring)."""
    n2 = 2 * n
    f = np.fft.rfftfreq(n2, 1.0 / rate)
    h = floor**2 / (2.0 * math.log(2.0))  # one-sided S(f) = h / f gives sigma^2 = 2 ln2 h
    gain = np.zeros_like(f)
    gain[1:] = np.sqrt(h / (2.0 / rate * f[1:]))
    return np.fft.irfft(np.fft.rfft(rng.standard_normal(n2)) * gain, n2)[:n]


def record(cfg: dict[str, float], seed: int) -> np.ndarray:
    """One static record of the configuration (module docstring)."""
    rate = cfg["rate"]
    n = int(cfg["hours"] * 3600.0 * rate)
    s_white, s_flicker, s_bi, s_rw = np.random.SeedSequence(seed).spawn(4)
    x = _band_noise(np.random.default_rng(s_white), n, cfg["N"] * math.sqrt(2.0), rate, rate, 1)
    rw = _drift_noise((s_bi, s_rw), n, rate, bias_instability=0.0, tau_s=1.0, random_walk=cfg["K"])
    assert rw is not None
    out = x[:, 0] + rw[:, 0]
    return out + flicker(np.random.default_rng(s_flicker), n, rate, FLICKER_FACTOR * cfg["B"])


def _score(term: NoiseTerm, truth: float) -> dict[str, Any]:
    if term.value is None or term.se is None:
        return {"resolved": False, "within": term.upper is not None and term.upper >= truth}
    err = term.value - truth
    return {"resolved": True, "within": abs(err) <= 2.0 * term.se, "err": err, "se": term.se}


def run(name: str, cfg: dict[str, float], trials: int) -> dict[str, Any]:
    """Fit ``trials`` records of one configuration; the summary per term."""
    truth = {
        "N": cfg["N"],
        "B": cfg["B"],
        "K": cfg["K"],
        "tau": math.sqrt(3.0) * cfg["N"] / cfg["K"],
    }
    rows: dict[str, list[dict[str, Any]]] = {k: [] for k in TERMS}
    inflated = 0
    t0 = time.perf_counter()
    for seed in range(trials):
        fit = noise_terms(record(cfg, seed), cfg["rate"])
        inflated += fit.inflated
        got = {
            "N": fit.noise_density,
            "B": fit.bias_instability,
            "K": fit.random_walk,
            "tau": fit.bias_instability_tau_s,
        }
        for k in TERMS:
            rows[k].append(_score(got[k], truth[k]))
    summary: dict[str, Any] = {}
    for k in TERMS:
        r = rows[k]
        res = [x for x in r if x["resolved"]]
        errs = np.array([x["err"] for x in res])
        ses = np.array([x["se"] for x in res])
        summary[k] = {
            "truth": truth[k],
            "resolved": len(res) / trials,
            "within": sum(x["within"] for x in r) / trials,
            "coverage_resolved": (sum(x["within"] for x in res) / len(res)) if res else None,
            "rmse_over_se": float(np.sqrt(np.mean(errs**2)) / np.median(ses)) if res else None,
            "bias_over_se": float(np.mean(errs) / np.median(ses)) if res else None,
        }
    return {
        "config": name,
        **cfg,
        "trials": trials,
        "inflated_by_misfit_rule": inflated / trials,
        "seconds": round(time.perf_counter() - t0, 1),
        "terms": summary,
        "accepted": all(summary[k]["within"] >= ACCEPT for k in ("N", "B", "K")),
    }


def _pct(x: float | None) -> str:
    return "   -" if x is None else f"{100 * x:5.1f}"


def main() -> None:
    """Run both configurations, print the table, write ``benchmarks/results/allan_fit.json``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200, help="seeded records per configuration")
    args = ap.parse_args()
    results = [run(name, cfg, args.trials) for name, cfg in CONFIGS.items()]
    print(
        f"{'config':12} {'term':4} {'truth':>10} {'resolved%':>9} {'within%':>8} "
        f"{'cov|res%':>8} {'rmse/se':>7} {'bias/se':>7}"
    )
    for r in results:
        for k in TERMS:
            s = r["terms"][k]
            ratio = "      -" if s["rmse_over_se"] is None else f"{s['rmse_over_se']:7.2f}"
            bias = "      -" if s["bias_over_se"] is None else f"{s['bias_over_se']:7.2f}"
            print(
                f"{r['config']:12} {k:4} {s['truth']:10.3g} {_pct(s['resolved']):>9} "
                f"{_pct(s['within']):>8} {_pct(s['coverage_resolved']):>8} {ratio} {bias}"
            )
        print(
            f"{r['config']:12} misfit rule applied in {_pct(r['inflated_by_misfit_rule'])} % "
            f"of trials; {r['seconds']} s; accepted (N, B, K within >= 90 %): {r['accepted']}"
        )
    path = Path(__file__).resolve().parent / "results" / "allan_fit.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"accept_within": ACCEPT, "configs": results}, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
