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

The per-period work (Algorithm 1, the table lookup, lambda_R) is compiled kernels (loco_core.jit)
on plain arrays: SlipRatioReference.state, level_constants(...) (every level's Polach constants)
and ReferenceTables.grid. The controller's compiled step calls them; the classes' methods
(ReferenceTables.peak, AdhesionLevelDetector.update, SlipRatioReference.update, ...) wrap them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Mapping, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from loco_core.jit import kernel
from loco_core.params import AdhesionLevel, LocoParameters
from loco_core.polach import PolachCurve, coefficient_kernel, curves

INVPHI = (math.sqrt(5.0) - 1.0) / 2.0

# Layout of ReferenceTables.grid, which table_lookup takes with one of the tables.
V0, DV, NV, Q0, DQ, NQ = range(6)


def static_wheel_load(params: LocoParameters) -> float:
    """Q0 = m g / 8 (N): locomotive weight over its eight wheels on level track."""
    return params.masses.locomotive * params.environment.g / (2 * params.traction.n_axles)


def _vector_peak(
    curve: PolachCurve,
    Q: NDArray[np.float64],
    v: NDArray[np.float64],
    max_slip_ratio: float = 1.0,
    samples: int = 600,
    iterations: int = 60,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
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
    # Q, v arrays: adhesion_coefficient_at returns an array, not its scalar case.
    return lam, cast(NDArray[np.float64], curve.adhesion_coefficient_at(Q, lam, v))


@dataclass(frozen=True)
class ReferenceTables:
    """lambda_peak and mu_peak per level on a uniform (Q, v) grid: arrays (n_levels, n_loads, n_velocities)."""

    level_names: tuple[str, ...]
    velocity: np.ndarray  # m/s, uniform
    wheel_load: np.ndarray  # N, uniform (or a single value)
    lambda_peak: np.ndarray
    mu_peak: np.ndarray
    grid: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    """table_lookup's grid (layout V0 ... NQ), set by __post_init__."""

    def __post_init__(self) -> None:
        self.velocity.setflags(write=False)
        self.wheel_load.setflags(write=False)
        self.lambda_peak.setflags(write=False)
        self.mu_peak.setflags(write=False)
        dq = float(self.wheel_load[1] - self.wheel_load[0]) if self.wheel_load.size > 1 else 1.0
        grid = np.array(
            [
                self.velocity[0],
                self.velocity[1] - self.velocity[0],
                self.velocity.size,
                self.wheel_load[0],
                dq,
                self.wheel_load.size,
            ],
            dtype=float,
        )
        grid.setflags(write=False)
        object.__setattr__(self, "grid", grid)
        table_lookup(self.lambda_peak, grid, 0, 0.0, 0.0)  # compile (or load) the kernel

    def level_index(self, name: str) -> int:
        try:
            return self.level_names.index(name)
        except ValueError:
            raise KeyError(f"unknown adhesion level {name!r}; known: {', '.join(self.level_names)}") from None

    def peak(self, level: int, wheel_load: float, velocity: float) -> tuple[float, float]:
        """(lambda_peak, mu_peak) at one point, bilinear, clamped at the grid edges."""
        level, wheel_load, velocity = int(level), float(wheel_load), float(velocity)
        return (
            table_lookup(self.lambda_peak, self.grid, level, wheel_load, velocity),
            table_lookup(self.mu_peak, self.grid, level, wheel_load, velocity),
        )

    def peak_arrays(
        self, level: ArrayLike, wheel_load: ArrayLike, velocity: ArrayLike
    ) -> tuple[NDArray[np.float64] | float, NDArray[np.float64] | float]:
        """Vectorised `peak` for arrays of level index, wheel load and velocity (broadcast; floats for scalars)."""
        levels, loads, velocities = np.broadcast_arrays(
            np.asarray(level, dtype=np.int64), np.asarray(wheel_load, float), np.asarray(velocity, float)
        )
        flat = [np.ascontiguousarray(a).reshape(-1) for a in (levels, loads, velocities)]
        out: list[NDArray[np.float64] | float] = []
        for table in (self.lambda_peak, self.mu_peak):
            values = np.empty(flat[0].size)
            _lookup_array(table, self.grid, flat[0], flat[1], flat[2], values)
            out.append(values.reshape(levels.shape)[()])
        return out[0], out[1]


@kernel
def table_lookup(
    table: NDArray[np.float64], grid: NDArray[np.float64], level: int, wheel_load: float, velocity: float
) -> float:
    """table[level] (one of ReferenceTables' arrays) at (Q, v): bilinear, clamped at the edges; NaN in, NaN out."""
    if math.isnan(wheel_load) or math.isnan(velocity):
        return math.nan
    nv, nq = int(grid[NV]), int(grid[NQ])
    x = (velocity - grid[V0]) / grid[DV]
    x = 0.0 if x < 0.0 else (nv - 1.0 if x > nv - 1.0 else x)
    j = min(int(x), nv - 2)
    fx = x - j
    i0, i1, fy = 0, 0, 0.0
    if nq > 1:
        y = (wheel_load - grid[Q0]) / grid[DQ]
        y = 0.0 if y < 0.0 else (nq - 1.0 if y > nq - 1.0 else y)
        i0 = min(int(y), nq - 2)
        i1 = i0 + 1
        fy = y - i0
    r0, r1 = table[level, i0], table[level, i1]
    a = r0[j] + fx * (r0[j + 1] - r0[j])
    b = r1[j] + fx * (r1[j + 1] - r1[j])
    value: float = a + fy * (b - a)
    return value


@kernel
def _lookup_array(
    table: NDArray[np.float64],
    grid: NDArray[np.float64],
    level: NDArray[np.int64],
    wheel_load: NDArray[np.float64],
    velocity: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:
    for k in range(out.size):
        out[k] = table_lookup(table, grid, level[k], wheel_load[k], velocity[k])


def build_reference_tables(
    params: LocoParameters,
    *,
    v_max: float = 40.0,
    dv: float = 0.1,
    load_range: tuple[float, float] = (0.5, 1.5),
    n_loads: int = 21,
) -> ReferenceTables:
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
    return ReferenceTables(
        level_names=params.level_names, velocity=velocity, wheel_load=loads, lambda_peak=lam, mu_peak=mu
    )


_TABLE_CACHE: dict[tuple[Any, ...], ReferenceTables] = {}


def table_key(
    params: LocoParameters,
    *,
    v_max: float = 40.0,
    dv: float = 0.1,
    load_range: tuple[float, float] = (0.5, 1.5),
    n_loads: int = 21,
) -> tuple[Any, ...]:
    """What `build_reference_tables` reads: the frozen parameter groups it uses, and the grid settings.

    Polach constants and levels (the curves), masses, traction (n_axles) and environment (g)
    for the static wheel load; not the rest (e.g. a scenario's wheel_radius_error), so the
    cases of a sweep that differ only in those share one build.
    """
    return (
        params.polach,
        params.adhesion_levels,
        params.masses,
        params.traction,
        params.environment,
        float(v_max),
        float(dv),
        (float(load_range[0]), float(load_range[1])),
        int(n_loads),
    )


def cached_reference_tables(
    params: LocoParameters,
    *,
    v_max: float = 40.0,
    dv: float = 0.1,
    load_range: tuple[float, float] = (0.5, 1.5),
    n_loads: int = 21,
) -> ReferenceTables:
    """`build_reference_tables`, built once per process for each `table_key` (the tables are read-only), and
    kept on disk beside the compiled kernels (`table_file`): a build of the continuous-condition grid takes
    seconds, which every run's start-up would otherwise pay."""
    key = table_key(params, v_max=v_max, dv=dv, load_range=load_range, n_loads=n_loads)
    tables = _TABLE_CACHE.get(key)
    if tables is None:
        path = table_file(key)
        tables = _load_tables(path)
        if tables is None:
            tables = build_reference_tables(params, v_max=v_max, dv=dv, load_range=load_range, n_loads=n_loads)
            _save_tables(tables, path)
        _TABLE_CACHE[key] = tables
    return tables


def table_file(key: tuple[Any, ...]) -> Path:
    """The disk cache's file for a table_key: under loco_core.jit's cache directory, which a change of any
    source file of the kernel packages (the peak search's among them) replaces."""
    import hashlib

    from loco_core.jit import cache_directory

    digest = hashlib.sha256(repr(key).encode()).hexdigest()[:24]
    return cache_directory() / "reference_tables" / f"{digest}.npz"


def _load_tables(path: Path) -> ReferenceTables | None:
    try:
        with np.load(path, allow_pickle=False) as data:
            return ReferenceTables(
                level_names=tuple(str(n) for n in data["level_names"]),
                velocity=data["velocity"],
                wheel_load=data["wheel_load"],
                lambda_peak=data["lambda_peak"],
                mu_peak=data["mu_peak"],
            )
    except (OSError, KeyError, ValueError):  # none yet, or unreadable: build it
        return None


def _save_tables(tables: ReferenceTables, path: Path) -> None:
    """Atomically (processes of a sweep may build the same tables at once); a failure only costs the next build."""
    import os
    import tempfile

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".npz", delete=False) as handle:
            np.savez(
                handle,
                level_names=np.array(tables.level_names),
                velocity=tables.velocity,
                wheel_load=tables.wheel_load,
                lambda_peak=tables.lambda_peak,
                mu_peak=tables.mu_peak,
            )
        os.replace(handle.name, path)
    except OSError:
        pass


def level_constants(params: LocoParameters) -> NDArray[np.float64]:
    """PolachCurve.constants of every adhesion level, one row per level in level order: (n_levels, 6)."""
    by_level = curves(params)
    return np.stack([by_level[name].constants for name in params.level_names])


@kernel
def _expected(curves: NDArray[np.float64], n: int, normal_force: float, slip_ratio: float, velocity: float) -> float:
    """(mu_actual)_n of (5.21) for level n (row n of level_constants), Q = F_N / 2."""
    return coefficient_kernel(curves[n], 0.5 * normal_force, slip_ratio, slip_ratio * velocity)


@kernel
def _expected_all(
    curves: NDArray[np.float64], normal_force: float, slip_ratio: float, velocity: float, out: NDArray[np.float64]
) -> None:
    for n in range(out.size):
        out[n] = _expected(curves, n, normal_force, slip_ratio, velocity)


@kernel
def detect_level(
    curves: NDArray[np.float64], level: int, mu_hat: float, normal_force: float, slip_ratio: float, velocity: float
) -> int:
    """One period of Algorithm 1 from level index `level` (inputs finite); returns the new level index."""
    top = curves.shape[0] - 1
    n = level
    for _ in range(top + 1):
        mu_n = _expected(curves, n, normal_force, slip_ratio, velocity)
        if n < top and mu_hat > 0.5 * (_expected(curves, n + 1, normal_force, slip_ratio, velocity) + mu_n):
            n += 1  # steps 3-5
        elif n > 0 and mu_hat < 0.5 * (mu_n + _expected(curves, n - 1, normal_force, slip_ratio, velocity)):
            n -= 1  # steps 3, 6-7
        else:
            break
    return n


class AdhesionLevelDetector:
    """Algorithm 1 on the rear wheelset's estimates; state: the current level index n."""

    def __init__(self, params: LocoParameters):
        self.curves = level_constants(params)
        self.N = len(params.adhesion_levels) - 1
        self.level = self.N
        detect_level(self.curves, self.N, 0.0, 1.0, 0.0, 0.0)  # compile (or load) the kernel

    def reset(self) -> None:
        self.level = self.N

    def expected(self, normal_force: float, slip_ratio: float, velocity: float) -> NDArray[np.float64]:
        """(mu_actual)_n of (5.21) for all levels n, Q = F_N / 2."""
        out = np.empty(self.N + 1)
        _expected_all(self.curves, float(normal_force), float(slip_ratio), float(velocity), out)
        return out

    def update(self, mu_hat: float, normal_force: float, slip_ratio: float, velocity: float) -> int:
        """One period of Algorithm 1 (inputs finite); returns the level index."""
        self.level = detect_level(
            self.curves, self.level, float(mu_hat), float(normal_force), float(slip_ratio), float(velocity)
        )
        return self.level


# --- continuous conditions (kind robust): the condition read off the estimated mu-lambda relation ---------------
CONDITION_STEP = 0.1
"""Grid of the continuous conditions (loco_core.params.interpolated_level), over CONDITION_RANGE."""
MIN_SPREAD = 0.01
"""The condition is read only where the grid's curves differ by more than this in mu at lambda_hat (about
the estimator's mu noise, docs/estimator.md); below it (the creep region, where every curve has nearly
the same slope) mu_hat cannot tell them apart and the condition holds, as Algorithm 1's level does."""
FALL_TIME_S = 0.005
RISE_TIME_S = 0.2
"""The condition follows a fall (worse adhesion: the slip loop must know at once) within ~5 ms, nearly as
Algorithm 1 steps down a level in a period (at 20 ms, drops to very low at low speed let the slip run 30 %
further than Algorithm 1's: docs/controller.md), a rise within ~0.2 s: one noisy period cannot raise the
reference."""


def condition_levels(params: LocoParameters) -> tuple[AdhesionLevel, ...]:
    """The AdhesionLevels of the continuous-condition grid, lowest first."""
    from loco_core.params import CONDITION_RANGE, interpolated_level

    low, high = CONDITION_RANGE
    n = int(round((high - low) / CONDITION_STEP)) + 1
    return tuple(interpolated_level(params.adhesion_levels, round(low + k * CONDITION_STEP, 10)) for k in range(n))


def condition_parameters(params: LocoParameters) -> LocoParameters:
    """`params` with the continuous-condition grid in place of the named levels (for its tables and curves)."""
    import dataclasses

    return dataclasses.replace(params, adhesion_levels=condition_levels(params))


@kernel
def detect_condition(
    curves: NDArray[np.float64],
    position: float,
    mu_hat: float,
    normal_force: float,
    slip_ratio: float,
    velocity: float,
    fall: float,
    rise: float,
) -> float:
    """The condition's grid position (fractional row of `curves`) that explains mu_hat at lambda_hat, filtered.

    mu_k = f_Polach(condition k, Q, lambda_hat, v_hat) (5.21) for every grid condition; mu_hat is placed
    between the first pair that brackets it (from the lowest condition: the most cautious reading where
    curves cross), below the lowest at the lowest. Held where the curves do not differ by MIN_SPREAD, and
    where mu_hat is above every curve: no condition of the grid explains that operating point (a lambda_hat
    biased low, e.g. at or below zero under worn wheels while the axle pulls), so it tells nothing, where
    taking it for the highest condition would raise the reference above the rail's. Then a first-order
    step toward it: `fall` or `rise` (dt over the time constant) of the way.
    """
    n = curves.shape[0]
    lowest, highest = math.inf, -math.inf
    found, target, previous = False, position, 0.0  # none brackets it: held
    for k in range(n):
        mu_k = _expected(curves, k, normal_force, slip_ratio, velocity)
        lowest = mu_k if mu_k < lowest else lowest
        highest = mu_k if mu_k > highest else highest
        if not found and mu_k >= mu_hat:  # the first bracket from below (k = 0: below all)
            found = True
            target = 0.0 if k == 0 else k - 1 + (mu_hat - previous) / (mu_k - previous)
        previous = mu_k
    if highest - lowest < MIN_SPREAD:
        return position
    gain = fall if target < position else rise
    return position + gain * (target - position)


@kernel
def _grid_point(position: float, top: int) -> tuple[int, float]:
    """(k, f): a fractional grid position as row k in [0, top - 1] and the fraction f toward row k + 1."""
    k = int(math.floor(position))
    k = top - 1 if k >= top else k
    return k, position - k


ReferenceMode = Literal["adaptive", "single_curve", "constant", "continuous"]
MODES = ("adaptive", "single_curve", "constant", "continuous")
ADAPTIVE, SINGLE_CURVE, CONSTANT, CONTINUOUS = range(4)  # codes of MODES, as reference_update takes them
LEVEL, REFERENCE, PEAK, POSITION = range(4)  # layout of SlipRatioReference.state


@kernel
def reference_update(
    state: NDArray[np.float64],
    mode: int,
    constant: float,
    scale: NDArray[np.float64],
    curves: NDArray[np.float64],
    table: NDArray[np.float64],
    grid: NDArray[np.float64],
    rates: NDArray[np.float64],
    mu_hat: float,
    normal_force: float,
    slip_ratio: float,
    velocity: float,
) -> float:
    """New lambda_R from the rear wheelset's estimates (inputs finite); updates state in place.

    CONTINUOUS: curves, table and scale are the condition grid's (condition_parameters), rates the filter's
    (fall, rise) gains; state[POSITION] the grid position, state[LEVEL] the nearest named level's index.
    """
    if mode == CONSTANT:
        state[REFERENCE] = constant
        return constant
    if mode == CONTINUOUS:
        position = detect_condition(
            curves, state[POSITION], mu_hat, normal_force, slip_ratio, velocity, rates[0], rates[1]
        )
        state[POSITION] = position
        condition = position * rates[2] + rates[3]  # named-level units: very_low 0 ... dry 3
        nearest = math.floor(condition + 0.5)
        state[LEVEL] = min(max(nearest, 0.0), rates[4])  # the nearest named level, for the command
        k, f = _grid_point(position, table.shape[0] - 1)
        peak = (1.0 - f) * table_lookup(table, grid, k, 0.5 * normal_force, velocity) + f * table_lookup(
            table, grid, k + 1, 0.5 * normal_force, velocity
        )
        state[PEAK] = peak
        state[REFERENCE] = ((1.0 - f) * scale[k] + f * scale[k + 1]) * peak
        reference: float = state[REFERENCE]
        return reference
    level = int(state[LEVEL])
    if mode == ADAPTIVE:
        level = detect_level(curves, level, mu_hat, normal_force, slip_ratio, velocity)
        state[LEVEL] = level
    peak = table_lookup(table, grid, level, 0.5 * normal_force, velocity)
    state[PEAK] = peak
    state[REFERENCE] = scale[level] * peak
    updated: float = state[REFERENCE]
    return updated


@kernel
def reference_at_load(
    state: NDArray[np.float64],
    mode: int,
    constant: float,
    scale: NDArray[np.float64],
    curves: NDArray[np.float64],
    table: NDArray[np.float64],
    grid: NDArray[np.float64],
    rates: NDArray[np.float64],
    normal_force: float,
    velocity: float,
) -> float:
    """lambda_R at another wheelset's load: the level or condition of the last reference_update (state, not
    updated), the peak at Q = normal_force / 2 (the axle guard's reference for a front axle; NaN in, NaN out)."""
    if mode == CONSTANT:
        return constant
    if mode == CONTINUOUS:
        k, f = _grid_point(state[POSITION], table.shape[0] - 1)
        peak = (1.0 - f) * table_lookup(table, grid, k, 0.5 * normal_force, velocity) + f * table_lookup(
            table, grid, k + 1, 0.5 * normal_force, velocity
        )
        at_load: float = ((1.0 - f) * scale[k] + f * scale[k + 1]) * peak
        return at_load
    level = int(state[LEVEL])
    reference: float = scale[level] * table_lookup(table, grid, level, 0.5 * normal_force, velocity)
    return reference


@kernel
def expected_mu(
    state: NDArray[np.float64],
    mode: int,
    curves: NDArray[np.float64],
    normal_force: float,
    slip_ratio: float,
    velocity: float,
) -> float:
    """mu_actual (5.21) at (Q = normal_force / 2, lambda, v) on the curve of the last reference_update's level or
    condition (state, not updated): what an axle at that slip on that rail carries. NaN in modes without curves."""
    if mode == CONTINUOUS:
        k, f = _grid_point(state[POSITION], curves.shape[0] - 1)
        return (1.0 - f) * _expected(curves, k, normal_force, slip_ratio, velocity) + f * _expected(
            curves, k + 1, normal_force, slip_ratio, velocity
        )
    if mode == ADAPTIVE or mode == SINGLE_CURVE:
        return _expected(curves, int(state[LEVEL]), normal_force, slip_ratio, velocity)
    return math.nan


class SlipRatioReference:
    """lambda_R for the PI: adaptive (seed), one pseudo-static curve, or a constant (reference_update on `state`)."""

    def __init__(
        self,
        params: LocoParameters,
        tables: ReferenceTables,
        *,
        mode: ReferenceMode = "adaptive",
        scale: Mapping[str, float] | None = None,
        constant: float = 0.02,
        single_level: str = "low",
        dt: float = 1e-3,
    ):
        self.tables = tables
        self.mode = mode
        self.mode_code = MODES.index(mode)
        self.curves = level_constants(params)  # Algorithm 1 ('adaptive')
        self.N = len(params.adhesion_levels) - 1
        scale = dict(scale or {})
        unknown = set(scale) - set(tables.level_names)
        if unknown:
            raise KeyError(f"reference_scale: unknown level {sorted(unknown)[0]!r}")
        self.scale = np.array([float(scale.get(name, 1.0)) for name in tables.level_names])
        self.constant = float(constant)
        self.single_index = tables.level_index(single_level)
        self.rates = np.zeros(5)
        self._start_position = 0.0
        if mode == "continuous":
            self._use_condition_grid(params, dt)
        self.state = np.array(
            [
                self.N if mode in ("adaptive", "continuous") else self.single_index,
                constant if mode == "constant" else 0.0,
                0.0,
                self._start_position,
            ],
            dtype=float,
        )
        reference_update(self.state.copy(), *self.kernel_args(), 0.0, 1.0, 0.0, 0.0)  # compile (or load) the kernel

    def _use_condition_grid(self, params: LocoParameters, dt: float) -> None:
        """Mode 'continuous': the condition grid's curves, tables (the level tables' grid) and scale."""
        from loco_core.params import CONDITION_RANGE

        t = self.tables
        grid_params = condition_parameters(params)
        self.curves = level_constants(grid_params)
        self.tables = cached_reference_tables(
            grid_params,
            v_max=float(t.velocity[-1]),
            dv=float(t.velocity[1] - t.velocity[0]),
            load_range=(
                float(t.wheel_load[0] / static_wheel_load(params)),
                float(t.wheel_load[-1] / static_wheel_load(params)),
            ),
            n_loads=int(t.wheel_load.size),
        )
        low = CONDITION_RANGE[0]
        conditions = low + CONDITION_STEP * np.arange(self.curves.shape[0])
        self.scale = np.interp(conditions, np.arange(self.N + 1), self.scale)  # the named levels' scale, held beyond
        self.rates[:] = (min(1.0, dt / FALL_TIME_S), min(1.0, dt / RISE_TIME_S), CONDITION_STEP, low, self.N)
        self._start_position = (self.N - low) / CONDITION_STEP  # the highest named level, as Algorithm 1

    @property
    def condition(self) -> float:
        """Mode 'continuous': the condition read (named-level units: very_low 0 ... dry 3)."""
        return float(self.state[POSITION] * self.rates[2] + self.rates[3])

    @property
    def level(self) -> int:
        """Index of the level the reference is read for."""
        return int(self.state[LEVEL])

    @property
    def reference(self) -> float:
        """lambda_R of the last update."""
        return float(self.state[REFERENCE])

    @property
    def peak(self) -> float:
        """lambda_peak of the last update."""
        return float(self.state[PEAK])

    def reset(self) -> None:
        if self.mode in ("adaptive", "continuous"):
            self.state[LEVEL] = self.N
            self.state[POSITION] = self._start_position

    def kernel_args(
        self,
    ) -> tuple[
        int,
        float,
        NDArray[np.float64],
        NDArray[np.float64],
        NDArray[np.float64],
        NDArray[np.float64],
        NDArray[np.float64],
    ]:
        """reference_update's arguments after `state`: the settings and tables it reads."""
        return (
            self.mode_code,
            self.constant,
            self.scale,
            self.curves,
            self.tables.lambda_peak,
            self.tables.grid,
            self.rates,
        )

    def update(self, mu_hat: float, normal_force: float, slip_ratio: float, velocity: float) -> float:
        """New lambda_R from the rear wheelset's estimates (inputs finite)."""
        return reference_update(
            self.state, *self.kernel_args(), float(mu_hat), float(normal_force), float(slip_ratio), float(velocity)
        )


def plot_reference_curves(
    tables: ReferenceTables,
    path: str | Path,
    *,
    wheel_load: float | None = None,
    scale: Mapping[str, float] | None = None,
    v_min: float = 1.39,
) -> Path:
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
