"""Model errors of Section 4.8.1: seeded 2 % perturbations of the estimator's parameters.

"Modelling errors of 2 % are added to all the parameters in the estimation
models except for the masses and wheel radii." Each perturbed parameter is
multiplied by (1 + fraction * s) with s = +1 or -1 drawn independently with
equal probability (a random sign: every parameter is off by exactly the
stated fraction, as the seed's "errors of 2 %" reads).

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


def perturb_parameters(params: LocoParameters, rng: np.random.Generator, fraction: float = 0.02) -> LocoParameters:
    """A copy of `params` with each estimator parameter multiplied by 1 + fraction * (random sign)."""
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"fraction must be in [0, 1), got {fraction!r}")
    pairs = perturbed_fields(params)
    signs = rng.choice(np.array([-1.0, 1.0]), size=len(pairs))
    changes: dict[str, dict[str, float]] = {}
    for (section, name), s in zip(pairs, signs):
        value = getattr(getattr(params, section), name)
        changes.setdefault(section, {})[name] = float(value) * (1.0 + fraction * float(s))
    return dataclasses.replace(
        params,
        **{section: dataclasses.replace(getattr(params, section), **values) for section, values in changes.items()},
    )
