"""PI slip controller with anti-windup for the reference wheelset 22 (seed Section 5.4, Fig 5.3, (5.14)-(5.20)).

    e      = v_hat (lambda_hat - lambda_R)                       m/s     (2.15), (5.15)
    u      = K_p e + I                                           N m
    T_react = sat(u) = clip(u, 0, T*)                            N m     (Fig 5.3)
    dI/dt  = K_i (e + K_a (T_react - u))                         back-calculation, K_a = 1/K_p
    gains  = (K_pfast, K_ifast, K_afast) while lambda_hat < lambda_R, else (K_p, K_i, K_a)

Gain units. Multiplying the slip-ratio error by the estimated velocity (5.15)
makes the error a slip-velocity error, v_hat lambda_hat - v_hat lambda_R =
v_s - v_sR (m/s), so K_p is N m per m/s and K_i N m per m (Table B.12's "N s/m"
and "N/m" with the metre of the torque dropped). The design plant is G_new of
(5.19), T_M (N m) -> v_dL (m/s). Check (test/slip_control/test_pi_slip.py): on G_new
the closed-loop dominant poles are -4.31 +/- 0.82j (K_p, K_i) and
-7.80 +/- 7.85j (K_pfast, K_ifast), i.e. 2 % envelope settling times
ln(50)/sigma = 0.91 s and 0.50 s against the seed's 0.88 s and 0.5 s.
K_a = 1/K_p is Table B.12's own relation (1/2261.9 = 442.1e-6): the
anti-windup term K_a (T_react - u) is the output excess expressed as an
equivalent slip-velocity error, so the tracking time constant is K_p/K_i.

Error law. (2.15) says the controller reduces torque only when lambda_hat > lambda_R.
Taken literally (e = 0 below the reference) the integrator would freeze and the
reaction torque would stay latched after any slip, contradicting Section 5.4
("the reaction torque should be reduced as far as possible without causing
unstable slip to reoccur"), Section 2.5.5 ("anti-windup is needed to gradually
reduce the reactive torque") and the very existence of a fast gain set for
lambda_hat < lambda_R. Here the error is signed; the saturation 0 <= T_react
realises (2.15): below the reference the fast PI unwinds the reaction to zero,
where it saturates and the back-calculation stops the integrator from winding
negative, so no torque is ever added and none is removed once the reaction has
decayed. The operating point settles on lambda_R while a reaction is needed.

Discretisation (period dt): output from the current state, then a forward
Euler update of the integrator (the standard computer PI with tracking):

    u_k = K_p e_k + I_k;  T_k = clip(u_k, 0, T*_k);  I_{k+1} = I_k + dt K_i (e_k + K_a (T_k - u_k))

The tracking loop's discrete pole is 1 - dt K_i K_a = 1 - dt K_i/K_p (0.992 for
the fast set at 1 kHz); the PI's zero-crossing gain switch is bumpless because
e = 0 there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from loco_core.jit import kernel
from loco_core.params import ControllerGains

# Layout of PISlipController.state and .gains, the arrays the kernels take.
INTEGRATOR, REACTION, FAST_ACTIVE = range(3)
K_P, K_I, K_A, K_PFAST, K_IFAST, K_AFAST = range(6)


@dataclass(frozen=True)
class PIGains:
    K_p: float  # N m per m/s
    K_i: float  # N m per m
    K_a: float  # (m/s) per N m

    @classmethod
    def slow(cls, gains: ControllerGains) -> "PIGains":
        return cls(gains.K_p, gains.K_i, gains.K_a)

    @classmethod
    def fast(cls, gains: ControllerGains) -> "PIGains":
        return cls(gains.K_pfast, gains.K_ifast, gains.K_afast)


@kernel
def pi_step(
    state: NDArray[np.float64],
    gains: NDArray[np.float64],
    dt: float,
    slip_ratio: float,
    reference: float,
    velocity: float,
    upper: float,
) -> float:
    """One period of Fig 5.3: T_react in [0, upper]; updates state in place (inputs finite)."""
    e = velocity * (slip_ratio - reference)  # (5.15): slip-velocity error, m/s
    fast = e < 0.0  # fast set while lambda_hat < lambda_R
    g = K_PFAST - K_P if fast else 0  # offset of the gain set in `gains`
    k_p, k_i, k_a = gains[g + K_P], gains[g + K_I], gains[g + K_A]
    u = k_p * e + state[INTEGRATOR]
    upper = upper if upper > 0.0 else 0.0
    t = u if u < upper else upper
    t = t if t > 0.0 else 0.0
    state[INTEGRATOR] += dt * k_i * (e + k_a * (t - u))
    state[REACTION] = t
    state[FAST_ACTIVE] = 1.0 if fast else 0.0
    return t


@kernel
def pi_shift(state: NDArray[np.float64], delta: float) -> None:
    state[INTEGRATOR] += delta
    state[REACTION] += delta


@kernel
def pi_hold(state: NDArray[np.float64], upper: float) -> float:
    upper = upper if upper > 0.0 else 0.0
    t = state[REACTION] if state[REACTION] < upper else upper
    state[REACTION] = t
    if state[INTEGRATOR] > t:
        state[INTEGRATOR] = t
    return t


class PISlipController:
    """Fig 5.3 in discrete time; one `step` per PCC period (the kernels above on `state`)."""

    def __init__(self, slow: PIGains, fast: PIGains, dt: float):
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self.slow = slow
        self.fast = fast
        self.dt = float(dt)
        self.gains = np.array([slow.K_p, slow.K_i, slow.K_a, fast.K_p, fast.K_i, fast.K_a])
        self.state = np.zeros(3)
        self.reset()
        pi_hold(self.state.copy(), 0.0)  # compile (or load) the kernels before the loop starts
        pi_shift(self.state.copy(), 0.0)
        pi_step(self.state.copy(), self.gains, self.dt, 0.0, 0.0, 0.0, 0.0)

    def reset(self) -> None:
        self.state[:] = (0.0, 0.0, 1.0)

    @property
    def integrator(self) -> float:
        """I, N m."""
        return float(self.state[INTEGRATOR])

    @integrator.setter
    def integrator(self, value: float) -> None:
        self.state[INTEGRATOR] = value

    @property
    def reaction(self) -> float:
        """T_react of the last step, N m."""
        return float(self.state[REACTION])

    @reaction.setter
    def reaction(self, value: float) -> None:
        self.state[REACTION] = value

    @property
    def fast_active(self) -> bool:
        """Whether the last step used the fast gain set."""
        return bool(self.state[FAST_ACTIVE])

    def step(self, slip_ratio: float, reference: float, velocity: float, upper: float) -> float:
        """T_react (N m) in [0, upper] for estimated slip ratio, reference, velocity (m/s); inputs finite."""
        return pi_step(
            self.state, self.gains, self.dt, float(slip_ratio), float(reference), float(velocity), float(upper)
        )

    def shift(self, delta: float) -> None:
        """Move the reaction and the integrator by delta (N m) together: u and T_react jump by delta, e unchanged.

        The robust controller's anti-windup against the notch ceiling: when T* rises by delta
        while a reaction is acting, shifting the reaction by the same amount keeps the applied
        torque T = T* - T_react where the slip loop had it; the PI then gives the torque back
        at its own (fast-set) rate as the slip falls below lambda_R.
        """
        pi_shift(self.state, float(delta))

    def hold(self, upper: float) -> float:
        """Fallback when the estimate is unusable: keep the reaction (clipped to the new T*), freeze I."""
        return pi_hold(self.state, float(upper))
