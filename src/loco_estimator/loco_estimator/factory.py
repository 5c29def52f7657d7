"""The estimator cores a scenario asks for, built once for the offline loop and the estimator node alike.

Both get the same perturbed parameters from the same scenario (Section 4.8.1's model error,
drawn from its own seeded stream), so the graph reproduces the offline run.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from loco_core.errors import ConfigError
from loco_core.params import LocoParameters
from loco_core.scenario import Scenario
from loco_estimator.core import EstimatorConfig
from loco_estimator.full import FullEstimator
from loco_estimator.perturb import DEFAULT_SIGNS, SIGNS, perturb_parameters
from loco_estimator.simplified import SimplifiedEstimator

MODEL_ERROR_SEED_OFFSET = 1_000_003
"""The model-error draw uses seed + this, so it is independent of the sensor-noise stream."""
ESTIMATOR_KEYS = ("kind", "model_error", "model_error_signs")


def estimator_parameters(scenario: Scenario, params: LocoParameters) -> LocoParameters:
    """The estimator's own (perturbed) copy of the parameters, Section 4.8.1."""
    fraction = scenario.estimator.get("model_error", 0.0)
    if not isinstance(fraction, (int, float)) or not 0.0 <= fraction < 1.0:
        raise ConfigError(f"{scenario.source}: estimator.model_error: must be in [0, 1), got {fraction!r}")
    signs = scenario.estimator.get("model_error_signs", DEFAULT_SIGNS)
    if signs not in SIGNS:
        raise ConfigError(
            f"{scenario.source}: estimator.model_error_signs: must be one of {', '.join(SIGNS)}, got {signs!r}"
        )
    if fraction == 0.0:
        return params
    rng = np.random.default_rng(scenario.seed + MODEL_ERROR_SEED_OFFSET)
    return perturb_parameters(params, rng, fraction, signs)


def build_estimators(
    scenario: Scenario, params: LocoParameters, *, kind: str | None = None, radar_timeout_s: float | None = None
) -> dict[str, Any]:
    """{'simplified': ..., 'full': ...} as `kind` (default: the scenario's estimator.kind) asks.

    The first one feeds the controller.
    """
    kind = scenario.estimator["kind"] if kind is None else kind
    unknown = set(scenario.estimator) - set(ESTIMATOR_KEYS)
    if unknown:
        raise ConfigError(
            f"{scenario.source}: estimator.{sorted(unknown)[0]}: unknown key (expected {', '.join(ESTIMATOR_KEYS)})"
        )
    if kind == "none":
        return {}
    config = EstimatorConfig(dt=scenario.dt)
    if radar_timeout_s is not None:
        config = dataclasses.replace(config, radar_timeout_s=radar_timeout_s)
    # The PCC's estimator knows the nominal wheel radius only, never the simulated wear.
    est_params = estimator_parameters(scenario, dataclasses.replace(params, wheel_radius_error=(0.0,) * 4))
    estimators: dict[str, Any] = {}
    if kind in ("simplified", "both"):
        estimators["simplified"] = SimplifiedEstimator(est_params, scenario.dt, config=config)
    if kind in ("full", "both"):
        try:
            estimators["full"] = FullEstimator(est_params, scenario.dt, config=config)
        except np.linalg.LinAlgError:  # scipy's Riccati solvers raise it when no stabilising solution exists
            raise ConfigError(
                f"{scenario.source}: estimator.kind full: its discrete Kalman gain does not exist at "
                f"pcc_rate_hz {scenario.pcc_rate_hz:g} (the Riccati equation has no stabilising "
                f"solution); use the simplified estimator or another rate (1 kHz: the seed's)"
            ) from None
    return estimators
