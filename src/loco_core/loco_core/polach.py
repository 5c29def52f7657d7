"""Polach wheel-rail adhesion model (2.11)-(2.14), the single source for sim, estimator and controller.

    mu      = mu_0 ((1 - A) exp(-B |v_s|) + A),          A = mu_inf / mu_0     (2.11)
    eps     = G pi a b C1 / (4 Q mu) * lambda                                 (2.13)
    mu_act  = 2 mu / pi (k_A eps / (1 + (k_A eps)^2) + arctan(k_S eps))      (2.14)

with Q the wheel load (N), v_s the slip velocity (m/s) and lambda = v_s / v the
slip ratio. All functions take numpy arrays (or scalars) and broadcast.

Standstill regularisation: lambda = v_s / v is singular at v = 0 (2.6), (3.46b).
`slip_ratio()` divides by v_ref = sqrt(v^2 + V_REGULARISATION^2), which equals v
to within 0.1 % above 1.1 m/s (the seed's 5 km/h starting-strategy limit is
1.39 m/s) and stays finite at rest. Forward running (v >= 0) is assumed.
"""

from __future__ import annotations

import math

import numpy as np

from loco_core.params import AdhesionLevel, PolachConstants

V_REGULARISATION = 0.05
"""m/s: velocity floor of the slip ratio's denominator (see module docstring)."""

MIN_WHEEL_LOAD = 1.0
"""N: wheel loads below this (a lifting wheel) are treated as this, giving ~zero force."""


def slip_ratio(slip_velocity, velocity):
    """lambda = v_s / v with the standstill regularisation (2.6)."""
    return slip_velocity / np.sqrt(np.square(velocity) + V_REGULARISATION**2)


class PolachCurve:
    """The adhesion characteristic of one adhesion level, with precomputed constants."""

    def __init__(self, constants: PolachConstants, level: AdhesionLevel):
        self.level = level
        self.mu_0 = level.mu_0
        self.ratio = constants.mu_inf_over_mu_0
        self.B = level.B
        self.k_A = level.k_A
        self.k_S = level.k_S
        self.contact = constants.G * math.pi * constants.a * constants.b * constants.C1 / 4.0
        self._minus_B = -self.B
        self._falling = self.mu_0 * (1.0 - self.ratio)
        self._floor = self.mu_0 * self.ratio
        self._dmu = -self.mu_0 * (1.0 - self.ratio) * self.B
        self._two_over_pi = 2.0 / math.pi

    def friction(self, slip_velocity):
        """mu of (2.11): the friction coefficient at slip velocity v_s."""
        return self.mu_0 * ((1.0 - self.ratio) * np.exp(-self.B * np.abs(slip_velocity)) + self.ratio)

    def adhesion_coefficient(self, wheel_load, slip_ratio_, slip_velocity):
        """mu_actual of (2.14) for wheel load Q (N), slip ratio and slip velocity (m/s)."""
        mu = self.friction(slip_velocity)
        q = np.maximum(wheel_load, MIN_WHEEL_LOAD)
        eps = self.contact * slip_ratio_ / (q * mu)
        ka_eps = self.k_A * eps
        return (2.0 / math.pi) * mu * (ka_eps / (1.0 + ka_eps**2) + np.arctan(self.k_S * eps))

    def adhesion_coefficient_at(self, wheel_load, slip_ratio_, velocity):
        """(3.45): mu_actual = f_Polach(level, Q, lambda, v), with v_s = lambda v."""
        return self.adhesion_coefficient(wheel_load, slip_ratio_, slip_ratio_ * velocity)

    def coefficient_and_slope(self, wheel_load, slip_velocity, velocity_ref):
        """mu_actual with its derivatives with respect to v_s and to velocity_ref (lambda = v_s / velocity_ref).

        Returns (mu_actual, d mu_actual / d v_s, d mu_actual / d velocity_ref): the
        contact's slip stiffness per unit load, which the simulator's implicit
        integrator puts in its Jacobian. Written for few array operations (it runs
        once per integration step on nine contacts).
        """
        decay = np.exp(self._minus_B * np.abs(slip_velocity))
        mu = self._falling * decay + self._floor                       # (2.11)
        # (d mu / d v_s) / mu = -mu_0 (1 - A) B sign(v_s) exp(-B |v_s|) / mu
        dmu_over_mu = self._dmu * decay * np.sign(slip_velocity) / mu
        gain = self.contact / (velocity_ref * np.maximum(wheel_load, MIN_WHEEL_LOAD) * mu)
        eps = gain * slip_velocity                                     # (2.13)
        ka_eps = self.k_A * eps
        ks_eps = self.k_S * eps
        inv_a = 1.0 / (1.0 + ka_eps * ka_eps)
        inv_s = 1.0 / (1.0 + ks_eps * ks_eps)
        two_mu_pi = self._two_over_pi * mu
        coefficient = two_mu_pi * (ka_eps * inv_a + np.arctan(ks_eps))  # (2.14)
        # d shape / d eps = k_A (1 - (k_A eps)^2) / (1 + (k_A eps)^2)^2 + k_S / (1 + (k_S eps)^2)
        dcoef_deps = two_mu_pi * (self.k_A * (2.0 * inv_a - 1.0) * inv_a + self.k_S * inv_s)
        slope = coefficient * dmu_over_mu + dcoef_deps * (gain - eps * dmu_over_mu)
        slope_ref = -dcoef_deps * eps / velocity_ref
        return coefficient, slope, slope_ref

    def peak(self, wheel_load: float, velocity: float, max_slip_ratio: float = 1.0, samples: int = 2001):
        """(lambda_peak, mu_peak): the pseudo-static maximum of (2.14) over 0 < lambda <= max_slip_ratio.

        A dense grid brackets the maximum and a golden-section search refines it.
        """
        grid = np.linspace(0.0, max_slip_ratio, samples)[1:]
        values = self.adhesion_coefficient_at(wheel_load, grid, velocity)
        i = int(np.argmax(values))
        lo = grid[max(i - 1, 0)]
        hi = grid[min(i + 1, grid.size - 1)]
        invphi = (math.sqrt(5.0) - 1.0) / 2.0
        for _ in range(60):
            m1 = hi - invphi * (hi - lo)
            m2 = lo + invphi * (hi - lo)
            if self.adhesion_coefficient_at(wheel_load, m1, velocity) < self.adhesion_coefficient_at(wheel_load, m2, velocity):
                lo = m1
            else:
                hi = m2
        lam = 0.5 * (lo + hi)
        return float(lam), float(self.adhesion_coefficient_at(wheel_load, lam, velocity))


def curves(params) -> dict[str, PolachCurve]:
    """One PolachCurve per adhesion level of a LocoParameters, keyed by level name."""
    return {level.name: PolachCurve(params.polach, level) for level in params.adhesion_levels}
