"""Plant normalisation for the slip-control design (seed Section 5.2, (5.1)-(5.10), (5.19)-(5.20)).

Single-input single-output views of the five-mass wheelset model (4.1a):

    y~ = G~(s) u~ + G~_d(s) d~                                          (5.1)
    B_G    = B_w [0, 0, 0, 1]^T                (u~ = T_M, N m)             (5.2)
    B_Gd   = B_w [-r/2, -r/2, 0, 0]^T          (d~ = F_a = 2 F_aL, N)      (5.3)
    C_wM   = [0 0 0 0 0 0 0 1]                 (y~ = omega_M, rad/s)       (5.4)
    G~     = tf(minreal(A_w, B_G,  C_wM, 0))                               (5.5)
    G~_d   = tf(minreal(A_w, B_Gd, C_wM, 0))                               (5.6)
    G      = D_e^-1 G~ D_u,   G_d = D_e^-1 G~_d D_d                        (5.8), (5.9)
    D_e = R / r v_smax,  D_u = T_Mmax,  D_d = 0.95 R / r T_Mmax            (5.10)
    G_new  = tf(minreal(A_w, B_G, C_slip, 0)),  C_slip = [0 0 0 0 r 0 0 0] (5.19), (5.20)

G_new maps motor torque (N m) to left-wheel surface velocity v_dL (m/s).

Numerics: the systems are kept as minimal state-space models and frequency
responses are evaluated as C (jwI - A)^-1 B from them. Converting the 7th-order
models to polynomial form (5.5) loses the free-rotation integrator to rounding
(a pole at ~1e-13 instead of 0, and spurious numerator coefficients of 1e-17);
`transfer_function()` therefore builds the tf from the state-space poles and
invariant zeros with the integrator set exactly to zero and the gain matched
to the state-space response.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from loco_core.params import LocoParameters
from loco_core.traction import max_motor_torque
from loco_core.wheelset import wheelset_state_space

if TYPE_CHECKING:  # python-control (and the matplotlib it imports) only where a model is built
    import control as ct

V_SMAX = 1.0
"""m/s: maximum allowed slip velocity, the output scaling of (5.10a)."""

DISTURBANCE_SHARE = 0.95
"""Share of the maximum tractive effort the adhesion force may reach, (5.10c)."""


@dataclass(frozen=True)
class PlantScaling:
    """The scaling factors of (5.10)."""

    D_e: float  # rad/s: maximum allowed motor-speed error
    D_u: float  # N m: maximum motor torque T_Mmax
    D_d: float  # N: maximum expected adhesion force per wheelset


@dataclass(frozen=True)
class WheelsetPlant:
    """Unscaled SISO wheelset models and the scaling of Section 5.2.

    G_tilde:   T_M (N m) -> omega_M (rad/s), (5.5)
    G_d_tilde: F_a (N)   -> omega_M (rad/s), (5.6)
    G_new:     T_M (N m) -> v_dL (m/s), (5.19)
    motor_lag: inverter and motor, 1 / (tau_M s + 1) (Table B.8), the G_M
               the seed sets to 1 for the design (Section 5.3.2)
    """

    G_tilde: ct.StateSpace
    G_d_tilde: ct.StateSpace
    G_new: ct.StateSpace
    motor_lag: ct.StateSpace
    scaling: PlantScaling

    @property
    def G(self) -> ct.StateSpace:
        """Scaled plant (5.8)."""
        return self.G_tilde * (self.scaling.D_u / self.scaling.D_e)

    @property
    def G_d(self) -> ct.StateSpace:
        """Scaled disturbance model (5.9)."""
        return self.G_d_tilde * (self.scaling.D_d / self.scaling.D_e)


def plant_scaling(params: LocoParameters, v_smax: float = V_SMAX) -> PlantScaling:
    """D_e, D_u, D_d of (5.10) (r_L = r: equal wheel radii)."""
    R, r = params.traction.R, params.geometry.r
    T_max = max_motor_torque(params.traction, params.geometry)
    return PlantScaling(D_e=R / r * v_smax, D_u=T_max, D_d=DISTURBANCE_SHARE * R / r * T_max)


def _minimal(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> ct.StateSpace:
    import control as ct

    return ct.minreal(ct.ss(A, B.reshape(-1, 1), C.reshape(1, -1), 0.0), verbose=False)


def wheelset_plant(params: LocoParameters, v_smax: float = V_SMAX) -> WheelsetPlant:
    """Build G~, G~_d, G_new of (5.2)-(5.6), (5.19)-(5.20) from the shared A_w, B_w (4.1a)."""
    import control as ct

    A_w, B_w = wheelset_state_space(params)
    r = params.geometry.r
    B_G = B_w @ np.array([0.0, 0.0, 0.0, 1.0])  # (5.2)
    B_Gd = B_w @ np.array([-0.5 * r, -0.5 * r, 0.0, 0.0])  # (5.3)
    C_wM = np.zeros(8)
    C_wM[7] = 1.0  # (5.4)
    C_slip = np.zeros(8)
    C_slip[4] = r  # (5.20)
    lag = ct.ss(ct.tf([1.0], [params.traction.tau_M, 1.0]))
    return WheelsetPlant(
        G_tilde=_minimal(A_w, B_G, C_wM),
        G_d_tilde=_minimal(A_w, B_Gd, C_wM),
        G_new=_minimal(A_w, B_G, C_slip),
        motor_lag=lag,
        scaling=plant_scaling(params, v_smax),
    )


def frequency_response(sys: ct.StateSpace, omega: np.ndarray) -> np.ndarray:
    """Complex response C (j w I - A)^-1 B + D of a SISO state-space model at omega (rad/s)."""
    omega = np.asarray(omega, dtype=float)
    A, B, C, D = (np.asarray(m) for m in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0]
    eye = np.eye(n)
    out = np.empty(omega.shape, dtype=complex)
    for i, w in enumerate(omega.flat):
        out.flat[i] = (C @ np.linalg.solve(1j * w * eye - A, B))[0, 0] + D[0, 0]
    return out


def transfer_function(sys: ct.StateSpace, *, integrator_tol: float = 1e-9) -> ct.TransferFunction:
    """tf(.) of (5.5), (5.6), (5.19) with exact integrator (see module docstring).

    Poles whose magnitude is below integrator_tol times the largest are set to
    zero; the gain is matched to the state-space response at 1 rad/s.
    """
    poles = np.linalg.eigvals(np.asarray(sys.A))
    scale = np.max(np.abs(poles))
    poles = np.where(np.abs(poles) < integrator_tol * scale, 0.0, poles)
    zeros = np.asarray(sys.zeros())
    zeros = zeros[np.isfinite(zeros) & (np.abs(zeros) < 1e6 * scale)]
    num = np.real(np.poly(zeros)) if zeros.size else np.array([1.0])
    den = np.real(np.poly(poles))
    w0 = 1.0
    shape = np.polyval(num, 1j * w0) / np.polyval(den, 1j * w0)
    gain = frequency_response(sys, np.array([w0]))[0] / shape
    import control as ct

    return ct.tf(num * float(gain.real), den)


def rigid_body_gain(params: LocoParameters) -> float:
    """k of G_new ~ k / s at low frequency: r R / J, J the wheelset inertia referred to the axle, m/(s^2 N m).

    J = I_L + I_R + I_G + R^2 (I_P + I_M): every torsional spring rigid.
    """
    i, R = params.inertias, params.traction.R
    J = i.I_L + i.I_R + i.I_G + R**2 * (i.I_P + i.I_M)
    return params.geometry.r * R / J


def slip_loop_poles(
    params: LocoParameters, dt: float, slip_gain: float, torque_gain: float = 0.0, delay_periods: int = 1
) -> np.ndarray:
    """Eigenvalues of the discrete slip loop on the full wheelset: G_M then G_new (5.19), ZOH at dt.

    The law T = -slip_gain v_dL - torque_gain T_M (N m per m/s and per N m: the linear part of a slip
    controller about its operating point, as the boundary layer of smc.py or the LQ feedback of mpc.py),
    computed from the sample delay_periods (0 or 1) periods old. All inside the unit circle: stable.
    `torsional_decay` reads the 61/75 Hz torsional modes' decay rate off them.
    """
    import scipy.linalg

    if delay_periods not in (0, 1):
        raise ValueError(f"delay_periods: 0 or 1, got {delay_periods!r}")
    g = wheelset_plant(params).G_new
    a_g, b_g, c_g = (np.asarray(m) for m in (g.A, g.B, g.C))
    n = a_g.shape[0]
    tau_m = params.traction.tau_M
    a = np.zeros((n + 1, n + 1))  # states [T_M, G_new's]
    a[0, 0] = -1.0 / tau_m
    a[1:, :1] = b_g
    a[1:, 1:] = a_g
    b = np.zeros((n + 1, 1))
    b[0, 0] = 1.0 / tau_m
    block = scipy.linalg.expm(np.block([[a, b], [np.zeros((1, n + 2))]]) * dt)
    a_d, b_d = block[: n + 1, : n + 1], block[: n + 1, n + 1 :]
    gain = np.concatenate([[torque_gain], slip_gain * c_g[0]])[None, :]
    if delay_periods == 0:
        closed = a_d - b_d @ gain
    else:  # u_k = -gain x_{k-1}: the command as a state
        closed = np.zeros((n + 2, n + 2))
        closed[: n + 1, : n + 1] = a_d
        closed[: n + 1, n + 1 :] = b_d
        closed[n + 1, : n + 1] = -gain[0]
    return np.linalg.eigvals(closed)


def torsional_decay(poles: np.ndarray, dt: float, band_hz: tuple[float, float] = (40.0, 100.0)) -> float:
    """The slowest decay rate (1/s; negative: growing) of the discrete poles whose frequency is in band_hz."""
    frequency = np.abs(np.angle(poles)) / (2.0 * np.pi * dt)
    inside = (frequency >= band_hz[0]) & (frequency <= band_hz[1])
    if not inside.any():
        raise ValueError(f"no pole in {band_hz} Hz")
    return float(np.min(-np.log(np.abs(poles[inside])) / dt))
