"""The train simulation model of Chapter 3: locomotive (3.2)-(3.30), wagons (3.31)-(3.37), external forces (3.38)-(3.50).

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from loco_core import AXLES
from loco_core.params import LocoParameters
from loco_core.polach import V_REGULARISATION, PolachCurve, curves
from loco_core.suspension import COORDINATES, INDEX, VERTICAL_PITCH, locomotive_matrices, primary_vertical_elements

N_Q = len(COORDINATES)            # 29
N_STATES = 2 * N_Q + 3 + 4        # 65
V_WAG, X_WAG, W_WAG = 2 * N_Q, 2 * N_Q + 1, 2 * N_Q + 2
TORQUE = slice(2 * N_Q + 3, 2 * N_Q + 7)
N_CONTACTS = 9                    # L11, R11, L12, R12, L21, R21, L22, R22, wagons

DAVIS_V_SIGN = 0.01
"""m/s: the Davis resistance opposes motion through tanh(v / DAVIS_V_SIGN), so a train at rest feels none."""


def q_index(name: str) -> int:
    return INDEX[name]


def v_index(name: str) -> int:
    return N_Q + INDEX[name]


@dataclass(frozen=True)
class Environment:
    """What the track imposes at a given moment: rail angle (rad, uphill positive) and adhesion level."""

    rail_angle: float
    level: str


class TrainModel:
    """Matrices and force functions of the train; immutable after construction."""

    def __init__(self, params: LocoParameters):
        self.params = params
        self.radius_scale = 1.0 + np.asarray(params.wheel_radius_error, dtype=float)   # r_j / r
        self.curves: dict[str, PolachCurve] = curves(params)
        self._build_linear()
        self._build_contacts()
        self._theta_V = q_index("theta_V")
        self._vx_V, self._vz_V, self._vtheta_V = v_index("x_V"), v_index("z_V"), v_index("theta_V")
        self._inv_m_V = 1.0 / params.masses.m_V
        self._inv_I_V = 1.0 / params.inertias.I_V
        self._inv_m_wag = 1.0 / params.wagons.m_W
        self._H_C, self._L_C = params.geometry.H_C, params.geometry.L_C
        self._cos_cache: tuple[float, float] = (0.0, 1.0)

    # ----------------------------------------------------------------- linear part
    def _build_linear(self) -> None:
        p = self.params
        M, C, K = locomotive_matrices(p)
        if np.any(self.radius_scale != 1.0):   # worn wheels: the scaled coordinates of the docstring
            t = np.ones(N_Q)
            for a, axle in enumerate(AXLES):
                for angle in ("theta_L", "theta_R", "theta_G"):
                    t[q_index(f"{angle}{axle}")] = 1.0 / self.radius_scale[a]
            M, C, K = (t[:, None] * X * t[None, :] for X in (M, C, K))
        m_inv = 1.0 / np.diag(M)
        self.mass_vector = np.diag(M).copy()
        A = np.zeros((N_STATES, N_STATES))
        A[:N_Q, N_Q:2 * N_Q] = np.eye(N_Q)
        A[N_Q:2 * N_Q, :N_Q] = -m_inv[:, None] * K
        A[N_Q:2 * N_Q, N_Q:2 * N_Q] = -m_inv[:, None] * C

        w, g = p.wagons, p.geometry
        # Coupler (3.32) F_C = k_C (x_V - x_Wag) + c_C (v_V - v_Wag): linear part with cos(theta_V) = 1
        self.coupler_row = np.zeros(N_STATES)
        self.coupler_row[q_index("x_V")] = w.k_C
        self.coupler_row[X_WAG] = -w.k_C
        self.coupler_row[v_index("x_V")] = w.c_C
        self.coupler_row[V_WAG] = -w.c_C
        A[v_index("x_V")] -= self.coupler_row / p.masses.m_V                    # (3.6a)
        A[v_index("theta_V")] -= g.H_C * self.coupler_row / p.inertias.I_V      # (3.19a)
        A[V_WAG] += self.coupler_row / w.m_W                                    # (3.31a)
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
            A[v_index(f"z_B{bogie}"), T] -= k / lever / m_B                       # (3.13b)
            A[v_index(f"theta_B{bogie}"), T] += front * k * g.L_MB / lever / I_B  # (3.19b)
            A[v_index(f"theta_M{axle}"), T] += 1.0 / p.inertias.I_M               # (3.23c)
            A[T, T] = -1.0 / p.traction.tau_M                                     # (3.39)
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
        for bogie, m_B, I_B in (("1", m.m_B1, p.inertias.I_B1), ("2", m.m_B2, p.inertias.I_B2)):
            b[v_index(f"z_B{bogie}")] += 2.0 * housing / m_B
            # L_MB F_MBi1 - L_MB F_MBi2: the two weight shares cancel in pitch
        b[V_WAG] = -g_acc * sin_b
        return b

    # ------------------------------------------------------------------ contacts
    def _build_contacts(self) -> None:
        p = self.params
        r = p.geometry.r
        S = np.zeros((N_CONTACTS, N_STATES))       # slip velocity s = S x
        V = np.zeros((N_CONTACTS, N_STATES))       # reference velocity (the wheelset's, (3.46c))
        B_F = np.zeros((N_STATES, N_CONTACTS))     # where each contact force acts
        for a, axle in enumerate(AXLES):
            for side, angle in ((0, "theta_L"), (1, "theta_R")):
                c = 2 * a + side
                S[c, v_index(f"{angle}{axle}")] = r
                S[c, v_index(f"x_W{axle}")] = -1.0
                V[c, v_index(f"x_W{axle}")] = 1.0
                B_F[v_index(f"x_W{axle}"), c] = 1.0 / p.masses.m_W              # (3.6c)
                B_F[v_index(f"{angle}{axle}"), c] = -r / self.mass_vector[q_index(f"{angle}{axle}")]  # (3.23a,b)
        w = p.wagons
        S[8, W_WAG] = w.r_W
        S[8, V_WAG] = -1.0
        V[8, V_WAG] = 1.0
        B_F[V_WAG, 8] = 1.0 / w.m_W                                               # (3.31a)
        B_F[W_WAG, 8] = -w.r_W / w.I_W                                            # (3.31b)
        self.S, self.V, self.B_F = S, V, B_F

        # Normal forces (3.44): F_N = F_P + k T_M / (L_MP + L_MW) + (L_MP/(L_MP+L_MW) m_MH g + m_WW g) cos(beta)
        N = np.zeros((4, N_STATES))
        lever = p.geometry.L_MP + p.geometry.L_MW
        for a, e in enumerate(primary_vertical_elements(p)):
            for name, coefficient in e.deflection.items():
                N[a, q_index(name)] += e.k * coefficient
                N[a, v_index(name)] += e.c * coefficient
            N[a, TORQUE.start + a] = p.housing_reaction_factor / lever      # k T_M / (L_MP + L_MW), k of (3.40)
        self.normal_rows = N
        self._load_to_force = np.ones(N_CONTACTS)
        self._load_to_force[8] = p.wagons.n_wheels
        self.unsprung_weight = (p.geometry.L_MP / lever * p.masses.m_MH + p.masses.m_WW) * p.environment.g
        # One stacked matrix gives every linear quantity the forces need in one product.
        self.observe = np.vstack([S, V, N, self.coupler_row[None, :]])

    def normal_forces(self, x: np.ndarray, rail_angle: float) -> np.ndarray:
        """F_Nij (3.44) for the four wheelsets, N."""
        return self.normal_rows @ x + self.unsprung_weight * math.cos(rail_angle)

    def wagon_wheel_load(self, rail_angle: float) -> float:
        """Q_W of (3.48a)."""
        w = self.params.wagons
        return w.m_W * self.params.environment.g * math.cos(rail_angle) / w.n_wheels

    def davis_resistance(self, v_wagons: float) -> float:
        """F_r of (3.50), N. The formula's coefficients are those of the SI form of the Modified
        Davis equation, whose speed unit is km/h (0.0305 = 0.01 lb/ton/mph in N/t per km/h)."""
        w, rr = self.params.wagons, self.params.rolling_resistance
        m_a = w.m_W / w.n_axles
        v_kmh = 3.6 * v_wagons
        per_tonne = 2.943 + 89000.0 / m_a + 0.0305 * abs(v_kmh) + 1718.0 * rr.k_ad * v_kmh**2 / (m_a * w.n_axles)
        return w.m_W / 1000.0 * rr.K_a * per_tonne * math.tanh(v_wagons / DAVIS_V_SIGN)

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

    # ------------------------------------------------------------------ dynamics
    def contact_forces(self, observed: np.ndarray, env: Environment, with_slope: bool):
        """The nine contact forces (N) and, optionally, their slopes, from `observed` = self.observe @ x.

        The slopes (18) are d F / d s (N s/m) and d F / d v (N s/m): with s = S x and
        v = V x, the forces' Jacobian is B_F [diag(first 9) S + diag(last 9) V].
        """
        s = observed[0:9]
        v = observed[9:18]
        if self._cos_cache[0] != env.rail_angle:
            self._cos_cache = (env.rail_angle, math.cos(env.rail_angle))
        cos_b = self._cos_cache[1]
        load = np.empty(N_CONTACTS)
        half_normal = 0.5 * (observed[18:22] + self.unsprung_weight * cos_b)
        load[0:8:2] = half_normal       # (3.46a) Q = F_N / 2 per wheel
        load[1:8:2] = half_normal
        load[8] = self.wagon_wheel_load(env.rail_angle)
        v_ref = np.sqrt(v * v + V_REGULARISATION**2)
        scale = load * self._load_to_force    # (3.47) F = mu Q per wheel; (3.49) F_aW = n_W Q_W mu_W
        np.maximum(scale, 0.0, out=scale)     # a lifted wheel carries no force
        curve = self.curves[env.level]
        if with_slope:
            mu, slope, slope_ref = curve.coefficient_and_slope(load, s, v_ref)
            # d F / d x = slope S + slope_ref (v / v_ref) V: both rows enter the integrator's Jacobian
            return mu * scale, np.concatenate([slope * scale, slope_ref * (v / v_ref) * scale])
        return curve.adhesion_coefficient(load, s / v_ref, s) * scale, None

    def add_nonlinear_terms(self, f: np.ndarray, x: np.ndarray, coupler_force: float) -> None:
        """f += n(x): the coupler's cos/sin(theta_V) remainders and the Davis resistance, as accelerations."""
        theta = x[self._theta_V]
        cos_m1 = math.cos(theta) - 1.0
        sin_t = math.sin(theta)
        f[self._vx_V] -= coupler_force * cos_m1 * self._inv_m_V                                   # (3.6a)
        f[self._vz_V] -= coupler_force * sin_t * self._inv_m_V                                    # (3.13a)
        f[self._vtheta_V] -= (self._H_C * cos_m1 + self._L_C * sin_t) * coupler_force * self._inv_I_V  # (3.19a)
        f[V_WAG] -= self.davis_resistance(x[V_WAG]) * self._inv_m_wag                              # (3.31a)

    def derivative(self, x: np.ndarray, torque_command: np.ndarray, env: Environment,
                   gravity: np.ndarray | None = None) -> np.ndarray:
        """dx/dt, for reference solvers and tests (the integrator uses the split form)."""
        if gravity is None:
            gravity = self.gravity_vector(env.rail_angle)
        observed = self.observe @ x
        forces, _ = self.contact_forces(observed, env, with_slope=False)
        f = self.A @ x + self.B_u @ torque_command + gravity + self.B_F @ forces
        self.add_nonlinear_terms(f, x, observed[22])
        return f
