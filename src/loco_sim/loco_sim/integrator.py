"""Fixed-step linearly implicit integrator for the train model: the two-stage Rosenbrock W-method ROS2.

Why this scheme. The model is stiff: coupler damping 300e6 N s/m on a 15 t
wagon (eigenvalue ~ -2.5e4 1/s), the secondary dampers, the 561 Hz torsional
mode, and above all the contact slip stiffness, whose eigenvalue on a wheel
grows like 1/v (~ -6e4 1/s at 1 m/s on dry rail). An explicit solver (the
seed's Dormand-Prince) must take steps of ~0.1 ms or less everywhere; an
implicit one can take the PCC period itself. ROS2 (Verwer et al., 1999) is

    (I - gamma h J) k1 = F(y_n)
    (I - gamma h J) k2 = F(y_n + h k1) - 2 k1
    y_{n+1} = y_n + 3/2 h k1 + 1/2 h k2,        gamma = 1 + 1/sqrt(2)

second order for *any* matrix J (a W-method) and L-stable, so the
unresolved 561 Hz mode and the contact stiffness are damped, never amplified.
Two right-hand sides and no Newton iteration per step.

J is the constant linear part A plus the contacts' slip stiffness, which is
the only fast-changing, strongly stiff term: J = A + B_F diag(dF/ds) S, a rank-9
update. With M0 = I - gamma h A factorised once, each step solves with the
Woodbury identity

    (M0 - U D V)^-1 b = z + P D (I - S0 D)^-1 V z,   z = M0^-1 b,

U = gamma h B_F, V = S, P = M0^-1 U, S0 = V P: one 9x9 inverse per step
and a few matrix-vector products. The other state dependencies of the
forces (wheel load, reference velocity, coupler angle, Davis) are slow and
left out of J, which the W-method permits without loss of order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack

from loco_sim.model import N_CONTACTS, Environment, TrainModel

GAMMA = 1.0 + 1.0 / math.sqrt(2.0)


@dataclass(slots=True)
class Evaluation:
    """The right-hand side at a state, without the torque-command term B_u T* (it only drives the motor lags).

    The simulator samples its sensors and truth from this, and the next step
    reuses it as its first stage, so each PCC period costs two evaluations.
    """

    x: np.ndarray
    observed: np.ndarray
    forces: np.ndarray
    slope: np.ndarray
    derivative: np.ndarray


class Ros2Integrator:
    """Advances the train model by fixed steps h with the input and environment held (zero-order hold)."""

    def __init__(self, model: TrainModel, h: float):
        if not h > 0.0:
            raise ValueError(f"step must be > 0 s, got {h}")
        self.model = model
        self.h = h
        n = model.A.shape[0]
        m0_inv = np.linalg.inv(np.eye(n) - GAMMA * h * model.A)
        self._n = n
        # Fused products: [A; observe] x gives the linear part and the force inputs at once,
        # [M0^-1; S M0^-1] b gives z and V z at once.
        self._linear_and_observed = np.vstack([model.A, model.observe])
        self._solve_rows = np.vstack([m0_inv, model.S @ m0_inv])
        self._P = m0_inv @ (GAMMA * h * model.B_F)           # n x 9
        self._S0 = model.S @ self._P                         # 9 x 9
        self._identity = np.eye(N_CONTACTS)
        self._gravity_key: float | None = None
        self._gravity = np.zeros(n)

    def _set_gravity(self, rail_angle: float) -> None:
        if rail_angle != self._gravity_key:
            self._gravity_key = rail_angle
            self._gravity = self.model.gravity_vector(rail_angle)

    def evaluate(self, x: np.ndarray, env: Environment) -> Evaluation:
        """F(x) without B_u T*, with the contact forces and their slip stiffness."""
        self._set_gravity(env.rail_angle)
        return self._evaluate(x, env, with_slope=True)

    def _evaluate(self, x: np.ndarray, env: Environment, with_slope: bool) -> Evaluation:
        model = self.model
        y = self._linear_and_observed @ x
        observed = y[self._n:]
        forces, slope = model.contact_forces(observed, env, with_slope)
        f = y[:self._n]
        f += self._gravity
        f += model.B_F @ forces
        model.add_nonlinear_terms(f, x, observed[22])
        return Evaluation(x, observed, forces, slope, f)

    def step(self, evaluation: Evaluation, torque_command: np.ndarray, env: Environment) -> np.ndarray:
        """One ROS2 step of length h from evaluation.x; returns the new state."""
        h = self.h
        command = self.model.B_u @ torque_command
        x, slope = evaluation.x, evaluation.slope
        # Woodbury: the small system (I - S0 D), D = diag(dF/ds)
        lu, pivots, info = lapack.dgetrf(self._identity - self._S0 * slope)
        if info != 0:
            raise FloatingPointError("ROS2 step: singular contact Jacobian update")
        k1 = self._solve(evaluation.derivative + command, slope, lu, pivots)
        f1 = self._evaluate(x + h * k1, env, with_slope=False).derivative
        f1 += command
        f1 -= 2.0 * k1
        k2 = self._solve(f1, slope, lu, pivots)
        return x + (1.5 * h) * k1 + (0.5 * h) * k2

    def _solve(self, b: np.ndarray, slope: np.ndarray, lu: np.ndarray, pivots: np.ndarray) -> np.ndarray:
        zz = self._solve_rows @ b
        z = zz[:self._n]
        small, _ = lapack.dgetrs(lu, pivots, zz[self._n:])
        z += self._P @ (slope * small)
        return z

    def advance(self, x: np.ndarray, torque_command: np.ndarray, env: Environment, steps: int,
                evaluation: Evaluation | None = None) -> Evaluation:
        """`steps` steps with the command and environment held; returns the evaluation at the end state."""
        self._set_gravity(env.rail_angle)
        if evaluation is None or evaluation.x is not x:
            evaluation = self._evaluate(x, env, with_slope=True)
        for _ in range(steps):
            evaluation = self._evaluate(self.step(evaluation, torque_command, env), env, with_slope=True)
        return evaluation
