"""Polach wheel-rail adhesion model (2.11)-(2.14), the single source for sim, estimator and controller.

    mu      = mu_0 ((1 - A) exp(-B |v_s|) + A),          A = mu_inf / mu_0     (2.11)
    eps     = G pi a b C1 / (4 Q mu) * lambda                                 (2.13)
    mu_act  = 2 mu / pi (k_A eps / (1 + (k_A eps)^2) + arctan(k_S eps))      (2.14)

with Q the wheel load (N), v_s the slip velocity (m/s) and lambda = v_s / v the
slip ratio. The formulas are written once, as compiled scalar kernels (loco_core.jit); PolachCurve's
array methods take numpy arrays (or scalars) and broadcast.

Standstill regularisation: lambda = v_s / v is singular at v = 0 (2.6), (3.46b).
`slip_ratio()` divides by v_ref = sqrt(v^2 + V_REGULARISATION^2), which equals v
to within 0.1 % above 1.1 m/s (the seed's 5 km/h starting-strategy limit is
1.39 m/s) and stays finite at rest. Forward running (v >= 0) is assumed.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from loco_core.jit import kernel
from loco_core.params import AdhesionLevel, LocoParameters, PolachConstants

V_REGULARISATION = 0.05
"""m/s: velocity floor of the slip ratio's denominator (see module docstring)."""

MIN_WHEEL_LOAD = 1.0
"""N: wheel loads below this (a lifting wheel) are treated as this, giving ~zero force."""


def slip_ratio(
    slip_velocity: NDArray[np.float64] | float, velocity: NDArray[np.float64] | float
) -> NDArray[np.float64] | float:
    """lambda = v_s / v with the standstill regularisation (2.6)."""
    return slip_velocity / np.sqrt(np.square(velocity) + V_REGULARISATION**2)


@kernel
def reference_velocity_kernel(velocity: float) -> float:
    """The slip ratio's denominator v_ref = sqrt(v^2 + V_REGULARISATION^2) (see module docstring)."""
    return math.sqrt(velocity * velocity + V_REGULARISATION**2)


# Layout of PolachCurve.constants, the array the compiled kernels take.
MU_0, RATIO, B_DECAY, K_A, K_S, CONTACT = range(6)


@kernel
def _load(wheel_load: float) -> float:
    """Q floored at MIN_WHEEL_LOAD (a NaN stays NaN)."""
    return MIN_WHEEL_LOAD if wheel_load < MIN_WHEEL_LOAD else wheel_load


@kernel
def friction_kernel(c: NDArray[np.float64], slip_velocity: float) -> float:
    """mu of (2.11) for the constants c (PolachCurve.constants)."""
    mu: float = c[MU_0] * ((1.0 - c[RATIO]) * math.exp(-c[B_DECAY] * abs(slip_velocity)) + c[RATIO])
    return mu


@kernel
def coefficient_kernel(c: NDArray[np.float64], wheel_load: float, slip_ratio_: float, slip_velocity: float) -> float:
    """mu_actual of (2.14) at wheel load Q (N), slip ratio and slip velocity (m/s)."""
    mu = friction_kernel(c, slip_velocity)
    eps = c[CONTACT] * slip_ratio_ / (_load(wheel_load) * mu)  # (2.13)
    ka_eps: float = c[K_A] * eps
    return (2.0 / math.pi) * mu * (ka_eps / (1.0 + ka_eps * ka_eps) + math.atan(c[K_S] * eps))  # (2.14)


@kernel
def coefficient_and_slope_kernel(
    c: NDArray[np.float64], wheel_load: float, slip_velocity: float, velocity_ref: float
) -> tuple[float, float, float]:
    """(mu_actual, d mu_actual / d v_s, d mu_actual / d velocity_ref), lambda = v_s / velocity_ref."""
    decay = math.exp(-c[B_DECAY] * abs(slip_velocity))
    mu = c[MU_0] * (1.0 - c[RATIO]) * decay + c[MU_0] * c[RATIO]  # (2.11)
    sign = 1.0 if slip_velocity > 0.0 else (-1.0 if slip_velocity < 0.0 else 0.0)
    # (d mu / d v_s) / mu = -mu_0 (1 - A) B sign(v_s) exp(-B |v_s|) / mu
    dmu_over_mu = -c[MU_0] * (1.0 - c[RATIO]) * c[B_DECAY] * decay * sign / mu
    gain = c[CONTACT] / (velocity_ref * _load(wheel_load) * mu)
    eps = gain * slip_velocity  # (2.13)
    ka_eps = c[K_A] * eps
    ks_eps = c[K_S] * eps
    inv_a = 1.0 / (1.0 + ka_eps * ka_eps)
    inv_s = 1.0 / (1.0 + ks_eps * ks_eps)
    two_mu_pi = (2.0 / math.pi) * mu
    coefficient = two_mu_pi * (ka_eps * inv_a + math.atan(ks_eps))  # (2.14)
    # d shape / d eps = k_A (1 - (k_A eps)^2) / (1 + (k_A eps)^2)^2 + k_S / (1 + (k_S eps)^2)
    dcoef_deps = two_mu_pi * (c[K_A] * (2.0 * inv_a - 1.0) * inv_a + c[K_S] * inv_s)
    slope = coefficient * dmu_over_mu + dcoef_deps * (gain - eps * dmu_over_mu)
    return coefficient, slope, -dcoef_deps * eps / velocity_ref


@kernel
def _coefficient_loop(
    c: NDArray[np.float64],
    wheel_load: NDArray[np.float64],
    slip_ratio_: NDArray[np.float64],
    slip_velocity: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:
    for i in range(out.size):
        out[i] = coefficient_kernel(c, wheel_load[i], slip_ratio_[i], slip_velocity[i])


@kernel
def _friction_loop(c: NDArray[np.float64], slip_velocity: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    for i in range(out.size):
        out[i] = friction_kernel(c, slip_velocity[i])


def _broadcast(loop: Callable[..., None], c: NDArray[np.float64], *arrays: ArrayLike) -> NDArray[np.float64] | float:
    """loop(c, *flat arrays, out) over the broadcast of `arrays`, shaped like it (a float for scalars)."""
    broadcast = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in arrays))
    out = np.empty(broadcast[0].shape)
    loop(c, *(np.ascontiguousarray(a).ravel() for a in broadcast), out.reshape(-1))
    return out if out.ndim else float(out)


@kernel
def _coefficient_and_slope_arrays(
    c: NDArray[np.float64],
    wheel_load: NDArray[np.float64],
    slip_velocity: NDArray[np.float64],
    velocity_ref: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    n = slip_velocity.size
    mu, slope, slope_ref = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        mu[i], slope[i], slope_ref[i] = coefficient_and_slope_kernel(
            c, wheel_load[i], slip_velocity[i], velocity_ref[i]
        )
    return mu, slope, slope_ref


class PolachCurve:
    """The adhesion characteristic of one adhesion level; its formulas are the kernels above.

    The array methods broadcast like numpy (loops over the same kernels); compiled code takes
    `constants` and calls the kernels directly.
    """

    def __init__(self, constants: PolachConstants, level: AdhesionLevel) -> None:
        self.level = level
        self.mu_0 = level.mu_0
        self.ratio = constants.mu_inf_over_mu_0
        self.B = level.B
        self.k_A = level.k_A
        self.k_S = level.k_S
        self.contact = constants.G * math.pi * constants.a * constants.b * constants.C1 / 4.0
        self.constants = np.array([self.mu_0, self.ratio, self.B, self.k_A, self.k_S, self.contact], dtype=float)
        self.constants.flags.writeable = False

    def friction(self, slip_velocity: ArrayLike) -> NDArray[np.float64] | float:
        """mu of (2.11): the friction coefficient at slip velocity v_s."""
        return _broadcast(_friction_loop, self.constants, slip_velocity)

    def adhesion_coefficient(
        self, wheel_load: ArrayLike, slip_ratio_: ArrayLike, slip_velocity: ArrayLike
    ) -> NDArray[np.float64] | float:
        """mu_actual of (2.14) for wheel load Q (N), slip ratio and slip velocity (m/s)."""
        return _broadcast(_coefficient_loop, self.constants, wheel_load, slip_ratio_, slip_velocity)

    def adhesion_coefficient_at(
        self, wheel_load: ArrayLike, slip_ratio_: ArrayLike, velocity: ArrayLike
    ) -> NDArray[np.float64] | float:
        """(3.45): mu_actual = f_Polach(level, Q, lambda, v), with v_s = lambda v."""
        return self.adhesion_coefficient(wheel_load, slip_ratio_, np.multiply(slip_ratio_, velocity))

    def coefficient_and_slope(
        self, wheel_load: ArrayLike, slip_velocity: ArrayLike, velocity_ref: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """mu_actual with its derivatives with respect to v_s and to velocity_ref (lambda = v_s / velocity_ref).

        Returns (mu_actual, d mu_actual / d v_s, d mu_actual / d velocity_ref) for 1-D arrays of
        one length: the contact's slip stiffness per unit load, which the simulator's implicit
        integrator puts in its Jacobian.
        """
        arrays = np.broadcast_arrays(
            *(np.atleast_1d(np.asarray(a, dtype=float)) for a in (wheel_load, slip_velocity, velocity_ref))
        )
        return _coefficient_and_slope_arrays(self.constants, *(np.ascontiguousarray(a.ravel()) for a in arrays))

    def peak(
        self, wheel_load: float, velocity: float, max_slip_ratio: float = 1.0, samples: int = 2001
    ) -> tuple[float, float]:
        """(lambda_peak, mu_peak): the pseudo-static maximum of (2.14) over 0 < lambda <= max_slip_ratio.

        A dense grid brackets the maximum and a golden-section search refines it (`_peak_kernel`).
        """
        grid = np.linspace(0.0, max_slip_ratio, samples)[1:]
        lam, mu = _peak_kernel(self.constants, grid, float(wheel_load), float(velocity))
        return float(lam), float(mu)


@kernel
def _peak_kernel(
    c: NDArray[np.float64], grid: NDArray[np.float64], wheel_load: float, velocity: float
) -> tuple[float, float]:
    """(lambda, mu_actual) at the maximum of (2.14) along lambda: the grid's best point, its neighbours as the
    bracket, then 60 golden-section steps (the bracket shrinks to 0.618^60 of two grid steps)."""
    best = 0
    best_mu = -np.inf
    for i in range(grid.size):
        mu = coefficient_kernel(c, wheel_load, grid[i], grid[i] * velocity)
        if mu > best_mu:
            best, best_mu = i, mu
    lo = grid[max(best - 1, 0)]
    hi = grid[min(best + 1, grid.size - 1)]
    invphi = (math.sqrt(5.0) - 1.0) / 2.0
    for _ in range(60):
        m1 = hi - invphi * (hi - lo)
        m2 = lo + invphi * (hi - lo)
        if coefficient_kernel(c, wheel_load, m1, m1 * velocity) < coefficient_kernel(c, wheel_load, m2, m2 * velocity):
            lo = m1
        else:
            hi = m2
    lam = 0.5 * (lo + hi)
    return lam, coefficient_kernel(c, wheel_load, lam, lam * velocity)


def curves(params: LocoParameters) -> dict[str, PolachCurve]:
    """One PolachCurve per adhesion level of a LocoParameters, keyed by level name."""
    return {level.name: PolachCurve(params.polach, level) for level in params.adhesion_levels}
