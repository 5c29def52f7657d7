"""Slip-ratio reference adaptation (seed Section 5.5, Fig 5.4, (5.21), Algorithm 1).

Pseudo-static peak tables. For every adhesion level the slip ratio at the
maximum of the Polach characteristic (2.14), (3.45),

    lambda_peak(Q, v) = argmax_lambda mu_actual(level, Q, lambda, v),

is tabulated once at start-up on a uniform grid of velocity v (default
0..40 m/s every 0.1 m/s) and wheel load Q. The peak moves with the load as
well as with speed (eps of (2.13) scales with lambda / Q): at 10 m/s a 20 %
lighter wheel peaks about 11 % earlier. The rear wheelset carries more than
its static load under traction (Fig 4.7), so the table is 2-D in (Q, v) with
Q from 0.5 to 1.5 times the static wheel load m g / 8 (21 rows) and is read
by bilinear interpolation, clamped at the grid edges. Q is a *wheel* load:
the estimator's wheelset normal force F_N shared by two wheels, Q = F_N / 2,
consistent with mu = F_a / F_N (4.60) (reading notes on (3.47)). A single
row (n_loads=1) gives the seed's 1-D curve at the static load.
At v = 0 the characteristic has no interior maximum (it rises monotonically)
and the search returns its bound, lambda = 1; the entries below the 5 km/h
starting-strategy limit (2.5.1) are the limits of the physics, not advice.

The search is the same as `PolachCurve.peak` (dense grid, then golden
section) but vectorised over the whole grid; the test checks both agree.

Adhesion-level detection (Algorithm 1): with the rear wheelset's estimated
mu_hat, F_N_hat, lambda_hat and v_hat, mu_n = f_Polach(level n, Q, lambda_hat, v_hat)
(5.21) for every level; the level moves up if mu_hat > (mu_{n+1} + mu_n)/2,
down if mu_hat < (mu_n + mu_{n-1})/2, starting from the highest level. The
"return to 2" loop is run to convergence in each period (at most N moves;
moving up over the crossover cannot trigger the move back down, so it ends).
Levels are ordered by adhesion as in the parameters: very_low(0) < low < wet < dry(N).

The reference is lambda_R = scale[level] * lambda_peak(level, Q, v_hat); the
per-level scale defaults to 1.0 (the seed's Section 5.6 uses 1.15 for very low).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Literal, Mapping

import numpy as np

from loco_core.params import LocoParameters
from loco_core.polach import PolachCurve, curves

INVPHI = (math.sqrt(5.0) - 1.0) / 2.0


def static_wheel_load(params: LocoParameters) -> float:
    """Q0 = m g / 8 (N): locomotive weight over its eight wheels on level track."""
    return params.masses.locomotive * params.environment.g / (2 * params.traction.n_axles)


def _vector_peak(curve: PolachCurve, Q: np.ndarray, v: np.ndarray, max_slip_ratio: float = 1.0,
                 samples: int = 600, iterations: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """PolachCurve.peak for arrays Q, v of one shape: geometric-grid bracket, then golden section.

    The characteristic is unimodal in lambda, so any bracket of the grid maximum
    converges to the same argmax as PolachCurve.peak's linear grid; a geometric
    grid (1e-5 .. max, 1.9 % steps) brackets the small peaks of wet and dry rail
    with fewer samples.
    """
    grid = np.geomspace(1e-5 * max_slip_ratio, max_slip_ratio, samples)
    values = curve.adhesion_coefficient_at(Q[..., None], grid, v[..., None])
    i = np.argmax(values, axis=-1)
    lo = grid[np.maximum(i - 1, 0)]
    hi = grid[np.minimum(i + 1, grid.size - 1)]
    for _ in range(iterations):
        m1 = hi - INVPHI * (hi - lo)
        m2 = lo + INVPHI * (hi - lo)
        left = curve.adhesion_coefficient_at(Q, m1, v) < curve.adhesion_coefficient_at(Q, m2, v)
        lo = np.where(left, m1, lo)
        hi = np.where(left, hi, m2)
    lam = 0.5 * (lo + hi)
    return lam, curve.adhesion_coefficient_at(Q, lam, v)


@dataclass(frozen=True)
class ReferenceTables:
    """lambda_peak and mu_peak per level on a uniform (Q, v) grid: arrays (n_levels, n_loads, n_velocities)."""

    level_names: tuple[str, ...]
    velocity: np.ndarray  # m/s, uniform
    wheel_load: np.ndarray  # N, uniform (or a single value)
    lambda_peak: np.ndarray
    mu_peak: np.ndarray

    def __post_init__(self) -> None:
        self.velocity.setflags(write=False)
        self.wheel_load.setflags(write=False)
        self.lambda_peak.setflags(write=False)
        self.mu_peak.setflags(write=False)
        object.__setattr__(self, "_v0", float(self.velocity[0]))
        object.__setattr__(self, "_dv", float(self.velocity[1] - self.velocity[0]))
        object.__setattr__(self, "_nv", int(self.velocity.size))
        object.__setattr__(self, "_q0", float(self.wheel_load[0]))
        dq = float(self.wheel_load[1] - self.wheel_load[0]) if self.wheel_load.size > 1 else 1.0
        object.__setattr__(self, "_dq", dq)
        object.__setattr__(self, "_nq", int(self.wheel_load.size))
        object.__setattr__(self, "_lam", self.lambda_peak.tolist())
        object.__setattr__(self, "_mu", self.mu_peak.tolist())

    def level_index(self, name: str) -> int:
        try:
            return self.level_names.index(name)
        except ValueError:
            raise KeyError(f"unknown adhesion level {name!r}; known: {', '.join(self.level_names)}") from None

    def _cell(self, wheel_load: float, velocity: float):
        x = (velocity - self._v0) / self._dv
        x = 0.0 if x < 0.0 else (self._nv - 1.0 if x > self._nv - 1.0 else x)
        j = min(int(x), self._nv - 2)
        fx = x - j
        if self._nq == 1:
            return 0, 0, 0.0, j, fx
        y = (wheel_load - self._q0) / self._dq
        y = 0.0 if y < 0.0 else (self._nq - 1.0 if y > self._nq - 1.0 else y)
        i = min(int(y), self._nq - 2)
        return i, i + 1, y - i, j, fx

    def peak(self, level: int, wheel_load: float, velocity: float) -> tuple[float, float]:
        """(lambda_peak, mu_peak) at one point, bilinear, scalar fast path (no numpy)."""
        i0, i1, fy, j, fx = self._cell(wheel_load, velocity)
        out = []
        for table in (self._lam[level], self._mu[level]):
            r0, r1 = table[i0], table[i1]
            a = r0[j] + fx * (r0[j + 1] - r0[j])
            b = r1[j] + fx * (r1[j + 1] - r1[j])
            out.append(a + fy * (b - a))
        return out[0], out[1]

    def peak_arrays(self, level: np.ndarray, wheel_load: np.ndarray, velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised `peak` for arrays of level index, wheel load and velocity (broadcast)."""
        level, wheel_load, velocity = np.broadcast_arrays(np.asarray(level, dtype=int),
                                                          np.asarray(wheel_load, float), np.asarray(velocity, float))
        x = np.clip((velocity - self._v0) / self._dv, 0.0, self._nv - 1.0)
        j = np.minimum(x.astype(int), self._nv - 2)
        fx = x - j
        if self._nq == 1:
            i0 = i1 = np.zeros_like(j)
            fy = np.zeros_like(fx)
        else:
            y = np.clip((wheel_load - self._q0) / self._dq, 0.0, self._nq - 1.0)
            i0 = np.minimum(y.astype(int), self._nq - 2)
            i1 = i0 + 1
            fy = y - i0
        out = []
        for table in (self.lambda_peak, self.mu_peak):
            a = table[level, i0, j] + fx * (table[level, i0, j + 1] - table[level, i0, j])
            b = table[level, i1, j] + fx * (table[level, i1, j + 1] - table[level, i1, j])
            out.append(a + fy * (b - a))
        return out[0], out[1]


def build_reference_tables(params: LocoParameters, *, v_max: float = 40.0, dv: float = 0.1,
                           load_range: tuple[float, float] = (0.5, 1.5), n_loads: int = 21) -> ReferenceTables:
    """Pseudo-static peak tables of Fig 5.4 for every adhesion level (start-up cost well under 1 s)."""
    if not (v_max > 0.0 and dv > 0.0 and n_loads >= 1):
        raise ValueError(f"need v_max > 0, dv > 0, n_loads >= 1; got {v_max}, {dv}, {n_loads}")
    velocity = np.linspace(0.0, v_max, int(round(v_max / dv)) + 1)
    q0 = static_wheel_load(params)
    loads = np.array([q0]) if n_loads == 1 else q0 * np.linspace(load_range[0], load_range[1], n_loads)
    Q, V = np.meshgrid(loads, velocity, indexing="ij")
    by_level = curves(params)
    lam = np.empty((len(params.adhesion_levels), loads.size, velocity.size))
    mu = np.empty_like(lam)
    for n, name in enumerate(params.level_names):
        for i in range(loads.size):
            lam[n, i], mu[n, i] = _vector_peak(by_level[name], Q[i], V[i])
    return ReferenceTables(level_names=params.level_names, velocity=velocity, wheel_load=loads,
                           lambda_peak=lam, mu_peak=mu)


_TABLE_CACHE: dict[tuple, ReferenceTables] = {}


def table_key(params: LocoParameters, *, v_max: float = 40.0, dv: float = 0.1,
              load_range: tuple[float, float] = (0.5, 1.5), n_loads: int = 21) -> tuple:
    """What `build_reference_tables` reads: the frozen parameter groups it uses, and the grid settings.

    Polach constants and levels (the curves), masses, traction (n_axles) and environment (g)
    for the static wheel load; not the rest (e.g. a scenario's wheel_radius_error), so the
    cases of a sweep that differ only in those share one build.
    """
    return (params.polach, params.adhesion_levels, params.masses, params.traction, params.environment,
            float(v_max), float(dv), (float(load_range[0]), float(load_range[1])), int(n_loads))


def cached_reference_tables(params: LocoParameters, *, v_max: float = 40.0, dv: float = 0.1,
                            load_range: tuple[float, float] = (0.5, 1.5), n_loads: int = 21) -> ReferenceTables:
    """`build_reference_tables`, built once per process for each `table_key` (the tables are read-only)."""
    key = table_key(params, v_max=v_max, dv=dv, load_range=load_range, n_loads=n_loads)
    tables = _TABLE_CACHE.get(key)
    if tables is None:
        tables = build_reference_tables(params, v_max=v_max, dv=dv, load_range=load_range, n_loads=n_loads)
        _TABLE_CACHE[key] = tables
    return tables


class AdhesionLevelDetector:
    """Algorithm 1 on the rear wheelset's estimates; state: the current level index n."""

    def __init__(self, params: LocoParameters):
        levels = params.adhesion_levels
        stacked = SimpleNamespace(
            name="all",
            k_A=np.array([lv.k_A for lv in levels]),
            k_S=np.array([lv.k_S for lv in levels]),
            mu_0=np.array([lv.mu_0 for lv in levels]),
            B=np.array([lv.B for lv in levels]),
        )
        self._all = PolachCurve(params.polach, stacked)  # (5.21) for every level in one call
        self.N = len(levels) - 1
        self.level = self.N

    def reset(self) -> None:
        self.level = self.N

    def expected(self, normal_force: float, slip_ratio: float, velocity: float) -> np.ndarray:
        """(mu_actual)_n of (5.21) for all levels n, Q = F_N / 2."""
        return self._all.adhesion_coefficient_at(0.5 * normal_force, slip_ratio, velocity)

    def update(self, mu_hat: float, normal_force: float, slip_ratio: float, velocity: float) -> int:
        """One period of Algorithm 1 (inputs finite); returns the level index."""
        mu = self.expected(normal_force, slip_ratio, velocity).tolist()
        n = self.level
        for _ in range(self.N + 1):
            if n < self.N and mu_hat > 0.5 * (mu[n + 1] + mu[n]):  # steps 3-5
                n += 1
            elif n > 0 and mu_hat < 0.5 * (mu[n] + mu[n - 1]):  # steps 3, 6-7
                n -= 1
            else:
                break
        self.level = n
        return n


ReferenceMode = Literal["adaptive", "single_curve", "constant"]


class SlipRatioReference:
    """lambda_R for the PI: adaptive (seed), one pseudo-static curve, or a constant."""

    def __init__(self, params: LocoParameters, tables: ReferenceTables, *, mode: ReferenceMode = "adaptive",
                 scale: Mapping[str, float] | None = None, constant: float = 0.02, single_level: str = "low"):
        self.tables = tables
        self.mode = mode
        self.detector = AdhesionLevelDetector(params) if mode == "adaptive" else None
        scale = dict(scale or {})
        unknown = set(scale) - set(tables.level_names)
        if unknown:
            raise KeyError(f"reference_scale: unknown level {sorted(unknown)[0]!r}")
        self.scale = [float(scale.get(name, 1.0)) for name in tables.level_names]
        self.constant = float(constant)
        self.single_index = tables.level_index(single_level)
        self.level = self.detector.level if self.detector else self.single_index
        self.reference = constant if mode == "constant" else 0.0
        self.peak = 0.0

    def reset(self) -> None:
        if self.detector:
            self.detector.reset()
            self.level = self.detector.level

    def update(self, mu_hat: float, normal_force: float, slip_ratio: float, velocity: float) -> float:
        """New lambda_R from the rear wheelset's estimates (inputs finite)."""
        if self.mode == "constant":
            self.reference = self.constant
            return self.reference
        if self.detector is not None:
            self.level = self.detector.update(mu_hat, normal_force, slip_ratio, velocity)
        self.peak, _ = self.tables.peak(self.level, 0.5 * normal_force, velocity)
        self.reference = self.scale[self.level] * self.peak
        return self.reference


def plot_reference_curves(tables: ReferenceTables, path: str | Path, *, wheel_load: float | None = None,
                          scale: Mapping[str, float] | None = None, v_min: float = 1.39) -> Path:
    """Fig 5.4: peak slip ratio against velocity per level (at wheel_load, default the middle row), PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    q = float(tables.wheel_load[tables.wheel_load.size // 2]) if wheel_load is None else float(wheel_load)
    v = tables.velocity[tables.velocity >= v_min]
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for n, name in enumerate(tables.level_names):
        lam, _ = tables.peak_arrays(n, q, v)
        s = (scale or {}).get(name, 1.0)
        ax.plot(v, s * lam, label=name.replace("_", " ") + (f" (x{s:g})" if s != 1.0 else ""))
    ax.set_xlabel("locomotive velocity v (m/s)")
    ax.set_ylabel("slip ratio reference")
    ax.set_yscale("log")
    ax.set_title(f"Pseudo-static peak slip ratio, Q = {q / 1e3:.1f} kN")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
