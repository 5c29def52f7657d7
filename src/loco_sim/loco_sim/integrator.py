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
and are taken explicitly), so G = B_F J with J = D_s S + D_v V, D_s = diag(dF/ds),
D_v = diag(dF/dv), has rank 9 and the implicit equation is solved with the
Woodbury identity: with w = x_{n+1} - x_n and u = J w (the linearised change
of the nine contact forces over the step),

    w = r + P u,   (I - D_s X_s - D_v X_v) u = D_s S r + D_v V r,
    r = (Phi - I) x_n + Psi g_n,  P = Psi B_F,  X_s = S P,  X_v = V P,

one 9x9 solve per step and a few matrix-vector products, after one
right-hand-side evaluation. The method is first order in the variation of
the contact forces over a step and exact in everything linear; against Radau
(rtol 1e-8) on a slipping start it stays within 3e-4 m/s at h = 1 ms
(test/sim/test_integrator.py).

The evaluation and the step are compiled kernels (loco_core.jit) over matrices
prepared here, the 9x9 system solved by Gaussian elimination with partial
pivoting; `advance` runs all its steps and evaluations in one kernel call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import NDArray
import scipy.linalg

from loco_core.jit import kernel
from loco_sim.model import (
    COUPLER,
    N_CONTACTS,
    REFERENCE,
    SLIP,
    Environment,
    TrainModel,
    contacts_kernel,
    nonlinear_kernel,
)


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


@kernel
def _matvec_add(matrix_t: NDArray[np.float64], x: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    """out += M @ x, given matrix_t = M.T (C-contiguous).

    Column by column: the inner loop has no reduction, so it vectorises without reassociating
    sums; zero entries of x (most of the nonlinear part) are skipped.
    """
    m = out.size
    for j in range(x.size):
        xj = x[j]
        if xj != 0.0:
            for i in range(m):
                out[i] += matrix_t[j, i] * xj


@kernel
def _solve(a: NDArray[np.float64], b: NDArray[np.float64]) -> bool:
    """b = a^-1 b in place by Gaussian elimination with partial pivoting (a is overwritten); False if singular."""
    n = b.size
    for k in range(n):
        pivot, largest = k, abs(a[k, k])
        for i in range(k + 1, n):
            if abs(a[i, k]) > largest:
                pivot, largest = i, abs(a[i, k])
        if a[pivot, k] == 0.0:
            return False
        if pivot != k:
            for j in range(k, n):
                a[k, j], a[pivot, j] = a[pivot, j], a[k, j]
            b[k], b[pivot] = b[pivot], b[k]
        inverse = 1.0 / a[k, k]
        for i in range(k + 1, n):
            factor = a[i, k] * inverse
            if factor != 0.0:
                for j in range(k + 1, n):
                    a[i, j] -= factor * a[k, j]
                b[i] -= factor * b[k]
    for k in range(n - 1, -1, -1):
        total = b[k]
        for j in range(k + 1, n):
            total -= a[k, j] * b[j]
        b[k] = total / a[k, k]
    return True


# ExponentialIntegrator._operators stacks, as row blocks, the transposed matrices that map into the state
# space (see _matvec_add), so that a kernel takes them as one argument.
@kernel
def _blocks(
    operators: NDArray[np.float64], n: int, m: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The row blocks of `operators`: [Phi - I, Psi]^T (2n rows), A^T (n), P^T = (Psi B_F)^T (m), B_F^T (m), B_u^T."""
    return (
        operators[: 2 * n],
        operators[2 * n : 3 * n],
        operators[3 * n : 3 * n + m],
        operators[3 * n + m : 3 * n + 2 * m],
        operators[3 * n + 2 * m :],
    )


@kernel
def _evaluate(
    x: NDArray[np.float64],
    operators: NDArray[np.float64],
    observe_t: NDArray[np.float64],
    gravity: NDArray[np.float64],
    cos_b: float,
    wagon_load: float,
    constants: NDArray[np.float64],
    rows: NDArray[np.int64],
    curve: NDArray[np.float64],
    linear: NDArray[np.float64],
    observed: NDArray[np.float64],
    forces: NDArray[np.float64],
    slope: NDArray[np.float64],
    f: NDArray[np.float64],
) -> None:
    """linear = A x, observed, the contact forces and slopes, f = dx/dt without B_u T*."""
    _, a_t, _, b_f_t, _ = _blocks(operators, x.size, forces.size)
    linear[:] = 0.0
    _matvec_add(a_t, x, linear)
    observed[:] = 0.0
    _matvec_add(observe_t, x, observed)
    contacts_kernel(observed, cos_b, wagon_load, constants, curve, forces, slope)
    np.add(linear, gravity, f)
    _matvec_add(b_f_t, forces, f)
    nonlinear_kernel(f, x, observed[COUPLER], constants, rows)


@kernel
def _step(
    x: NDArray[np.float64],
    derivative: NDArray[np.float64],
    linear: NDArray[np.float64],
    slope: NDArray[np.float64],
    torque: NDArray[np.float64],
    operators: NDArray[np.float64],
    observe_t: NDArray[np.float64],
    x_sv: NDArray[np.float64],
    x_next: NDArray[np.float64],
) -> bool:
    """x_next = x + r + P u with (I - D_s X_s - D_v X_v) u = D_s S r + D_v V r (module docstring); False if singular."""
    n, m = x.size, x_sv.shape[1]
    propagate_t, _, p_t, _, b_u_t = _blocks(operators, n, m)
    xg = np.empty(2 * n)  # [x_n; g_n]
    xg[:n] = x
    np.subtract(derivative, linear, xg[n:])  # g_n without the command
    _matvec_add(b_u_t, torque, xg[n:])
    r = x_next  # r is built in place of the result
    r[:] = 0.0
    _matvec_add(propagate_t, xg, r)
    observed_r = np.zeros(observe_t.shape[1])  # starts with S r, V r
    _matvec_add(observe_t, r, observed_r)
    u = np.empty(m)
    system = np.empty((m, m))
    for i in range(m):
        d_s, d_v = slope[i], slope[m + i]
        u[i] = d_s * observed_r[SLIP + i] + d_v * observed_r[REFERENCE + i]
        for j in range(m):
            system[i, j] = (1.0 if i == j else 0.0) - d_s * x_sv[i, j] - d_v * x_sv[m + i, j]
    if not _solve(system, u):
        return False
    _matvec_add(p_t, u, r)
    x_next += x
    return True


@kernel
def _advance(
    steps: int,
    x: NDArray[np.float64],
    derivative: NDArray[np.float64],
    linear: NDArray[np.float64],
    slope: NDArray[np.float64],
    torque: NDArray[np.float64],
    operators: NDArray[np.float64],
    observe_t: NDArray[np.float64],
    x_sv: NDArray[np.float64],
    gravity: NDArray[np.float64],
    cos_b: float,
    wagon_load: float,
    constants: NDArray[np.float64],
    rows: NDArray[np.int64],
    curve: NDArray[np.float64],
    x_end: NDArray[np.float64],
    linear_end: NDArray[np.float64],
    observed_end: NDArray[np.float64],
    forces_end: NDArray[np.float64],
    slope_end: NDArray[np.float64],
    f_end: NDArray[np.float64],
) -> bool:
    """`steps` (>= 1) steps from the evaluation at x; the evaluation at the end state into the *_end arrays."""
    for k in range(steps):
        if k > 0:
            x, derivative, linear, slope = x_end.copy(), f_end.copy(), linear_end.copy(), slope_end.copy()
        if not _step(x, derivative, linear, slope, torque, operators, observe_t, x_sv, x_end):
            return False
        _evaluate(
            x_end,
            operators,
            observe_t,
            gravity,
            cos_b,
            wagon_load,
            constants,
            rows,
            curve,
            linear_end,
            observed_end,
            forces_end,
            slope_end,
            f_end,
        )
    return True


_EnvArgs = tuple[NDArray[np.float64], float, float, NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]
"""ExponentialIntegrator._context: b(beta), cos(beta), Q_W, the model's constants and nonlinear rows, the curve's."""

_SINGULAR = "integrator step: singular contact Jacobian update"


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
        P = psi @ model.B_F  # n x 9
        self._x_sv = np.vstack([model.S, model.V]) @ P  # [X_s; X_v], 18 x 9
        self._operators = np.ascontiguousarray(
            np.vstack([(phi - np.eye(n)).T, psi.T, model.A.T, P.T, model.B_F.T, model.B_u.T])
        )  # the blocks of _blocks
        self._observe_t = np.ascontiguousarray(model.observe.T)
        self._env: Environment | None = None
        self._env_args = cast(_EnvArgs, ())  # set by the first _context (no env yet)

    def _context(self, env: Environment) -> _EnvArgs:
        """The kernels' arguments that depend on env or the model: b(beta), cos(beta), Q_W (3.48a), the model's
        constants and nonlinear rows, the level's PolachCurve.constants; rebuilt when env changes."""
        if env is not self._env and env != self._env:
            model, beta = self.model, env.rail_angle
            self._env = env
            self._env_args = (
                model.gravity_vector(beta),
                math.cos(beta),
                model.wagon_wheel_load(beta),
                model.constants,
                model.nonlinear_rows,
                model.curve(env.level).constants,
            )
        return self._env_args

    def _new_evaluation(self, x: np.ndarray) -> Evaluation:
        n = self._n
        return Evaluation(
            x,
            np.empty(self._observe_t.shape[1]),
            np.empty(N_CONTACTS),
            np.empty(2 * N_CONTACTS),
            np.empty(n),
            np.empty(n),
        )

    def evaluate(self, x: np.ndarray, env: Environment) -> Evaluation:
        """dx/dt at x without B_u T*, with the contact forces and their slopes."""
        e = self._new_evaluation(np.ascontiguousarray(x, dtype=float))
        _evaluate(
            e.x,
            self._operators,
            self._observe_t,
            *self._context(env),
            e.linear,
            e.observed,
            e.forces,
            e.slope,
            e.derivative,
        )
        return e

    def step(self, evaluation: Evaluation, torque_command: np.ndarray) -> np.ndarray:
        """One step of length h from evaluation.x; returns the new state."""
        e, x_next = evaluation, np.empty(self._n)
        if not _step(
            e.x,
            e.derivative,
            e.linear,
            e.slope,
            np.asarray(torque_command, dtype=float),
            self._operators,
            self._observe_t,
            self._x_sv,
            x_next,
        ):
            raise FloatingPointError(_SINGULAR)
        return x_next

    def advance(
        self,
        x: np.ndarray,
        torque_command: np.ndarray,
        env: Environment,
        steps: int,
        evaluation: Evaluation | None = None,
        into: Evaluation | None = None,
    ) -> Evaluation:
        """`steps` steps with the command and environment held; returns the evaluation at the end state.

        The same as `steps` times evaluate(step(...)), in one kernel call. The end is written
        into `into` when given (its arrays are overwritten; it must not be `evaluation`), else
        into new arrays.
        """
        if evaluation is None or evaluation.x is not x:
            evaluation = self.evaluate(x, env)
        if steps < 1:
            return evaluation
        e = evaluation
        end = into if into is not None else self._new_evaluation(np.empty(self._n))
        if end.x is e.x:
            raise ValueError("advance: `into` must not be the evaluation it starts from")
        if not _advance(
            steps,
            e.x,
            e.derivative,
            e.linear,
            e.slope,
            np.asarray(torque_command, dtype=float),
            self._operators,
            self._observe_t,
            self._x_sv,
            *self._context(env),
            end.x,
            end.linear,
            end.observed,
            end.forces,
            end.slope,
            end.derivative,
        ):
            raise FloatingPointError(_SINGULAR)
        return end
