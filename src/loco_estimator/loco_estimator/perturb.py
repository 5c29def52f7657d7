"""Model errors of Section 4.8.1: seeded 2 % perturbations of the estimator's parameters.

"Modelling errors of 2 % are added to all the parameters in the estimation
models except for the masses and wheel radii." Each perturbed parameter is
multiplied by (1 + fraction * s), every one off by exactly the stated fraction:

* signs "positive": s = +1 for all, the 2 % "added" as the sentence reads. It is the
  reading under which the seed's Section 4.8 figures hold (docs/estimator.md, "Model
  errors"): every length grows alike, so the static load split of the normal forces
  (ratios of lengths and of stiffnesses) is kept and the full estimator stays "based on
  the exact model".
* signs "random": s = +1 or -1 drawn independently with equal probability from `rng`.
  Lengths then err against each other, up to 4 % in a ratio: a robustness case, not
  the seed's.

Perturbed: all inertias (Table B.4), stiffness (B.5) and damping (B.6)
coefficients, all geometry of Table B.7 except the wheel radius r, and the
estimation geometry (B.11). Not perturbed: the gear ratio R = 115/17 (a ratio of
tooth counts, known exactly: an error in it would be a wrong gearbox, not a
model error; a 2 % error in R alone biases every adhesion force by 2 % and every
slip ratio by about 0.02), masses (B.3), r, the Polach, traction-curve, wagon,
rolling-resistance and controller parameters (not part of the estimation
models; tau_LPF is a design choice of the estimator, not a model parameter),
and g.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from loco_core.params import LocoParameters

PERTURBED_SECTIONS: dict[str, tuple[str, ...] | None] = {
    "inertias": None,  # None: every field of the section
    "stiffness": None,
    "damping": None,
    "geometry": None,
    "estimation_geometry": None,
}
EXCLUDED_FIELDS = {("geometry", "r")}


def perturbed_fields(params: LocoParameters) -> list[tuple[str, str]]:
    """(section, field) pairs that perturb_parameters changes, in a fixed order."""
    pairs = []
    for section, names in PERTURBED_SECTIONS.items():
        fields = [f.name for f in dataclasses.fields(getattr(params, section))]
        for name in fields if names is None else names:
            if (section, name) not in EXCLUDED_FIELDS:
                pairs.append((section, name))
    return pairs


SIGNS = ("positive", "random")
DEFAULT_SIGNS = "random"
"""When a scenario does not name estimator.model_error_signs (the sweeps' robustness draws)."""


def perturb_parameters(
    params: LocoParameters, rng: np.random.Generator, fraction: float = 0.02, signs: str = DEFAULT_SIGNS
) -> LocoParameters:
    """A copy of `params` with each estimator parameter multiplied by 1 + fraction * s (s: `signs`, above)."""
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"fraction must be in [0, 1), got {fraction!r}")
    if signs not in SIGNS:
        raise ValueError(f"signs must be one of {', '.join(SIGNS)}, got {signs!r}")
    pairs = perturbed_fields(params)
    sign_of = rng.choice(np.array([-1.0, 1.0]), size=len(pairs)) if signs == "random" else np.ones(len(pairs))
    changes: dict[str, dict[str, float]] = {}
    for (section, name), s in zip(pairs, sign_of):
        value = getattr(getattr(params, section), name)
        changes.setdefault(section, {})[name] = float(value) * (1.0 + fraction * float(s))
    return dataclasses.replace(
        params,
        **{section: dataclasses.replace(getattr(params, section), **values) for section, values in changes.items()},
    )
