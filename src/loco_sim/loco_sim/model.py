"""The train simulation model of Chapter 3: locomotive (3.2)-(3.30), wagons (3.31)-(3.37), external forces
(3.38)-(3.50).

State x (65):
    x[0:29]   q of (3.28): x_V, x_B1, x_W11, x_W12, x_B2, x_W21, x_W22, z_V, z_B1, z_B2,
              theta_V, theta_B1, theta_B2, then [theta_L, theta_R, theta_G, theta_M] per axle
    x[29:58]  dq/dt
    x[58:61]  v_Wag, x_Wag, omega_Wag of (3.33)
    x[61:65]  T_M per axle: the motor and inverter lag (3.39)
61 states of the seed's train model plus the four motor lags.

The model is split for the integrator into a constant linear part and a small
nonlinear part:

    dx/dt = A x + B_u T* + b(beta) + B_F F_a(x) + n(x)

A holds every spring, damper, inertia, the coupler (3.32) with cos(theta_V) = 1
and the motor-housing force (3.40), which is linear in T_M. F_a are the nine
Polach contact forces (eight locomotive wheels, the wagons' wheels lumped
(3.49)); n(x) holds the small remaining nonlinearities: the coupler's
cos/sin(theta_V) terms in (3.6a), (3.13a), (3.19a) and the Davis resistance
(3.50). Each contact force depends on the state through its slip velocity
s = S x, its reference velocity and its wheel load, all linear in x.

Worn wheels (params.wheel_radius_error e_j: wheelset j rolls on r_j = r (1 + e_j)).
The wheel and gear angles of wheelset j are then taken as phi = (1 + e_j) theta for
theta_L, theta_R, theta_G (the motor's theta_M stays as it is): with theta = T phi the
equations M q'' + C q' + K q = f become (T M T) q'' + (T C T) q' + (T K T) q = T f, an
exact change of coordinates, in which the contact acts through the nominal r (its
torque -r_j F on theta_L is -r F on phi_L) and the slip velocity is r phi_L' - v (=
r_j theta_L' - v). So S, the truth's wheel surface speed r phi' and every sensor keep
their form, the motor encoder reads the true theta_M', and the gear mesh sees R / (1 + e_j).
A zero error leaves every matrix as it was.

The contact forces and n(x) are compiled kernels (loco_core.jit); the integrator calls
them on its per-period path and TrainModel's methods are thin wrappers around them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from loco_core import AXLES
from loco_core.jit import kernel
from loco_core.params import LocoParameters
from loco_core.polach import PolachCurve, coefficient_and_slope_kernel, curves, reference_velocity_kernel
from loco_core.scenario import AdhesionValue, adhesion_level
from loco_core.suspension import COORDINATES, INDEX, VERTICAL_PITCH, locomotive_matrices, primary_vertical_elements

N_Q = len(COORDINATES)  # 29
N_STATES = 2 * N_Q + 3 + 4  # 65
V_WAG, X_WAG, W_WAG = 2 * N_Q, 2 * N_Q + 1, 2 * N_Q + 2
TORQUE = slice(2 * N_Q + 3, 2 * N_Q + 7)
N_CONTACTS = 9  # L11, R11, L12, R12, L21, R21, L22, R22, wagons

DAVIS_V_SIGN = 0.01
"""m/s: the Davis resistance opposes motion through tanh(v / DAVIS_V_SIGN), so a train at rest feels none."""

# Layout of TrainModel.observe @ x: slip velocities, reference velocities, F_N rows of (3.44), coupler force.
SLIP, REFERENCE, NORMAL, COUPLER = 0, N_CONTACTS, 2 * N_CONTACTS, 2 * N_CONTACTS + 4
# Layout of TrainModel.constants, the scalars the kernels below take.
UNSPRUNG_WEIGHT, WAGON_WHEELS, INV_M_V, INV_I_V, INV_M_WAG, H_C, L_C, M_WAG, WAGON_AXLES, K_A, K_AD = range(11)
# Layout of TrainModel.nonlinear_rows. State indices reach the kernels as arguments, not globals: numba
# freezes globals into the cached machine code, which would miss a change of loco_core.suspension's order.
ROW_THETA_V, ROW_VX_V, ROW_VZ_V, ROW_VTHETA_V, ROW_V_WAG = range(5)


@kernel
def davis_kernel(v_wagons: float, constants: NDArray[np.float64]) -> float:
    """F_r of (3.50), N (see TrainModel.davis_resistance)."""
    m_w, n_axles = constants[M_WAG], constants[WAGON_AXLES]
    m_a = m_w / n_axles
    v_kmh = 3.6 * v_wagons
    per_tonne = 2.943 + 89000.0 / m_a + 0.0305 * abs(v_kmh) + 1718.0 * constants[K_AD] * v_kmh**2 / (m_a * n_axles)
    resistance: float = m_w / 1000.0 * constants[K_A] * per_tonne * math.tanh(v_wagons / DAVIS_V_SIGN)
    return resistance


@kernel
def normal_force_kernel(
    observed: NDArray[np.float64], axle: int, cos_b: float, constants: NDArray[np.float64]
) -> float:
    """F_N of wheelset `axle` (3.44), N, from observed = TrainModel.observe @ x."""
    normal: float = observed[NORMAL + axle] + constants[UNSPRUNG_WEIGHT] * cos_b
    return normal


@kernel
def contacts_kernel(
    observed: NDArray[np.float64],
    cos_b: float,
    wagon_load: float,
    constants: NDArray[np.float64],
    curve: NDArray[np.float64],
    forces: NDArray[np.float64],
    slope: NDArray[np.float64],
) -> None:
    """The nine contact forces (N) into `forces`, their slopes d F / d s, d F / d v (N s/m) into `slope` (18).

    observed = TrainModel.observe @ x; wagon_load is Q_W (3.48a); curve the level's PolachCurve.constants.
    """
    for k in range(N_CONTACTS):
        if k < N_CONTACTS - 1:
            load = 0.5 * normal_force_kernel(observed, k // 2, cos_b, constants)  # (3.46a) Q = F_N / 2 per wheel
            scale = load  # (3.47) F = mu Q per wheel
        else:
            load = wagon_load
            scale = load * constants[WAGON_WHEELS]  # (3.49) F_aW = n_W Q_W mu_W
        if scale < 0.0:
            scale = 0.0  # a lifted wheel carries no force
        v = observed[REFERENCE + k]
        v_ref = reference_velocity_kernel(v)
        mu, d_slip, d_ref = coefficient_and_slope_kernel(curve, load, observed[SLIP + k], v_ref)
        forces[k] = mu * scale
        slope[k] = d_slip * scale
        slope[N_CONTACTS + k] = d_ref * (v / v_ref) * scale  # through v_ref = sqrt(v^2 + V_REG^2)


@kernel
def nonlinear_kernel(
    f: NDArray[np.float64],
    x: NDArray[np.float64],
    coupler_force: float,
    constants: NDArray[np.float64],
    rows: NDArray[np.int64],
) -> None:
    """f += n(x): the coupler's cos/sin(theta_V) remainders and the Davis resistance, as accelerations."""
    theta = x[rows[ROW_THETA_V]]
    cos_m1 = math.cos(theta) - 1.0
    sin_t = math.sin(theta)
    f[rows[ROW_VX_V]] -= coupler_force * cos_m1 * constants[INV_M_V]  # (3.6a)
    f[rows[ROW_VZ_V]] -= coupler_force * sin_t * constants[INV_M_V]  # (3.13a)
    pitch_arm = constants[H_C] * cos_m1 + constants[L_C] * sin_t
    f[rows[ROW_VTHETA_V]] -= pitch_arm * coupler_force * constants[INV_I_V]  # (3.19a)
    v_wag = rows[ROW_V_WAG]
    f[v_wag] -= davis_kernel(x[v_wag], constants) * constants[INV_M_WAG]  # (3.31a)


def q_index(name: str) -> int:
    return INDEX[name]


def v_index(name: str) -> int:
    return N_Q + INDEX[name]


@dataclass(frozen=True)
class Environment:
    """What the track imposes at a given moment: rail angle (rad, uphill positive) and adhesion: a level name, a
    condition or explicit Polach parameters (loco_core.scenario.AdhesionValue)."""

    rail_angle: float
    level: AdhesionValue


class TrainModel:
    """Matrices and force functions of the train; immutable after construction (but for curve()'s memo)."""

    def __init__(self, params: LocoParameters):
        self.params = params
        self.radius_scale = 1.0 + np.asarray(params.wheel_radius_error, dtype=float)  # r_j / r
        self.curves: dict[str, PolachCurve] = curves(params)
        self._curves: dict[AdhesionValue, PolachCurve] = {name: curve for name, curve in self.curves.items()}
        self._build_linear()
        self._build_contacts()
        w, rr = params.wagons, params.rolling_resistance
        self.constants = np.array(
            [
                self.unsprung_weight,
                w.n_wheels,
                1.0 / params.masses.m_V,
                1.0 / params.inertias.I_V,
                1.0 / w.m_W,
                params.geometry.H_C,
                params.geometry.L_C,
                w.m_W,
                w.n_axles,
                rr.K_a,
                rr.k_ad,
            ]
        )
        self.nonlinear_rows = np.array([q_index("theta_V"), v_index("x_V"), v_index("z_V"), v_index("theta_V"), V_WAG])

    # ----------------------------------------------------------------- linear part
    def _build_linear(self) -> None:
        p = self.params
        M, C, K = locomotive_matrices(p)
        if np.any(self.radius_scale != 1.0):  # worn wheels: the scaled coordinates of the docstring
            t = np.ones(N_Q)
            for a, axle in enumerate(AXLES):
                for angle in ("theta_L", "theta_R", "theta_G"):
                    t[q_index(f"{angle}{axle}")] = 1.0 / self.radius_scale[a]
            M, C, K = (t[:, None] * X * t[None, :] for X in (M, C, K))
        m_inv = 1.0 / np.diag(M)
        self.mass_vector = np.diag(M).copy()
        A = np.zeros((N_STATES, N_STATES))
        A[:N_Q, N_Q : 2 * N_Q] = np.eye(N_Q)
        A[N_Q : 2 * N_Q, :N_Q] = -m_inv[:, None] * K
        A[N_Q : 2 * N_Q, N_Q : 2 * N_Q] = -m_inv[:, None] * C

        w, g = p.wagons, p.geometry
        # Coupler (3.32) F_C = k_C (x_V - x_Wag) + c_C (v_V - v_Wag): linear part with cos(theta_V) = 1
        self.coupler_row = np.zeros(N_STATES)
        self.coupler_row[q_index("x_V")] = w.k_C
        self.coupler_row[X_WAG] = -w.k_C
        self.coupler_row[v_index("x_V")] = w.c_C
        self.coupler_row[V_WAG] = -w.c_C
        A[v_index("x_V")] -= self.coupler_row / p.masses.m_V  # (3.6a)
        A[v_index("theta_V")] -= g.H_C * self.coupler_row / p.inertias.I_V  # (3.19a)
        A[V_WAG] += self.coupler_row / w.m_W  # (3.31a)
        A[X_WAG, V_WAG] = 1.0

        # Motor housing to bogie force (3.40): F_MB = T_M / (L_MP + L_MW) - L_MW/(L_MP + L_MW) F_gMH cos(beta);
        # with motor_housing_reaction "geared" the housing reacts R T_M (factor k = R; "seed": k = 1, the seed's text)
        lever = g.L_MP + g.L_MW
        k = p.housing_reaction_factor
        for a, axle in enumerate(AXLES):
            bogie = axle[0]
            front = 1.0 if axle[1] == "1" else -1.0
            T = TORQUE.start + a
            m_B, I_B = (p.masses.m_B1, p.inertias.I_B1) if bogie == "1" else (p.masses.m_B2, p.inertias.I_B2)
            A[v_index(f"z_B{bogie}"), T] -= k / lever / m_B  # (3.13b)
            A[v_index(f"theta_B{bogie}"), T] += front * k * g.L_MB / lever / I_B  # (3.19b)
            A[v_index(f"theta_M{axle}"), T] += 1.0 / p.inertias.I_M  # (3.23c)
            A[T, T] = -1.0 / p.traction.tau_M  # (3.39)
        self.A = A
        self.B_u = np.zeros((N_STATES, 4))
        self.B_u[TORQUE, :] = np.eye(4) / p.traction.tau_M

    def gravity_vector(self, rail_angle: float) -> np.ndarray:
        """b(beta): gravity (3.12), (3.17), (3.31a) and the motor-housing weight share of (3.40)."""
        p = self.params
        m, g_acc = p.masses, p.environment.g
        sin_b, cos_b = math.sin(rail_angle), math.cos(rail_angle)
        b = np.zeros(N_STATES)
        for name in ("x_V", "x_B1", "x_W11", "x_W12", "x_B2", "x_W21", "x_W22"):
            b[v_index(name)] = -g_acc * sin_b
        for name in ("z_V", "z_B1", "z_B2"):
            b[v_index(name)] = g_acc * cos_b
        lever = p.geometry.L_MP + p.geometry.L_MW
        housing = p.geometry.L_MW / lever * m.m_MH * g_acc * cos_b  # -F_MB at zero torque, each axle
        for bogie, m_B in (("1", m.m_B1), ("2", m.m_B2)):
            b[v_index(f"z_B{bogie}")] += 2.0 * housing / m_B
            # L_MB F_MBi1 - L_MB F_MBi2: the two weight shares cancel in pitch
        b[V_WAG] = -g_acc * sin_b
        return b

    # ------------------------------------------------------------------ contacts
    def _build_contacts(self) -> None:
        p = self.params
        r = p.geometry.r
        S = np.zeros((N_CONTACTS, N_STATES))  # slip velocity s = S x
        V = np.zeros((N_CONTACTS, N_STATES))  # reference velocity (the wheelset's, (3.46c))
        B_F = np.zeros((N_STATES, N_CONTACTS))  # where each contact force acts
        for a, axle in enumerate(AXLES):
            for side, angle in ((0, "theta_L"), (1, "theta_R")):
                c = 2 * a + side
                S[c, v_index(f"{angle}{axle}")] = r
                S[c, v_index(f"x_W{axle}")] = -1.0
                V[c, v_index(f"x_W{axle}")] = 1.0
                B_F[v_index(f"x_W{axle}"), c] = 1.0 / p.masses.m_W  # (3.6c)
                B_F[v_index(f"{angle}{axle}"), c] = -r / self.mass_vector[q_index(f"{angle}{axle}")]  # (3.23a,b)
        w = p.wagons
        S[8, W_WAG] = w.r_W
        S[8, V_WAG] = -1.0
        V[8, V_WAG] = 1.0
        B_F[V_WAG, 8] = 1.0 / w.m_W  # (3.31a)
        B_F[W_WAG, 8] = -w.r_W / w.I_W  # (3.31b)
        self.S, self.V, self.B_F = S, V, B_F

        # Normal forces (3.44): F_N = F_P + k T_M / (L_MP + L_MW) + (L_MP/(L_MP+L_MW) m_MH g + m_WW g) cos(beta)
        N = np.zeros((4, N_STATES))
        lever = p.geometry.L_MP + p.geometry.L_MW
        for a, e in enumerate(primary_vertical_elements(p)):
            for name, coefficient in e.deflection.items():
                N[a, q_index(name)] += e.k * coefficient
                N[a, v_index(name)] += e.c * coefficient
            N[a, TORQUE.start + a] = p.housing_reaction_factor / lever  # k T_M / (L_MP + L_MW), k of (3.40)
        self.normal_rows = N
        self.unsprung_weight = (p.geometry.L_MP / lever * p.masses.m_MH + p.masses.m_WW) * p.environment.g
        # One stacked matrix gives every linear quantity the forces need in one product.
        self.observe = np.vstack([S, V, N, self.coupler_row[None, :]])

    def normal_forces(self, x: np.ndarray, rail_angle: float) -> np.ndarray:
        """F_Nij (3.44) for the four wheelsets, N."""
        forces: np.ndarray = self.normal_rows @ x + self.unsprung_weight * math.cos(rail_angle)
        return forces

    def wagon_wheel_load(self, rail_angle: float) -> float:
        """Q_W of (3.48a)."""
        w = self.params.wagons
        return w.m_W * self.params.environment.g * math.cos(rail_angle) / w.n_wheels

    def davis_resistance(self, v_wagons: float) -> float:
        """F_r of (3.50), N. The formula's coefficients are those of the SI form of the Modified
        Davis equation, whose speed unit is km/h (0.0305 = 0.01 lb/ton/mph in N/t per km/h)."""
        return float(davis_kernel(float(v_wagons), self.constants))

    # -------------------------------------------------------------- static state
    def initial_state(self, velocity: float, env: Environment) -> np.ndarray:
        """Rolling without slip at `velocity`, zero torque, vertical and pitch at static equilibrium.

        The longitudinal and rotational deflections are zero: with gravity alone
        every body has the same acceleration g sin(beta), so no internal force
        is needed. The vertical/pitch deflections solve K_vp q_vp = f_vp (3.13), (3.19).
        """
        p = self.params
        x = np.zeros(N_STATES)
        for name in COORDINATES:
            if name.startswith("x_"):
                x[v_index(name)] = velocity
            elif name.startswith(("theta_L", "theta_R")):
                x[v_index(name)] = velocity / p.geometry.r
            elif name.startswith("theta_G"):
                x[v_index(name)] = velocity / p.geometry.r
            elif name.startswith("theta_M"):
                x[v_index(name)] = velocity / p.geometry.r * p.traction.R / self.radius_scale[AXLES.index(name[-2:])]
        x[V_WAG] = velocity
        x[W_WAG] = velocity / p.wagons.r_W
        vp = [q_index(name) for name in VERTICAL_PITCH]
        accel_rows = [N_Q + i for i in vp]
        stiffness = -self.A[np.ix_(accel_rows, vp)]
        x[vp] = np.linalg.solve(stiffness, self.gravity_vector(env.rail_angle)[accel_rows])
        return x

    def curve(self, level: AdhesionValue) -> PolachCurve:
        """The PolachCurve of an adhesion value: a named level's, or one built (once) for a condition or explicit
        parameters (loco_core.scenario.adhesion_level against params.adhesion_levels)."""
        curve = self._curves.get(level)
        if curve is None:
            curve = self._curves[level] = PolachCurve(
                self.params.polach, adhesion_level(level, self.params.adhesion_levels)
            )
        return curve

    # ------------------------------------------------------------------ dynamics
    def contact_forces(
        self, observed: np.ndarray, env: Environment, with_slope: bool
    ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """The nine contact forces (N) and, optionally, their slopes, from `observed` = self.observe @ x.

        The slopes (18) are d F / d s (N s/m) and d F / d v (N s/m): with s = S x and
        v = V x, the forces' Jacobian is B_F [diag(first 9) S + diag(last 9) V].
        """
        forces, slope = np.empty(N_CONTACTS), np.empty(2 * N_CONTACTS)
        contacts_kernel(
            np.ascontiguousarray(observed, dtype=float),
            math.cos(env.rail_angle),
            self.wagon_wheel_load(env.rail_angle),
            self.constants,
            self.curve(env.level).constants,
            forces,
            slope,
        )
        return forces, (slope if with_slope else None)

    def add_nonlinear_terms(self, f: np.ndarray, x: np.ndarray, coupler_force: float) -> None:
        """f += n(x): the coupler's cos/sin(theta_V) remainders and the Davis resistance, as accelerations."""
        nonlinear_kernel(
            f, np.ascontiguousarray(x, dtype=float), float(coupler_force), self.constants, self.nonlinear_rows
        )

    def derivative(
        self, x: np.ndarray, torque_command: np.ndarray, env: Environment, gravity: np.ndarray | None = None
    ) -> np.ndarray:
        """dx/dt, for reference solvers and tests (the integrator uses the split form)."""
        if gravity is None:
            gravity = self.gravity_vector(env.rail_angle)
        observed = self.observe @ x
        forces, _ = self.contact_forces(observed, env, with_slope=False)
        f: np.ndarray = self.A @ x + self.B_u @ torque_command + gravity + self.B_F @ forces
        self.add_nonlinear_terms(f, x, observed[COUPLER])
        return f
