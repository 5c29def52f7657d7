"""Speed-differential PD controller for wheelsets 11, 12, 21 (seed Section 5.3, Fig 5.1, (5.11)-(5.13)).

Control law per front axle j (physical units, see below):

    T_j = T_ff + K_P (omega_ref - omega_j) - K_D D(s) omega_j,   D(s) = s / (tau_D s + 1)
    T_j <- clip(T_j, 0, T*_j)

omega_ref is wheelset 22's motor speed, T_ff the torque applied to wheelset 22
(T of Fig 2.6, the load-sharing feed-forward). The derivative acts on the
measurement only, which gives the loop of (5.13):

    L_PD = K_P G / (1 + K_D D G)

Gain units. Table B.12 gives K_P in "N s/rad" and K_D in "N s^2/rad": torque per
motor speed, i.e. they act on the *physical* plant G~ (N m per rad/s and
N m per rad/s^2). For a SISO loop L = G K = G~ K~ with K = D_u^-1 K~ D_e, so the
(5.12) test is scale-free once K is placed consistently. Evidence for the
physical reading (test/slip_control/test_speed_differential.py):
  * with K_P = 1000 N m s/rad the low-frequency disturbance gain is
    |S G_d| -> 0.95 T_Mmax / (D_e K_P) = 0.56 < 1: (5.12) holds where the
    wheelset's integrator dominates, and the PD meets (5.12) at every frequency
    (max 0.79 at the 60 Hz torsional mode);
  * the scaled reading (K_P = 1000 on G of (5.8)) would mean 5.8e5 N m per rad/s
    and a derivative loop crossing over near 7e5 rad/s, far above the PCC's
    Nyquist frequency (3.1e3 rad/s at 1 kHz): not realisable in discrete time.
With the physical reading the plain P controller violates (5.12) in a narrow
band at the 75 Hz mode (max 1.3), unlike the seed's remark that both meet it;
the PD does, and it lowers |L| at the resonances by a factor of ~50 (Fig 5.2).

Disturbance rejection with the Fig 5.1 structure: with derivative feedback
the disturbance-to-output map is y/d = G_d / (1 + (K_P + K_D D) G), which is
what (5.12) bounds (e = r - y with r = 0). 1 / (1 + L_PD) of (5.13) is the
reference-to-error map and is *not* the disturbance sensitivity here.

Discretisation (PCC period dt): the filtered derivative by Tustin,

    d_k = a d_{k-1} + b (y_k - y_{k-1}),   a = (2 tau_D - dt)/(2 tau_D + dt),  b = 2/(2 tau_D + dt),

stable for any tau_D > 0 (|a| < 1). The first sample after reset initialises
y_{k-1} = y_k (no derivative kick).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from loco_core.jit import kernel
from loco_slip_control.plant import frequency_response

if TYPE_CHECKING:
    import control as ct

    from loco_slip_control.plant import WheelsetPlant

# Layout of SpeedDifferentialPD.gains and the rows of its .state, the arrays the kernels take.
GAIN_P, GAIN_D, FILTER_A, FILTER_B = range(4)
Y_PREV, DERIVATIVE, STARTED = range(3)


@kernel
def pd_axle(
    gains: NDArray[np.float64],
    state: NDArray[np.float64],
    j: int,
    omega_ref: float,
    omega: float,
    feedforward: float,
    upper: float,
) -> float:
    """Torque command (N m) of front axle j within [0, upper]; omega (rad/s) finite; updates state[:, j]."""
    if state[STARTED, j] == 0.0:  # first sample after reset: no derivative kick
        state[Y_PREV, j] = omega
        state[STARTED, j] = 1.0
    # Tustin of s/(tau_D s + 1)
    d = gains[FILTER_A] * state[DERIVATIVE, j] + gains[FILTER_B] * (omega - state[Y_PREV, j])
    state[DERIVATIVE, j] = d
    state[Y_PREV, j] = omega
    torque = feedforward + gains[GAIN_P] * (omega_ref - omega) - gains[GAIN_D] * d
    return 0.0 if torque < 0.0 else (upper if torque > upper else torque)


@kernel
def pd_reset(state: NDArray[np.float64], j: int) -> None:
    state[STARTED, j] = 0.0
    state[DERIVATIVE, j] = 0.0


@kernel
def _pd_step(
    gains: NDArray[np.float64],
    state: NDArray[np.float64],
    omega_ref: float,
    omega: NDArray[np.float64],
    feedforward: float,
    upper: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:
    for j in range(out.size):
        out[j] = pd_axle(gains, state, j, omega_ref, omega[j], feedforward, upper[j])


class SpeedDifferentialPD:
    """Discrete PD of Fig 5.1 for n_axles front wheelsets (the kernels above on `state`)."""

    def __init__(self, K_P: float, K_D: float, tau_D: float, dt: float, n_axles: int = 3):
        if not dt > 0.0 or not tau_D > 0.0:
            raise ValueError(f"dt and tau_D must be > 0, got dt={dt}, tau_D={tau_D}")
        self.K_P = float(K_P)
        self.K_D = float(K_D)
        self.dt = float(dt)
        self.a, self.b = discrete_derivative_coefficients(tau_D, dt)
        self.gains = np.array([self.K_P, self.K_D, self.a, self.b])
        self.state = np.zeros((3, n_axles))  # rows Y_PREV, DERIVATIVE, STARTED (0 or 1) per axle
        self.reset()
        zeros = np.zeros(n_axles)
        _pd_step(self.gains, self.state.copy(), 0.0, zeros, 0.0, zeros, zeros.copy())  # compile (or load) the kernels

    def reset(self, axle: int | None = None) -> None:
        """Forget the derivative state (all axles, or one after a sensor dropout)."""
        for j in range(self.state.shape[1]) if axle is None else (axle,):
            pd_reset(self.state, j)

    def step(self, omega_ref: float, omega: ArrayLike, feedforward: float, upper: ArrayLike) -> NDArray[np.float64]:
        """Torque command (N m) per front axle, within [0, upper]; omega (rad/s) must be finite."""
        out = np.empty(self.state.shape[1])
        upper_ = np.broadcast_to(np.asarray(upper, dtype=float), out.shape)
        _pd_step(
            self.gains, self.state, float(omega_ref), np.asarray(omega, dtype=float), float(feedforward), upper_, out
        )
        return out

    @property
    def derivative(self) -> NDArray[np.float64]:
        """Filtered motor acceleration estimate D(s) omega, rad/s^2."""
        derivative: NDArray[np.float64] = self.state[DERIVATIVE].copy()
        return derivative


# --- frequency-domain analysis of Fig 5.2 ------------------------------------------------------


def derivative_filter_response(tau_D: float, omega: ArrayLike) -> NDArray[np.complex128]:
    """D(j w) = j w / (tau_D j w + 1)."""
    s = 1j * np.asarray(omega, dtype=float)
    response: NDArray[np.complex128] = s / (tau_D * s + 1.0)
    return response


def loop_responses(
    G_tilde: ct.StateSpace,
    K_P: float,
    K_D: float,
    tau_D: float,
    omega: NDArray[np.float64],
    motor_lag: ct.StateSpace | None = None,
) -> dict[str, NDArray[np.complex128]]:
    """Frequency responses of the Fig 5.1 loop on the physical plant G~ (N m -> rad/s).

    Returns L_P = K_P G, L_PD of (5.13), and the complementary loop gains
    (K_P G) and ((K_P + K_D D) G) whose 1/(1 + .) are the P and PD disturbance
    sensitivities. motor_lag (a state-space G_M) multiplies G when given.
    """
    g = frequency_response(G_tilde, omega)
    if motor_lag is not None:
        g = g * frequency_response(motor_lag, omega)
    dd = derivative_filter_response(tau_D, omega)
    return {
        "G": g,
        "L_P": K_P * g,
        "L_PD": K_P * g / (1.0 + K_D * dd * g),
        "S_P": 1.0 / (1.0 + K_P * g),
        "S_PD": 1.0 / (1.0 + (K_P + K_D * dd) * g),
    }


def disturbance_gain(
    plant: WheelsetPlant,
    K_P: float,
    K_D: float,
    tau_D: float,
    omega: NDArray[np.float64],
    *,
    with_motor_lag: bool = False,
) -> NDArray[np.float64]:
    """|y/d| = |S G_d| in the scaled units of (5.9): (5.12) holds where this is < 1."""
    lag = plant.motor_lag if with_motor_lag else None
    loops = loop_responses(plant.G_tilde, K_P, K_D, tau_D, omega, motor_lag=lag)
    g_d = frequency_response(plant.G_d, omega)
    key = "S_PD" if K_D != 0.0 else "S_P"
    gain: NDArray[np.float64] = np.abs(loops[key] * g_d)
    return gain


def discrete_derivative_coefficients(tau_D: float, dt: float) -> tuple[float, float]:
    """(a, b) of the Tustin derivative above (exposed for tests)."""
    return (2.0 * tau_D - dt) / (2.0 * tau_D + dt), 2.0 / (2.0 * tau_D + dt)
