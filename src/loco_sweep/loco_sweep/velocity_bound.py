"""What the radar allows: the velocity target's share an ideal estimator is expected to reach, per sweep case.

    python -m loco_sweep.velocity_bound DIR/results.jsonl [--variant robust] [--runs 2000]

The absolute velocity is observable through the radar only (the encoders carry the wheels' unknown wear; the
accelerometer and the model give its changes). An ideal estimator starts from the four rolling wheels' mean,
off by e_0 = v_0 (mean_j 1 / (1 + e_j) - 1) for the case's own wears e_j, believes that start with the prior
sigma_0 of four wears' mean (the sweep draws each uniform in +-`wear`), and takes the radar's white noise of
the case's own radar noise sigma_r (the seed's 0.1 m/s x noise_scale), one sample a PCC period: the Bayesian running
mean
(error (r e_0 + S_n) / (r + n), r = sigma_r^2 / sigma_0^2), until its gain falls to the steady filter's radar
gain K, then the steady filter e <- (1 - K) e + K noise. No model error, no process noise, the noise known
exactly: a lower bound on any estimator's error, so an upper bound on the share within the limit. Printed:
per case the probability (over the radar's noise, `runs` draws) that the error stays within the limit from
each start time, and their sum: the expected number of cases. docs/estimator.md, "The robustness sweep's
velocity target".
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from loco_sweep.targets import TWICE_SEED, variant

STARTS_S = (0.2, 0.5, 1.0, 2.0)


def steady_radar_gain(kind: str) -> float:
    """The estimator's steady Kalman gain from the radar row to the velocity (its first state)."""
    from loco_core.params import load_parameters
    from loco_estimator.full import FullEstimator
    from loco_estimator.simplified import SimplifiedEstimator

    cls = FullEstimator if kind == "full" else SimplifiedEstimator
    estimator = cls(load_parameters(), 1e-3)
    return float(estimator.kalman.K[0, estimator.ROW_RADAR])


def within_probabilities(
    e0: float,
    sigma_0: float,
    sigma_r: float,
    gain: float,
    periods: int,
    dt: float,
    limit: float,
    runs: int,
    rng: np.random.Generator,
    starts: Sequence[float] = STARTS_S,
) -> list[float]:
    """P(|error| <= limit from each start time to the end) of the ideal estimator (module docstring)."""
    r = sigma_r**2 / sigma_0**2
    total = np.zeros(runs)
    error = np.full(runs, e0)
    ok = {s: np.ones(runs, bool) for s in starts}
    steady = False
    for n in range(1, periods + 1):
        noise = rng.standard_normal(runs) * sigma_r
        if not steady:
            total += noise
            error = (r * e0 + total) / (r + n)
            steady = 1.0 / (r + n + 1) <= gain
        else:
            error = (1.0 - gain) * error + gain * noise
        inside = np.abs(error) <= limit
        t = n * dt
        for s in starts:
            if t >= s - 1e-12:
                ok[s] &= inside
    return [float(ok[s].mean()) for s in starts]


def bound(
    records: Sequence[dict[str, Any]],
    *,
    wear: float = 0.01,
    runs: int = 2000,
    seed: int = 1,
    limit: float = TWICE_SEED["velocity_max_abs_error_mps"],
) -> list[dict[str, Any]]:
    """Per ok record: its factors and the ideal estimator's probabilities of staying within `limit` from STARTS_S."""
    from loco_estimator.core import SEED_SENSOR_NOISE

    rng = np.random.default_rng(seed)
    gains: dict[str, float] = {}
    out = []
    for record in records:
        if record.get("status") != "ok":
            continue
        scenario, factors = record["scenario"], record["factors"]
        v0 = float(scenario["initial_velocity_mps"])
        e = np.broadcast_to(np.asarray(scenario.get("wheel_radius_error", 0.0), dtype=float), 4)
        e0 = v0 * (float(np.mean(1.0 / (1.0 + e))) - 1.0)
        sigma_0 = wear / math.sqrt(3.0) / 2.0 * v0
        sigma_r = float((scenario.get("noise") or {}).get("radar_speed_mps", SEED_SENSOR_NOISE.radar_speed_mps))
        kind = (scenario.get("estimator") or {}).get("kind", "simplified")
        gain = gains.setdefault(kind, steady_radar_gain(kind))
        dt = 1.0 / float(scenario.get("pcc_rate_hz", 1000.0))
        periods = int(round(float(scenario["duration_s"]) / dt))
        p = within_probabilities(e0, sigma_0, sigma_r, gain, periods, dt, limit, runs, rng)
        out.append(
            {
                "id": record["id"],
                "noise_scale": factors.get("noise_scale"),
                "initial_velocity_mps": v0,
                "start_error_mps": e0,
                "probabilities": dict(zip(STARTS_S, p)),
            }
        )
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", type=Path)
    parser.add_argument("--variant", default="robust", help="the controller variant whose cases to take (paired draws)")
    parser.add_argument("--runs", type=int, default=2000)
    args = parser.parse_args(argv)
    records = [json.loads(line) for line in args.results.read_text().splitlines() if line.strip()]
    records = [r for r in records if variant(r) == args.variant]
    if not records:
        parser.error(f"no case of variant {args.variant!r} in {args.results}")
    cases = bound(records, runs=args.runs)
    print(
        "| case | noise_scale | v0, m/s | start error, m/s | " + " | ".join(f"P from {s:g} s" for s in STARTS_S) + " |"
    )
    print("|" + "---|" * (4 + len(STARTS_S)))
    for c in cases:
        print(
            f"| {c['id']} | {c['noise_scale']:.2f} | {c['initial_velocity_mps']:.2f} | {c['start_error_mps']:+.4f} | "
            + " | ".join(f"{c['probabilities'][s]:.3f}" for s in STARTS_S)
            + " |"
        )
    for s in STARTS_S:
        expected = sum(c["probabilities"][s] for c in cases)
        print(
            f"from {s:g} s: an ideal estimator keeps {expected:.1f} of {len(cases)} cases expected "
            f"({100.0 * expected / len(cases):.1f} %)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
