"""Fixed-step integrator for the train model: exponential, linearly implicit Euler with a low-rank contact Jacobian.

Why this scheme. The model is stiff: coupler damping 300e6 N s/m on a 15 t
wagon (eigenvalue ~ -2.5e4 1/s), the secondary dampers, and above all the
contact slip stiffness, whose eigenvalue on a wheel grows like 1/v (~ -6e4 1/s
at 1 m/s on dry rail). It is also lightly damped where it matters: the
wheelset's torsional modes at 61, 75 and 561 Hz have physical decay rates of
~0.3 1/s, and the unstable-slip torsional vibration of Fig 3.12 is a slow
growth of those modes. An explicit solver (the seed's Dormand-Prince) needs
steps of ~0.1 ms everywhere; a classical L-stable implicit scheme can take the
1 ms PCC period but damps the torsional modes numerically (Rosenbrock ROS2 at
h = 1 ms: 47 1/s at 61 Hz, 84 1/s at 75 Hz, 100 times the physics).

The model splits as dx/dt = A x + g(x): A (springs, dampers, inertias,
coupler, motor lags) is constant, g (contact forces, gravity, command,
coupler-angle and Davis terms) is the small nonlinear rest. The step

    x_{n+1} = Phi x_n + Psi [g_n + G (x_{n+1} - x_n)],
    Phi = expm(h A),  Psi = int_0^h expm(A s) ds,
    G = B_F (diag(dF/ds) S + diag(dF/dv) V)

propagates the linear part exactly (no numerical damping or phase error of
any mechanical mode) and takes the contact forces linearly implicitly, like
backward Euler, which is L-stable for the contact stiffness however large.
Each contact force depends on the state only through its slip velocity
s = S x and reference velocity v = V x (wheel loads and the rest vary slowly
and are taken explicitly), so G has rank 18 and the implicit equation is
solved with the Woodbury identity: with w = x_{n+1} - x_n,

    w = r + P D c,   (I - S0 D) c = [S; V] r,
    r = (Phi - I) x_n + Psi g_n,  P = Psi [B_F B_F],  S0 = [S; V] P,

one 18x18 LU per step and a few matrix-vector products, after one
right-hand-side evaluation. The method is first order in the variation of
the contact forces over a step and exact in everything linear; against Radau
(rtol 1e-8) on a slipping start it stays within 3e-4 m/s at h = 1 ms
(test/sim/test_integrator.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.linalg import lapack

from loco_sim.model import N_CONTACTS, Environment, TrainModel


@dataclass(slots=True)
class Evaluation:
    """The right-hand side at a state, without the torque-command term B_u T* (it only drives the motor lags).

    The simulator samples its sensors and truth from this, and the next step
    starts from it, so each PCC period costs one evaluation per step.
    """

    x: np.ndarray
    observed: np.ndarray
    forces: np.ndarray
    slope: np.ndarray
    linear: np.ndarray
    derivative: np.ndarray


class ExponentialIntegrator:
    """Advances the train model by fixed steps h with the command and environment held (zero-order hold)."""

    def __init__(self, model: TrainModel, h: float):
        if not h > 0.0:
            raise ValueError(f"step must be > 0 s, got {h}")
        self.model = model
        self.h = h
        n = model.A.shape[0]
        self._n = n
        augmented = np.zeros((2 * n, 2 * n))
        augmented[:n, :n] = model.A * h
        augmented[:n, n:] = np.eye(n) * h
        E = scipy.linalg.expm(augmented)
        phi, psi = E[:n, :n], E[:n, n:]
        self._propagate = np.hstack([phi - np.eye(n), psi])        # [Phi - I, Psi] @ [x; g]
        self._linear_and_observed = np.vstack([model.A, model.observe])
        self._sv = np.vstack([model.S, model.V])                   # 18 x n: slip and reference velocities
        P = psi @ model.B_F
        self._P = np.hstack([P, P])                                # n x 18: one column per slope
        self._S0 = self._sv @ self._P                              # 18 x 18
        self._identity = np.eye(2 * N_CONTACTS)
        self._xg = np.zeros(2 * n)
        self._gravity_key: float | None = None
        self._gravity = np.zeros(n)

    def _set_gravity(self, rail_angle: float) -> None:
        if rail_angle != self._gravity_key:
            self._gravity_key = rail_angle
            self._gravity = self.model.gravity_vector(rail_angle)

    def evaluate(self, x: np.ndarray, env: Environment) -> Evaluation:
        """dx/dt at x without B_u T*, with the contact forces and their slopes."""
        self._set_gravity(env.rail_angle)
        model = self.model
        y = self._linear_and_observed @ x
        linear = y[:self._n]
        observed = y[self._n:]
        forces, slope = model.contact_forces(observed, env, with_slope=True)
        f = linear + self._gravity
        f += model.B_F @ forces
        model.add_nonlinear_terms(f, x, observed[22])
        return Evaluation(x, observed, forces, slope, linear, f)

    def step(self, evaluation: Evaluation, torque_command: np.ndarray) -> np.ndarray:
        """One step of length h from evaluation.x; returns the new state."""
        n, x = self._n, evaluation.x
        xg = self._xg
        xg[:n] = x
        np.subtract(evaluation.derivative, evaluation.linear, out=xg[n:])    # g_n without the command
        xg[n:] += self.model.B_u @ torque_command
        r = self._propagate @ xg
        slope = evaluation.slope
        lu, pivots, info = lapack.dgetrf(self._identity - self._S0 * slope)
        if info != 0:
            raise FloatingPointError("integrator step: singular contact Jacobian update")
        c, _ = lapack.dgetrs(lu, pivots, self._sv @ r)
        r += self._P @ (slope * c)
        return x + r

    def advance(self, x: np.ndarray, torque_command: np.ndarray, env: Environment, steps: int,
                evaluation: Evaluation | None = None) -> Evaluation:
        """`steps` steps with the command and environment held; returns the evaluation at the end state."""
        if evaluation is None or evaluation.x is not x:
            evaluation = self.evaluate(x, env)
        for _ in range(steps):
            evaluation = self.evaluate(self.step(evaluation, torque_command), env)
        return evaluation
