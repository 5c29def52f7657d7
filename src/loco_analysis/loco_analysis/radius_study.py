"""The estimators' errors on sec4_8 with worn wheels (ROS-free): the table in docs/estimator.md.

    python -m loco_analysis.radius_study [--uncalibrated | --factors]   # ~1 min: five wear patterns, both estimators

Each case runs the seed's Section 4.8 scenario with per-axle rolling-radius errors (the simulator's
`wheel_radius_error`); the estimators as configured by default (their radius calibration learning,
loco_estimator.radius), or with `--uncalibrated` on the nominal radius (calibration off), or with
`--factors` given the true factors (what a converged calibration knows).
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any, Sequence, cast

import numpy as np
import yaml

from loco_core import messages
from loco_core.params import CONFIG_DIR
from loco_core.scenario import scenario_from_mapping
from loco_estimator.metrics import SEED, estimator_metrics

_AxleValues = tuple[float, float, float, float]

SCENARIO = CONFIG_DIR / "scenarios" / "sec4_8.yaml"
NOTCH_STEP_S = 5.0
CASES = {
    "nominal": (0.0, 0.0, 0.0, 0.0),
    "all +1 %": (0.01,) * 4,
    "all -1 %": (-0.01,) * 4,
    "+1/-1/+1/-1 %": (0.01, -0.01, 0.01, -0.01),
    "-1/+1/-1/+1 %": (-0.01, 0.01, -0.01, 0.01),
}


def run_case(errors: Sequence[float], *, give_factors: bool = False, uncalibrated: bool = False) -> dict[str, Any]:
    """Metrics of both estimators on sec4_8 with the wheels worn by `errors`."""
    from loco_offline.closed_loop import OfflineLoop
    from loco_estimator.core import EstimatorConfig
    from loco_estimator.factory import estimator_parameters
    from loco_estimator.full import FullEstimator
    from loco_estimator.simplified import SimplifiedEstimator

    data = yaml.safe_load(SCENARIO.read_text())
    data["wheel_radius_error"] = list(errors)
    scenario = scenario_from_mapping(data, f"sec4_8 worn {errors}")
    loop = OfflineLoop(scenario)
    if give_factors or uncalibrated:
        config = EstimatorConfig(dt=scenario.dt)
        config = (
            dataclasses.replace(config, wheel_radius_factors=cast(_AxleValues, tuple(1.0 + e for e in errors)))
            if give_factors
            else dataclasses.replace(config, wheel_radius_estimation=False)
        )
        params = estimator_parameters(scenario, loop.params)
        loop.estimators = {
            "simplified": SimplifiedEstimator(params, scenario.dt, config=config),
            "full": FullEstimator(params, scenario.dt, config=config),
        }
    recording = loop.run()
    t = np.arange(scenario.periods) * scenario.dt
    truth = {
        n: np.array([getattr(x, n) for x in recording.truths]) for n in messages.TRUTH_SCALARS + messages.TRUTH_AXLES
    }
    out = {}
    for kind, values in recording.estimates.items():
        estimate = {
            n: np.array([getattr(e, n) for e in values]) for n in messages.ESTIMATE_SCALARS + messages.ESTIMATE_AXLES
        }
        mu_accuracy = SEED.mu_error_simplified if kind == "simplified" else SEED.mu_error_full
        m = estimator_metrics(t, truth, estimate, input_steps_s=(NOTCH_STEP_S,), mu_accuracy=mu_accuracy)
        outside = m["outside_transients"]
        late = t >= 8.0
        out[kind] = {
            "slip_ratio_max_abs_error": max(m["slip_ratio_max_abs_error"].values()),
            "slip_ratio_bias_late": [
                float(x) for x in (estimate["slip_ratio"] - truth["slip_ratio"])[late].mean(axis=0)
            ],
            "adhesion_force_convergence_s": max(m["adhesion_force_convergence_s"].values()),
            "adhesion_force_max_abs_error_N": max(outside["adhesion_force_max_abs_error_N"].values()),
            "adhesion_force_bias_late_N": [
                float(x) for x in (estimate["adhesion_force"] - truth["adhesion_force"])[late].mean(axis=0)
            ],
            "mu_max_abs_error": max(outside["mu_max_abs_error"].values()),
        }
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--factors", action="store_true", help="give the estimators the true radius factors")
    mode.add_argument("--uncalibrated", action="store_true", help="the nominal radius: the calibration off")
    args = parser.parse_args(argv)
    print(
        "| wear [11, 12, 21, 22] | estimator | slip max | slip bias t>8 s | F conv. s | F max N | F bias t>8 s N | "
        "mu max |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, errors in CASES.items():
        for kind, r in run_case(errors, give_factors=args.factors, uncalibrated=args.uncalibrated).items():
            print(
                f"| {name} | {kind} | {r['slip_ratio_max_abs_error']:.4f} | "
                f"{' '.join(f'{b:+.4f}' for b in r['slip_ratio_bias_late'])} | "
                f"{r['adhesion_force_convergence_s']:.3f} | "
                f"{r['adhesion_force_max_abs_error_N']:.0f} | "
                f"{' '.join(f'{b:+.0f}' for b in r['adhesion_force_bias_late_N'])} | {r['mu_max_abs_error']:.5f} |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
