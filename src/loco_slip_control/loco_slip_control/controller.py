"""The slip controller of seed Chapter 5 and the baselines, one `step` per PCC period.

    ctrl = make_controller(params, dt, ControllerConfig(kind="seed"))
    cmd = ctrl.step(estimate, motor_velocity, motor_torque, notch)   # -> TorqueCommand

Per axle order [11, 12, 21, 22]; wheelset 22 (index 3) is the reference wheelset.

Each kind's period is one compiled kernel (loco_core.jit: _slip_step, _rule_based_step, or
_condition for 'none') over small state arrays updated in place; _slip_step calls the kernels
that the reference's, the PI's and the PD's own methods wrap. A controller runs one step in its
constructor (and restores its state), so compilation or the cache load precedes the PCC loop.

'seed' / 'pi_constant' / 'pi_single_curve' / 'robust' (class SlipController), per period:
 1. T*_ij from the notch and each motor's own speed, (2.1)-(2.3), (3.38).
 2. lambda_R from the rear wheelset's estimates: Algorithm 1 + pseudo-static table
    times the level's scale ('seed'), one table ('pi_single_curve') or a constant.
 3. T_react from the PI of Fig 5.3 (pi_slip.py); T_22 = T*_22 - T_react (Fig 2.6).
 4. T_ij (ij = 11, 12, 21) = clip(T_22 + K_P (omega_22 - omega_ij) - K_D D omega_ij, 0, T*_ij)
    (Fig 5.1, speed_differential.py). The feed-forward is the torque commanded to
    wheelset 22 this period (T_Mref = T of Fig 2.6; `feedforward="measured"` uses
    the drive's applied-torque feedback instead).

'robust' (SlipController with RobustSettings; evidence in docs/controller.md): the
seed's steps 1-4 with these changes:
 a. lambda_R = reference_margin x scale[level] x lambda_peak (step 2; default margin 0.7).
 b. T* is replaced by a ceiling T_c that follows T* down at once and up at most at
    T_Mmax / ceiling_rise_time_s (steps 3-4: the PI's upper limit, T_22 = T_c - T_react, the PD's clip).
 c. anti-windup against the notch ceiling: while T_react > 0, a rise of T_c shifts T_react and the
    PI integrator by the same amount, so T_22 stays where the slip loop had it.
 d. the axle guard (the PI on each front axle's own slip, against the reference at its own load), the
    torsional damping, the continuous reference, and the re-adhesion cut: past the estimated peak an
    axle's torque goes at once to readhesion_cut x its estimated load torque (RobustSettings).

'smc', 'mpc' (SlipController with the law LAW_SMC or LAW_MPC; docs/controller.md): kind robust
(RobustSettings: reference, ceiling, axle guard, torsional damping) with the PI on the rear axle and in the
axle guard replaced by the sliding-mode law of smc.py ((2.16)-(2.17); SMCSettings) or the model-predictive
law of mpc.py (MPCSettings). Besides the slip they read the estimated adhesion forces and acceleration
(their equivalent control) and, for mpc, the drive's torque feedback; a non-finite rear adhesion force or
acceleration is an unusable estimate (FAULT_INPUT_NAN, the law's reaction held).

'none' (TractiveEffortController): T_ij = T*_ij.
'rule_based' (RuleBasedController, Section 2.5.3): see its docstring.

Safe fallback (all kinds). The command is always finite and within [0, T*_ij]:
 * estimate unusable: any of velocity, rear slip ratio, adhesion coefficient or
   normal force non-finite, or a status bit in `invalid_status_mask` (radar or IMU
   invalid, motors invalid, not converged): the PI holds its reaction torque
   (clipped to the new T*_22, integrator frozen), the reference and level hold,
   mode = MODE_FALLBACK, FAULT_ESTIMATE_INVALID (or FAULT_INPUT_NAN for non-finite
   values). The speed-differential PD keeps running: it needs only motor speeds.
   STATUS_RADAR_STALE alone sets FAULT_ESTIMATE_STALE but the estimate is used
   (the Kalman filter predicts through a stale radar).
 * non-finite motor speed of an axle: its T* uses the last finite speed (0 at
   first), the PD of that axle resets and commands the feed-forward only; a
   non-finite rear speed makes all front axles feed-forward only. FAULT_INPUT_NAN.
 * notch not finite (FAULT_INPUT_NAN), or outside 0..8 or not a whole number
   (FAULT_INPUT_OUT_OF_RANGE): the last valid notch holds (0 at first). Never clamped: a
   notch of 9 or 255 must not give full traction.
Finally every axle is clipped to [0, T*] and any residual NaN replaced by 0.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal, Mapping, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from loco_core.errors import ConfigError
from loco_core.params import LocoParameters
from loco_core.scenario import Scenario
from loco_core.signals import (
    FAULT_ESTIMATE_INVALID,
    FAULT_ESTIMATE_STALE,
    FAULT_INPUT_NAN,
    FAULT_INPUT_OUT_OF_RANGE,
    FAULT_NONE,
    LEVEL_CODES,
    NOTCH_MIN,
    MODE_FALLBACK,
    MODE_SLIP_CONTROL,
    MODE_TRACTIVE_EFFORT,
    STATUS_IMU_INVALID,
    STATUS_MOTOR_INVALID,
    STATUS_NOT_CONVERGED,
    STATUS_RADAR_INVALID,
    STATUS_RADAR_STALE,
    Estimate,
    TorqueCommand,
    read_only_arrays,
)
from loco_core.jit import kernel
from loco_core.traction import NOTCH_MAX, max_motor_torque, setpoint_kernel, traction_constants
from loco_slip_control.pi_slip import FAST_ACTIVE as PI_FAST_ACTIVE
from loco_slip_control.pi_slip import REACTION as PI_REACTION
from loco_slip_control.pi_slip import PIGains, PISlipController, pi_hold, pi_shift, pi_step
from loco_slip_control.reference import LEVEL as REF_LEVEL
from loco_slip_control.reference import REFERENCE as REF_REFERENCE
from loco_slip_control.reference import (
    ReferenceMode,
    ReferenceTables,
    SlipRatioReference,
    cached_reference_tables,
    expected_mu,
    reference_at_load,
    reference_update,
)
from loco_slip_control.speed_differential import SpeedDifferentialPD, pd_axle, pd_reset
from loco_slip_control.mpc import mpc_hold, mpc_model, mpc_parameters, mpc_state, mpc_step
from loco_slip_control.plant import rigid_body_gain
from loco_slip_control.smc import load_torque, smc_design, smc_hold, smc_parameters, smc_step
from loco_slip_control.smc import STATE_SIZE as SMC_STATE_SIZE

REAR = 3
LEVEL_UNKNOWN = LEVEL_CODES["unknown"]
ControllerKind = Literal["seed", "none", "rule_based", "pi_constant", "pi_single_curve", "robust", "smc", "mpc"]
KINDS = ("seed", "none", "rule_based", "pi_constant", "pi_single_curve", "robust", "smc", "mpc")
SLIP_KINDS = ("seed", "pi_constant", "pi_single_curve", "robust", "smc", "mpc")
ROBUST_BASED = ("robust", "smc", "mpc")
"""The kinds on kind robust's reference adaptation, ceiling, axle guard and torsional damping (RobustSettings)."""
LAW_PI, LAW_SMC, LAW_MPC = range(3)
"""The slip law of a SlipController on the rear axle and in the axle guard: the PI of Fig 5.3, smc.py, mpc.py."""
DEFAULT_INVALID_STATUS = STATUS_RADAR_INVALID | STATUS_IMU_INVALID | STATUS_MOTOR_INVALID | STATUS_NOT_CONVERGED


@dataclass(frozen=True)
class RuleBasedThresholds:
    """Section 2.5.3 thresholds (the seed gives none; chosen for the 8E, documented in docs/controller.md).

    slip_velocity_mps: slip detected when r/R omega_M - v_hat exceeds this (0.5 m/s:
        half the 1 m/s the seed calls unstable under most conditions (5.10a)).
    acceleration_mps2: or when the wheel's surface acceleration exceeds the
        vehicle's by this (1.5 m/s^2, above what adhesion can give the train: mu g ~ 0.5 g
        over ~1/4 of the train's inertia is far below a free wheel's spin-up).
    cut_fraction: immediate torque cut at detection (to 1 - 0.5 of T*).
    cut_rate_per_s: further reduction while slip persists (2 /s of T*).
    min_fraction: lowest torque share (0.1).
    hold_s: time without slip before recovery starts (0.3 s).
    step_fraction, step_period_s: stepwise recovery, +0.05 T* every 0.1 s.
    accel_filter_s: first-order filter on the differentiated wheel speed (0.02 s).
    """

    slip_velocity_mps: float = 0.5
    acceleration_mps2: float = 1.5
    cut_fraction: float = 0.5
    cut_rate_per_s: float = 2.0
    min_fraction: float = 0.1
    hold_s: float = 0.3
    step_fraction: float = 0.05
    step_period_s: float = 0.1
    accel_filter_s: float = 0.02


@dataclass(frozen=True)
class RobustSettings:
    """The choices of kind 'robust' (evidence in docs/controller.md).

    reference_margin: lambda_R = reference_margin x scale[level] x lambda_peak (Algorithm 1 +
        Fig 5.4 as 'seed'), below the estimated peak by the estimator's slip error and wear.
        The Polach curve is flat about its peak: at 0.7 lambda_peak mu is within 1.1 % of
        mu_peak at every level from 2 to 10 m/s, so the margin costs almost no adhesion.
    ceiling_rise_time_s: the torque ceiling T_c used in place of T* (Fig 2.6, the PI's upper
        limit and the PD's) follows T* down at once but up at most at T_Mmax / ceiling_rise_time_s
        (T_Mmax = F_max r / (n_axles R), loco_core.traction.max_motor_torque); None: T_c = T*.
    hold_on_ceiling_rise: anti-windup against the notch ceiling: while a reaction acts
        (T_react > 0), a rise of T_c shifts T_react and the PI's integrator by the same amount
        (PISlipController.shift), so the applied torque stays where the slip loop had it.
    axle_guard: every front axle (11, 12, 21) gets a PI of its own on its own estimated slip
        against lambda_R, the seed's PI of Fig 5.3 with its gains (the wheelsets are alike, so
        G_new (5.19) is each one's plant): T_ij = min(PD output, T_c,ij - T_guard,ij). Below the
        reference the guard's reaction unwinds to 0 and the seed's structure acts alone.
    torsional_damping: active damping of the drive's torsional modes (61 and 75 Hz, seed Section 5.4;
        the limit cycle of docs/controller.md), motor side, N m s/rad; 0: off. Each axle's torque
        gets T_ij -= c tau_M d/dt BP(omega_Mij): BP a band-pass (TORSIONAL_BAND_HZ, Q = 1) of the
        motor speed, and the derivative times tau_M makes up the inverter/motor lag's -90 degrees
        at the modes (G_M = 1/(1 + tau_M s) ~ 1/(tau_M s) there), so the torque that reaches the
        shaft opposes the modal speed, as a damper on the motor would (c = 250: docs/controller.md).
    reference: 'continuous' reads a continuous adhesion condition off the estimated mu-lambda relation
        (loco_slip_control.reference.detect_condition, over interpolated_level's curves) and takes the
        peak of that condition's curve, instead of snapping to the nearest of the four levels as
        Algorithm 1 does ('levels': Algorithm 1, the seed's).
    readhesion_cut: the re-adhesion cut on the PI (kind robust; smc and mpc have it in their equivalent control):
        on any axle whose estimated slip is past its estimated peak (READHESION_LINE x lambda_R / reference_margin),
        T <= readhesion_cut x T_L_hat at once, T_L_hat = (r/R) F_a_hat + a_hat / k the estimated load torque
        (smc.load_torque): below the adhesion torque, so the wheel falls back onto the curve's rising side. The PI's
        reaction and integrator move up together to it (pi_shift), so the PI goes on from the cut and gives the
        torque back below lambda_R as the seed's fast set does. None: off (the PI alone winds down at its own rate).
    readhesion_gate: the cut acts only if the axle's mu_hat = F_a_hat / F_N_hat is at least readhesion_gate x the
        mu the detected curve carries at its slip (reference.expected_mu): a wheel slipping past the peak carries
        about that; one read high by an unknown wear (a smaller wheel) carries far less. 0: no gate.
    guard_own_load: each front axle's guard reference is margin x lambda_peak at that axle's own estimated load
        (reference.reference_at_load, the condition the rear's reference detected), not the rear's: the peak
        slip ratio falls with the load (Fig 5.4's tables are 2-D for that), and under traction the front axles
        carry less. False: the rear's lambda_R for every axle.
    """

    reference_margin: float = 0.7
    ceiling_rise_time_s: float | None = 0.5
    hold_on_ceiling_rise: bool = True
    axle_guard: bool = True
    torsional_damping: float = 250.0
    reference: str = "continuous"
    readhesion_cut: float | None = 0.9
    readhesion_gate: float = 0.8
    guard_own_load: bool = True

    def __post_init__(self) -> None:
        if not (
            isinstance(self.reference_margin, (int, float))
            and math.isfinite(self.reference_margin)
            and 0.0 < self.reference_margin <= 2.0
        ):
            raise ValueError(f"robust.reference_margin: must be in (0, 2], got {self.reference_margin!r}")
        if self.ceiling_rise_time_s is not None and not (
            isinstance(self.ceiling_rise_time_s, (int, float))
            and math.isfinite(self.ceiling_rise_time_s)
            and self.ceiling_rise_time_s > 0.0
        ):
            raise ValueError(
                f"robust.ceiling_rise_time_s: must be a finite number > 0 or null, got {self.ceiling_rise_time_s!r}"
            )
        if not isinstance(self.hold_on_ceiling_rise, bool):
            raise ValueError(f"robust.hold_on_ceiling_rise: must be true or false, got {self.hold_on_ceiling_rise!r}")
        if not isinstance(self.guard_own_load, bool):
            raise ValueError(f"robust.guard_own_load: must be true or false, got {self.guard_own_load!r}")
        if not isinstance(self.axle_guard, bool):
            raise ValueError(f"robust.axle_guard: must be true or false, got {self.axle_guard!r}")
        if self.reference not in ("levels", "continuous"):
            raise ValueError(f"robust.reference: expected levels or continuous, got {self.reference!r}")
        if not (
            isinstance(self.torsional_damping, (int, float))
            and math.isfinite(self.torsional_damping)
            and 0.0 <= self.torsional_damping <= 5000.0
        ):
            raise ValueError(
                f"robust.torsional_damping: must be in [0, 5000] N m s/rad, got {self.torsional_damping!r}"
            )
        if self.readhesion_cut is not None and (
            isinstance(self.readhesion_cut, bool)
            or not isinstance(self.readhesion_cut, (int, float))
            or not math.isfinite(self.readhesion_cut)
            or not 0.0 <= self.readhesion_cut < 1.0
        ):
            raise ValueError(f"robust.readhesion_cut: must be in [0, 1) or null, got {self.readhesion_cut!r}")
        if (
            isinstance(self.readhesion_gate, bool)
            or not isinstance(self.readhesion_gate, (int, float))
            or not math.isfinite(self.readhesion_gate)
            or not 0.0 <= self.readhesion_gate <= 1.0
        ):
            raise ValueError(f"robust.readhesion_gate: must be in [0, 1], got {self.readhesion_gate!r}")


@dataclass(frozen=True)
class SMCSettings:
    """The choices of kind 'smc' (smc.py, derivation in smc.smc_design and docs/controller.md).

    integral: the integral sliding variant (dI/dt = K / tau_I f(sigma): estimates the perturbation the
        equivalent control leaves, so the slip settles on the reference instead of within the layer).
    reaching_time_s: from a slip-velocity error of v_smax = 1 m/s (5.10a) to the boundary layer (default
        the fast PI set's 0.5 s settling time (5.20)).
    damping_ratio: of the boundary layer's linear loop with the motor lag (sets delta).
    adhesion_force_error_N: the bound on the estimator's adhesion force error the switching gain covers
        (default twice the seed's 250 N, Section 4.8).
    slip_resolution_mps: the estimate's slip-velocity noise (1 sigma); delta is at least three of it.
    """

    integral: bool = False
    reaching_time_s: float = 0.5
    damping_ratio: float = 1.0 / math.sqrt(2.0)
    adhesion_force_error_N: float = 500.0
    slip_resolution_mps: float = 0.0025

    def __post_init__(self) -> None:
        if not isinstance(self.integral, bool):
            raise ValueError(f"smc.integral: must be true or false, got {self.integral!r}")
        for name, low, high, closed in (
            ("reaching_time_s", 0.0, 60.0, False),
            ("damping_ratio", 0.0, 2.0, False),
            ("adhesion_force_error_N", 0.0, 1e5, True),
            ("slip_resolution_mps", 0.0, 1.0, True),
        ):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not math.isfinite(value)
                or not (low <= value if closed else low < value)
                or value > high
            ):
                raise ValueError(f"smc.{name}: must be in {'[' if closed else '('}{low:g}, {high:g}], got {value!r}")


@dataclass(frozen=True)
class MPCSettings:
    """The choices of kind 'mpc' (mpc.py, design in its docstring and docs/controller.md).

    horizon: moves of the prediction, PCC periods (with the LQ terminal weight the unconstrained first
        move is the LQ feedback for any horizon; the horizon is how far ahead bounds and rates are seen).
    rate_limit_Nm_per_s: the command's rate limit; None: T_Mmax / tau_M (a full step in the motor's
        own time constant).
    iterations, tolerance: the QP solver's (accelerated projected gradient) cap and stopping change,
        in units of T_Mmax.
    """

    horizon: int = 20
    rate_limit_Nm_per_s: float | None = None
    iterations: int = 30
    tolerance: float = 1e-6

    def __post_init__(self) -> None:
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int) or not 1 <= self.horizon <= 200:
            raise ValueError(f"mpc.horizon: must be a whole number in 1..200, got {self.horizon!r}")
        if self.rate_limit_Nm_per_s is not None and (
            isinstance(self.rate_limit_Nm_per_s, bool)
            or not isinstance(self.rate_limit_Nm_per_s, (int, float))
            or not math.isfinite(self.rate_limit_Nm_per_s)
            or self.rate_limit_Nm_per_s <= 0.0
        ):
            raise ValueError(
                f"mpc.rate_limit_Nm_per_s: must be a finite number > 0 or null, got {self.rate_limit_Nm_per_s!r}"
            )
        if (
            isinstance(self.iterations, bool)
            or not isinstance(self.iterations, int)
            or not 1 <= self.iterations <= 1000
        ):
            raise ValueError(f"mpc.iterations: must be a whole number in 1..1000, got {self.iterations!r}")
        if not (isinstance(self.tolerance, (int, float)) and math.isfinite(self.tolerance) and self.tolerance > 0.0):
            raise ValueError(f"mpc.tolerance: must be a finite number > 0, got {self.tolerance!r}")


SETTINGS_SECTIONS = {"robust": RobustSettings, "smc": SMCSettings, "mpc": MPCSettings}
"""ControllerConfig's settings sections, each a mapping in a scenario's `controller:`."""


def _default_scale() -> dict[str, float]:
    return {"very_low": 1.0, "low": 1.0, "wet": 1.0, "dry": 1.0}


@dataclass(frozen=True)
class ControllerConfig:
    """Which controller, and its few choices (see module docstring).

    reference_scale: lambda_R = scale[level] lambda_peak ('seed' and 'robust'); 1.0 for a level not given.
    constant_slip_ratio: 'pi_constant' reference, default 0.025 = the low-adhesion
        peak near 12 m/s at the static wheel load (Fig 5.4), a mid-run value of Section 5.6.
    single_curve_level: the one pseudo-static curve of 'pi_single_curve' (default
        'low', the poorest condition a designer would plan for besides very low).
    robust: the settings of kind 'robust' (RobustSettings; also those of 'smc' and 'mpc', which run on
        robust's reference adaptation, ceiling, axle guard and torsional damping; ignored by the others).
    smc, mpc: the settings of kinds 'smc' and 'mpc' (SMCSettings, MPCSettings; ignored by the others).
    """

    kind: ControllerKind = "seed"
    reference_scale: Mapping[str, float] = field(default_factory=_default_scale)
    constant_slip_ratio: float = 0.025
    single_curve_level: str = "low"
    rule_based: RuleBasedThresholds = field(default_factory=RuleBasedThresholds)
    robust: RobustSettings = field(default_factory=RobustSettings)
    smc: SMCSettings = field(default_factory=SMCSettings)
    mpc: MPCSettings = field(default_factory=MPCSettings)
    feedforward: Literal["command", "measured"] = "command"
    invalid_status_mask: int = DEFAULT_INVALID_STATUS
    table_v_max: float = 40.0
    table_dv: float = 0.1
    table_n_loads: int = 21

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind: expected one of {', '.join(KINDS)}, got {self.kind!r}")
        for name, value in self.reference_scale.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"reference_scale.{name}: must be a finite number > 0, got {value!r}")
        if not (math.isfinite(self.constant_slip_ratio) and 0.0 < self.constant_slip_ratio < 1.0):
            raise ValueError(f"constant_slip_ratio: must be in (0, 1), got {self.constant_slip_ratio!r}")
        if self.feedforward not in ("command", "measured"):
            raise ValueError(f"feedforward: expected 'command' or 'measured', got {self.feedforward!r}")


# --- compiled per-period kernels (loco_core.jit) ----------------------------------------------

HELD_NOTCH = 4  # _Base._held: the last finite motor speeds [0:4] and the last valid notch [4]


@kernel
def _condition(
    held: NDArray[np.float64],
    traction: NDArray[np.float64],
    omega: NDArray[np.float64],
    notch: float,
    t_star: NDArray[np.float64],
) -> int:
    """T* per axle into t_star from NaN-safe motor speeds and notch (module docstring); returns the fault bits."""
    faults = FAULT_NONE
    for j in range(4):
        if math.isfinite(omega[j]):
            held[j] = omega[j]
        else:
            faults |= FAULT_INPUT_NAN
    if not math.isfinite(notch):
        faults |= FAULT_INPUT_NAN
    elif NOTCH_MIN <= notch <= NOTCH_MAX and notch == math.floor(notch):
        held[HELD_NOTCH] = notch
    else:
        faults |= FAULT_INPUT_OUT_OF_RANGE
    for j in range(4):
        t_star[j] = setpoint_kernel(held[HELD_NOTCH], held[j], traction)
    return faults


@kernel
def _finish(torque: NDArray[np.float64], upper: NDArray[np.float64], faults: int) -> int:
    """Every axle into [0, upper], a non-finite torque to 0 (FAULT_INPUT_NAN); returns the fault bits."""
    for j in range(torque.size):
        t = torque[j]
        if not math.isfinite(t):
            faults |= FAULT_INPUT_NAN
            t = 0.0
        torque[j] = 0.0 if t < 0.0 else (upper[j] if t > upper[j] else t)
    return faults


@kernel
def _finite_or_zero(x: float) -> float:
    return x if math.isfinite(x) else 0.0


# Layout of RuleBasedController.state (rows, one column per axle) and .settings.
FRACTION, ACCEL, PREV_SURFACE, SINCE_SLIP, SINCE_STEP, SLIPPING = range(6)
(
    R_OVER_R,
    DT,
    ALPHA,
    SLIP_VELOCITY,
    ACCELERATION,
    CUT_FRACTION,
    CUT_RATE,
    MIN_FRACTION,
    HOLD,
    STEP_FRACTION,
    STEP_PERIOD,
) = range(11)


@kernel
def _rule_based_step(
    state: NDArray[np.float64],
    settings: NDArray[np.float64],
    held: NDArray[np.float64],
    traction: NDArray[np.float64],
    omega: NDArray[np.float64],
    notch: float,
    v_ref: float,
    a_ref: float,
    usable: bool,
    out: NDArray[np.float64],
) -> tuple[int, int, float]:
    """RuleBasedController.step into out; returns (faults, mode, reaction)."""
    faults = _condition(held, traction, omega, notch, out)  # out: T* until the end
    dt = settings[DT]
    for j in range(4):
        surface = settings[R_OVER_R] * held[j]
        previous = surface if math.isnan(state[PREV_SURFACE, j]) else state[PREV_SURFACE, j]  # NaN: no sample yet
        raw = (surface - previous) / dt if math.isfinite(omega[j]) else 0.0
        state[ACCEL, j] += settings[ALPHA] * (raw - state[ACCEL, j])
        state[PREV_SURFACE, j] = surface
    mode = MODE_SLIP_CONTROL
    if not usable:  # the slowest wheel's surface speed and acceleration as the reference
        faults |= FAULT_ESTIMATE_INVALID
        mode = MODE_FALLBACK
        slowest = 0
        for j in range(1, 4):
            if state[PREV_SURFACE, j] < state[PREV_SURFACE, slowest]:
                slowest = j
        v_ref, a_ref = state[PREV_SURFACE, slowest], state[ACCEL, slowest]
    for j in range(4):
        detected = math.isfinite(omega[j]) and (
            state[PREV_SURFACE, j] - v_ref > settings[SLIP_VELOCITY] or state[ACCEL, j] - a_ref > settings[ACCELERATION]
        )
        onset = detected and state[SLIPPING, j] == 0.0
        f = state[FRACTION, j]
        if onset:
            f = min(f, 1.0 - settings[CUT_FRACTION])
        elif detected:
            f = f - settings[CUT_RATE] * dt
        state[SINCE_SLIP, j] = 0.0 if detected else state[SINCE_SLIP, j] + dt
        recovering = not detected and state[SINCE_SLIP, j] >= settings[HOLD] and f < 1.0
        state[SINCE_STEP, j] = state[SINCE_STEP, j] + dt if recovering else 0.0
        if recovering and state[SINCE_STEP, j] >= settings[STEP_PERIOD]:
            f = f + settings[STEP_FRACTION]
            state[SINCE_STEP, j] = 0.0
        state[FRACTION, j] = min(max(f, settings[MIN_FRACTION]), 1.0)
        state[SLIPPING, j] = 1.0 if detected else 0.0
    reaction = out[REAR] * (1.0 - state[FRACTION, REAR])
    for j in range(4):
        out[j] = state[FRACTION, j] * out[j]  # T_ij = f_ij T*_ij: within [0, T*], nothing to clip
    return faults, mode, reaction


@kernel
def _slip_step(
    omega: NDArray[np.float64],
    notch: float,
    velocity: float,
    slip_ratio: float,
    mu_hat: float,
    normal_force: float,
    status: int,
    measured_torque: float,
    slip_ratios: NDArray[np.float64],
    adhesion_forces: NDArray[np.float64],
    acceleration: float,
    applied: NDArray[np.float64],
    normal_forces: NDArray[np.float64],
    out: NDArray[np.float64],
    held: NDArray[np.float64],
    traction: NDArray[np.float64],
    ceiling: NDArray[np.float64],
    ceiling_step: float,
    hold_on_rise: bool,
    invalid_mask: int,
    reference: NDArray[np.float64],
    ref_mode: int,
    ref_constant: float,
    ref_scale: NDArray[np.float64],
    ref_curves: NDArray[np.float64],
    ref_table: NDArray[np.float64],
    ref_grid: NDArray[np.float64],
    ref_rates: NDArray[np.float64],
    pi: NDArray[np.float64],
    pi_gains: NDArray[np.float64],
    dt: float,
    pd: NDArray[np.float64],
    pd_gains: NDArray[np.float64],
    guard_on: bool,
    guard: NDArray[np.float64],
    damping_gain: float,
    damping: NDArray[np.float64],
    rises: NDArray[np.float64],
    law: int,
    law_work: NDArray[np.float64],
    cut: NDArray[np.float64],
    own_load: bool,
    guard_refs: NDArray[np.float64],
) -> tuple[int, int, int, float, float]:
    """Steps 1-4 of SlipController (module docstring) into out; returns (faults, mode, level, T_react, lambda_R).

    The period's inputs come first (measured_torque: the rear drive's applied torque for
    feedforward="measured", else NaN), then SlipController._fixed: the state arrays, updated in
    place, and the settings. ceiling: T_c, rising at most ceiling_step a period (inf: T_c = T*).
    slip_ratios: every axle's estimated slip ratio, for the axle guard (guard_on; guard: its PI states).
    adhesion_forces, acceleration, applied: every axle's estimated adhesion force, the estimated
    acceleration and every drive's applied torque, for the laws LAW_SMC and LAW_MPC (NaN for LAW_PI).
    law: the slip law on the rear axle and in the guard; pi, pi_gains, guard are its state and parameters
    (for LAW_PI the PI's). rises, law_work: scratch, this period's rise of each axle's ceiling and the law's.
    """
    faults = _condition(held, traction, omega, notch, out)  # out: T* until step 3
    for j in range(4):
        raised = ceiling[j] + ceiling_step
        previous = ceiling[j]
        ceiling[j] = out[j] if out[j] < raised else raised
        rises[j] = ceiling[j] - previous
    rise = rises[REAR]
    finite = (
        math.isfinite(velocity) and math.isfinite(slip_ratio) and math.isfinite(mu_hat) and math.isfinite(normal_force)
    )
    if law != LAW_PI:  # the equivalent control of smc / mpc needs the rear adhesion force and the acceleration
        finite = finite and math.isfinite(adhesion_forces[REAR]) and math.isfinite(acceleration)
    if status & STATUS_RADAR_STALE:
        faults |= FAULT_ESTIMATE_STALE
    mode = MODE_SLIP_CONTROL
    if finite and not status & invalid_mask:
        lam_r = reference_update(
            reference,
            ref_mode,
            ref_constant,
            ref_scale,
            ref_curves,
            ref_table,
            ref_grid,
            ref_rates,
            mu_hat,
            normal_force,
            slip_ratio,
            velocity,
        )
        if law == LAW_PI and rise > 0.0 and hold_on_rise and pi[PI_REACTION] > 0.0:
            pi_shift(pi, rise)  # anti-windup against the notch ceiling: T_22 stays put (smc, mpc: T ignores T_c)
        t_react = _law_step(
            law,
            pi,
            pi_gains,
            dt,
            slip_ratio,
            lam_r,
            velocity,
            ceiling[REAR],
            adhesion_forces[REAR],
            acceleration,
            applied[REAR],
            law_work,
        )
        t_react = _readhesion_cut(
            cut,
            pi,
            t_react,
            slip_ratio,
            lam_r,
            ceiling[REAR],
            adhesion_forces[REAR],
            acceleration,
            normal_force,
            velocity,
            reference,
            ref_mode,
            ref_curves,
        )
    else:
        faults |= FAULT_INPUT_NAN if not finite else FAULT_ESTIMATE_INVALID
        mode = MODE_FALLBACK
        lam_r = reference[REF_REFERENCE]
        t_react = _law_hold(law, pi, ceiling[REAR])
    out[REAR] = ceiling[REAR] - t_react  # Fig 2.6: T = T* - T_react
    feedforward = measured_torque if math.isfinite(measured_torque) else out[REAR]
    feedforward_only = 0.0 if feedforward < 0.0 else feedforward
    rear_ok = math.isfinite(omega[REAR])
    for j in range(3):
        pd_ok = rear_ok and math.isfinite(omega[j])
        if not pd_ok:
            pd_reset(pd, j)
        if rear_ok:  # an axle without a speed still steps on its held speed (restarting its derivative)
            out[j] = pd_axle(pd_gains, pd, j, held[REAR], held[j], feedforward, ceiling[j])
        if not pd_ok:
            out[j] = feedforward_only if feedforward_only < ceiling[j] else ceiling[j]
    if guard_on:
        for j in range(3):  # each front axle's reference at its own estimated load (own_load), else the rear's
            guard_refs[j] = lam_r
            if own_load and mode == MODE_SLIP_CONTROL and math.isfinite(normal_forces[j]):
                lam_j = reference_at_load(
                    reference,
                    ref_mode,
                    ref_constant,
                    ref_scale,
                    ref_curves,
                    ref_table,
                    ref_grid,
                    ref_rates,
                    normal_forces[j],
                    velocity,
                )
                guard_refs[j] = lam_j if math.isfinite(lam_j) else lam_r
        _guard_front_axles(
            guard,
            pi_gains,
            dt,
            slip_ratios,
            guard_refs,
            velocity,
            ceiling,
            rises,
            hold_on_rise,
            mode == MODE_SLIP_CONTROL,
            out,
            law,
            adhesion_forces,
            acceleration,
            applied,
            law_work,
            cut,
            normal_forces,
            reference,
            ref_mode,
            ref_curves,
        )
    if damping_gain > 0.0:
        _damp_torsion(damping, damping_gain, omega, ceiling, out)
    faults = _finish(out, ceiling, faults)
    return faults, mode, int(reference[REF_LEVEL]), _finite_or_zero(t_react), _finite_or_zero(lam_r)


@kernel
def _guard_front_axles(
    guard: NDArray[np.float64],
    pi_gains: NDArray[np.float64],
    dt: float,
    slip_ratios: NDArray[np.float64],
    references: NDArray[np.float64],
    velocity: float,
    ceiling: NDArray[np.float64],
    rises: NDArray[np.float64],
    hold_on_rise: bool,
    usable: bool,
    out: NDArray[np.float64],
    law: int,
    adhesion_forces: NDArray[np.float64],
    acceleration: float,
    applied: NDArray[np.float64],
    law_work: NDArray[np.float64],
    cut: NDArray[np.float64],
    normal_forces: NDArray[np.float64],
    reference: NDArray[np.float64],
    ref_mode: int,
    ref_curves: NDArray[np.float64],
) -> None:
    """Kind robust's axle guard (RobustSettings.axle_guard): T_ij <= T_c,ij - T_guard,ij for ij = 11, 12, 21.

    Each guard is the rear's law (the PI of Fig 5.3 with its gains; for smc and mpc their law) on its
    own axle's slip; with the estimate unusable, or the axle's slip not finite, it holds its reaction
    as the rear's does.
    """
    for j in range(3):
        state = guard[j]
        if usable and math.isfinite(slip_ratios[j]):
            if law == LAW_PI and rises[j] > 0.0 and hold_on_rise and state[PI_REACTION] > 0.0:
                pi_shift(state, rises[j])
            t_guard = _law_step(
                law,
                state,
                pi_gains,
                dt,
                slip_ratios[j],
                references[j],
                velocity,
                ceiling[j],
                adhesion_forces[j],
                acceleration,
                applied[j],
                law_work,
            )
            t_guard = _readhesion_cut(
                cut,
                state,
                t_guard,
                slip_ratios[j],
                references[j],
                ceiling[j],
                adhesion_forces[j],
                acceleration,
                normal_forces[j],
                velocity,
                reference,
                ref_mode,
                ref_curves,
            )
        else:
            t_guard = _law_hold(law, state, ceiling[j])
        limit = ceiling[j] - t_guard
        if out[j] > limit:
            out[j] = limit


# Layout of SlipController._cut (RobustSettings.readhesion_cut): the fraction (< 0: off), the line over lambda_R
# (READHESION_LINE / reference_margin), load_torque's constants and the gate.
READHESION_FRACTION, READHESION_AT, READHESION_WHEEL_PER_MOTOR, READHESION_INV_K, READHESION_GATE = range(5)
READHESION_LINE = 1.0
"""The re-adhesion cut acts beyond this times the estimated peak slip ratio (lambda_R / reference_margin): past the
peak, on the curve's falling side, where the slip runs away unless the torque falls below the adhesion torque."""


@kernel
def _cut_plausible(
    cut: NDArray[np.float64],
    reference: NDArray[np.float64],
    ref_mode: int,
    ref_curves: NDArray[np.float64],
    adhesion_force: float,
    normal_force: float,
    slip_ratio: float,
    velocity: float,
) -> bool:
    """Whether an axle's estimated slip past the line is a slip (RobustSettings.readhesion_gate): its mu_hat =
    F_a_hat / F_N_hat at least gate x the mu the detected curve carries at that slip. A wheel read high by its
    wear carries far less than the curve at its reading; one slipping past the peak carries about the peak."""
    gate: float = cut[READHESION_GATE]
    if gate <= 0.0:
        return True
    expected = expected_mu(reference, ref_mode, ref_curves, normal_force, slip_ratio, velocity)
    if not (math.isfinite(expected) and math.isfinite(adhesion_force) and normal_force > 0.0):
        return True
    return adhesion_force / normal_force >= gate * expected


@kernel
def _readhesion_cut(
    cut: NDArray[np.float64],
    state: NDArray[np.float64],
    t_react: float,
    slip_ratio: float,
    lam_r: float,
    upper: float,
    adhesion_force: float,
    acceleration: float,
    normal_force: float,
    velocity: float,
    reference: NDArray[np.float64],
    ref_mode: int,
    ref_curves: NDArray[np.float64],
) -> float:
    """RobustSettings.readhesion_cut on one axle's PI (state) after its step: while lambda_hat > cut[READHESION_AT] x
    lambda_R (READHESION_LINE x the estimated peak) and the axle carries what the detected curve carries there
    (_cut_plausible), T_react >= T_c - f T_L_hat, T_L_hat = (r/R) F_a_hat + a_hat / k the estimated load torque
    (smc.load_torque). The PI's reaction and integrator move up together (pi_shift), so the PI goes on from the
    cut; returns the reaction. Off (cut[READHESION_FRACTION] < 0) or without a finite load: unchanged."""
    if cut[READHESION_FRACTION] < 0.0 or not slip_ratio > cut[READHESION_AT] * lam_r:
        return t_react
    if not _cut_plausible(cut, reference, ref_mode, ref_curves, adhesion_force, normal_force, slip_ratio, velocity):
        return t_react
    load = load_torque(cut[READHESION_WHEEL_PER_MOTOR], cut[READHESION_INV_K], adhesion_force, acceleration)
    if not math.isfinite(load):
        return t_react
    upper = upper if upper > 0.0 else 0.0
    floor = upper - cut[READHESION_FRACTION] * (load if load > 0.0 else 0.0)
    floor = floor if floor < upper else upper
    if t_react < floor:
        pi_shift(state, floor - t_react)
        return floor
    return t_react


@kernel
def _law_step(
    law: int,
    state: NDArray[np.float64],
    parameters: NDArray[np.float64],
    dt: float,
    slip_ratio: float,
    reference: float,
    velocity: float,
    upper: float,
    adhesion_force: float,
    acceleration: float,
    applied: float,
    work: NDArray[np.float64],
) -> float:
    """One axle's reaction torque in [0, upper] by the slip law `law` (LAW_PI, LAW_SMC, LAW_MPC); slip inputs finite."""
    if law == LAW_SMC:
        return smc_step(state, parameters, dt, slip_ratio, reference, velocity, upper, adhesion_force, acceleration)
    if law == LAW_MPC:
        return mpc_step(
            state, parameters, dt, slip_ratio, reference, velocity, upper, adhesion_force, acceleration, applied, work
        )
    return pi_step(state, parameters, dt, slip_ratio, reference, velocity, upper)


@kernel
def _law_hold(law: int, state: NDArray[np.float64], upper: float) -> float:
    """The law's fallback: its reaction held, clipped to upper."""
    if law == LAW_SMC:
        return smc_hold(state, upper)
    if law == LAW_MPC:
        return mpc_hold(state, upper)
    return pi_hold(state, upper)


TORSIONAL_BAND_HZ = (61.0, 75.0)
TORSIONAL_Q = 2.0
"""The drive's torsional modes (seed Section 5.4; the simulator's five-mass wheelsets): the damping's band."""
# Layout of SlipController._damping's rows (one per axle) and columns: the band-pass's state and coefficients.
BP_Z1, BP_Z2, BP_PREVIOUS, BP_B0, BP_B2, BP_A1, BP_A2, BP_SCALE = range(8)


def peak_biquad(
    f0_hz: float, quality: float, dt: float
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(b, a) of the second-order peaking (band-pass) filter at f0 with -3 dB bandwidth f0 / Q, bilinear
    (Orfanidis, Introduction to Signal Processing, (11.3.6), (11.3.21)); the coefficients of scipy's
    `iirpeak(f0, Q, fs=1/dt)`, without importing scipy.signal (half a second of start-up)."""
    w0 = 2.0 * f0_hz * dt  # as a fraction of the Nyquist frequency
    beta = math.tan(w0 / quality * math.pi / 2.0)
    gain = 1.0 / (1.0 + beta)
    return (1.0 - gain, 0.0, -(1.0 - gain)), (1.0, -2.0 * gain * math.cos(w0 * math.pi), 2.0 * gain - 1.0)


def torsional_damping_state(gain: float, tau_m: float, dt: float) -> NDArray[np.float64]:
    """(4, 8): per axle the band-pass state and its coefficients (a peaking biquad: b1 = 0, b2 = -b0)."""
    f0 = math.sqrt(TORSIONAL_BAND_HZ[0] * TORSIONAL_BAND_HZ[1])
    b, a = peak_biquad(f0, TORSIONAL_Q, dt)
    state = np.zeros((4, 8))
    state[:, BP_B0], state[:, BP_B2], state[:, BP_A1], state[:, BP_A2] = b[0], b[2], a[1], a[2]
    state[:, BP_SCALE] = gain * tau_m / dt  # c tau_M times the difference quotient's 1/dt
    state[:, BP_PREVIOUS] = math.nan  # no band-passed speed yet
    return state


@kernel
def _damp_torsion(
    damping: NDArray[np.float64],
    gain: float,
    omega: NDArray[np.float64],
    ceiling: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:
    """RobustSettings.torsional_damping: T_ij -= c tau_M d/dt BP(omega_Mij) (a band-pass biquad, transposed
    direct form II, then a difference quotient); an axle without a finite speed restarts its filter, and a
    (re)start is in the steady state of the speed it starts at (no start-up transient).

    The term is limited to +-min(T_ij, T_c,ij - T_ij), so that it stays an oscillation about the slip
    loop's torque: one clipped at 0 or at the ceiling on one side only would add torque on average
    (a slip-limited axle at 0 N m would get only the positive half).
    """
    for j in range(4):
        row = damping[j]
        if not math.isfinite(omega[j]):
            row[BP_Z1] = row[BP_Z2] = 0.0
            row[BP_PREVIOUS] = math.nan
            continue
        if not math.isfinite(row[BP_PREVIOUS]):  # (re)start in the steady state of a constant speed: BP = 0
            row[BP_Z1] = row[BP_Z2] = -row[BP_B0] * omega[j]
        bp = row[BP_B0] * omega[j] + row[BP_Z1]
        row[BP_Z1] = -row[BP_A1] * bp + row[BP_Z2]
        row[BP_Z2] = row[BP_B2] * omega[j] - row[BP_A2] * bp
        if math.isfinite(row[BP_PREVIOUS]) and math.isfinite(out[j]):
            room = min(out[j], ceiling[j] - out[j])
            room = room if room > 0.0 else 0.0
            term = row[BP_SCALE] * (bp - row[BP_PREVIOUS])
            out[j] -= min(max(term, -room), room)
        row[BP_PREVIOUS] = bp


# --- the controllers ---------------------------------------------------------------------------


class _Base:
    """Shared input conditioning: T* per axle with NaN-safe motor speeds and notch (kernel _condition)."""

    def __init__(self, params: LocoParameters, dt: float):
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
        self.params = params
        self.dt = float(dt)
        self._traction = traction_constants(params.traction, params.geometry)
        self._held = np.zeros(5)
        self.r_over_R = params.geometry.r / params.traction.R

    def _states(self) -> tuple[np.ndarray, ...]:
        """Every array a step updates."""
        return (self._held,)

    def step(
        self, estimate: Estimate, motor_velocity: ArrayLike, motor_torque: ArrayLike, notch: float
    ) -> TorqueCommand:
        """The period's torque command (each controller's own)."""
        raise NotImplementedError

    def _warm_up(self) -> None:
        """Compile (or load) the step's kernels before the PCC loop, for writable (offline) and read-only
        (a node's) input arrays: a step with each, then the state as it was."""
        saved = [a.copy() for a in self._states()]
        for estimate in (Estimate(stamp_ns=0), read_only_arrays(Estimate(stamp_ns=0))):
            motor = estimate.wheel_surface_velocity  # zeros, writable or read-only as the estimate's
            self.step(estimate, motor, motor, 0.0)
        for state, value in zip(self._states(), saved):
            state[...] = value

    @staticmethod
    def _motor_velocity(motor_velocity: ArrayLike) -> NDArray[np.float64]:
        omega = np.ascontiguousarray(motor_velocity, dtype=float)
        if omega.shape != (4,):
            raise ValueError(f"motor_velocity: expected 4 values (axles 11, 12, 21, 22), got shape {omega.shape}")
        return omega

    @staticmethod
    def _notch(notch: float) -> float:
        try:
            return float(notch)
        except (TypeError, ValueError):
            return math.nan


class TractiveEffortController(_Base):
    """'none': the tractive-effort curve only, T_ij = T*_ij (2.1)-(2.3)."""

    kind = "none"

    def __init__(self, params: LocoParameters, dt: float, config: ControllerConfig | None = None):
        super().__init__(params, dt)
        self._warm_up()

    def reset(self) -> None:
        self._held[:] = 0.0

    def step(
        self, estimate: Estimate, motor_velocity: ArrayLike, motor_torque: ArrayLike, notch: float
    ) -> TorqueCommand:
        t_star = np.empty(4)  # finite and within [0, T*]: nothing to clip
        faults = _condition(
            self._held, self._traction, self._motor_velocity(motor_velocity), self._notch(notch), t_star
        )
        return TorqueCommand(
            stamp_ns=int(estimate.stamp_ns),
            torque_setpoint=t_star,
            detected_level=LEVEL_UNKNOWN,
            mode=MODE_TRACTIVE_EFFORT,
            fault_flags=faults,
        )


class RuleBasedController(_Base):
    """'rule_based' (Section 2.5.3): per-axle thresholds, fast torque cut, stepwise recovery.

    Per axle: slip velocity v_s = r/R omega_M - v_ref and surface acceleration
    a_w = r/R d(omega_M)/dt (backward difference through a first-order filter).
    Slip is detected if v_s > slip_velocity_mps or a_w - a_ref > acceleration_mps2.
    v_ref, a_ref are the estimator's velocity and acceleration; if the estimate is
    unusable, the slowest wheel's surface speed and acceleration (the classic
    reference without a radar). The torque share f starts at 1; on detection
    f <- min(f, 1 - cut_fraction) at once, then decreases at cut_rate_per_s while
    slip persists (floor min_fraction); after hold_s without slip it rises by
    step_fraction every step_period_s back to 1. T_ij = f_ij T*_ij.
    """

    kind = "rule_based"

    def __init__(self, params: LocoParameters, dt: float, config: ControllerConfig | None = None):
        super().__init__(params, dt)
        self.th = th = (config or ControllerConfig(kind="rule_based")).rule_based
        self.invalid_mask = (config or ControllerConfig()).invalid_status_mask
        self.alpha = dt / (th.accel_filter_s + dt)
        self.settings = np.array(
            [
                self.r_over_R,
                self.dt,
                self.alpha,
                th.slip_velocity_mps,
                th.acceleration_mps2,
                th.cut_fraction,
                th.cut_rate_per_s,
                th.min_fraction,
                th.hold_s,
                th.step_fraction,
                th.step_period_s,
            ]
        )
        self.state = np.empty((6, 4))
        self.reset()
        self._warm_up()

    def _states(self) -> tuple[np.ndarray, ...]:
        return self._held, self.state

    def reset(self) -> None:
        self._held[:] = 0.0
        self.state[:] = 0.0
        self.state[FRACTION] = 1.0
        self.state[PREV_SURFACE] = math.nan
        self.state[SINCE_SLIP] = math.inf

    def step(
        self, estimate: Estimate, motor_velocity: ArrayLike, motor_torque: ArrayLike, notch: float
    ) -> TorqueCommand:
        v_ref, a_ref = float(estimate.velocity), float(estimate.acceleration)
        usable = math.isfinite(v_ref) and math.isfinite(a_ref) and not (estimate.status & self.invalid_mask)
        torque = np.empty(4)
        faults, mode, reaction = _rule_based_step(
            self.state,
            self.settings,
            self._held,
            self._traction,
            self._motor_velocity(motor_velocity),
            self._notch(notch),
            v_ref,
            a_ref,
            usable,
            torque,
        )
        return TorqueCommand(
            stamp_ns=int(estimate.stamp_ns),
            torque_setpoint=torque,
            reaction_torque=reaction,
            detected_level=LEVEL_UNKNOWN,
            mode=mode,
            fault_flags=faults,
        )


class SlipController(_Base):
    """'seed', 'pi_constant', 'pi_single_curve', 'robust': PI on wheelset 22 + speed-differential PD on the others.

    One compiled kernel (_slip_step) runs the period over the state arrays of the reference, the PI
    and the PD, through the same kernels their own `update` / `step` methods call.
    """

    def __init__(
        self,
        params: LocoParameters,
        dt: float,
        config: ControllerConfig | None = None,
        tables: ReferenceTables | None = None,
    ):
        super().__init__(params, dt)
        config = config or ControllerConfig()
        if config.kind not in SLIP_KINDS:
            raise ValueError(f"SlipController runs {', '.join(SLIP_KINDS)}, not {config.kind!r}; use make_controller")
        self.kind = config.kind
        self.config = config
        c = params.controller
        self.tables = tables or cached_reference_tables(
            params, v_max=config.table_v_max, dv=config.table_dv, n_loads=config.table_n_loads
        )
        modes: dict[str, ReferenceMode] = {
            "seed": "adaptive",
            "pi_constant": "constant",
            "pi_single_curve": "single_curve",
            "robust": "adaptive",
            "smc": "adaptive",
            "mpc": "adaptive",
        }
        mode = modes[config.kind]
        scale = dict(config.reference_scale) if mode == "adaptive" else None
        robust = config.robust if config.kind in ROBUST_BASED else None
        if robust is not None:
            base = cast(dict[str, float], scale)  # the ROBUST_BASED kinds' mode is 'adaptive': a dict
            scale = {name: robust.reference_margin * base.get(name, 1.0) for name in self.tables.level_names}
        self.robust = robust
        if robust is not None and robust.reference == "continuous":
            mode = "continuous"
        t_max = max_motor_torque(params.traction, params.geometry)
        ceiling_rate = (
            t_max / robust.ceiling_rise_time_s
            if robust is not None and robust.ceiling_rise_time_s is not None
            else math.inf
        )
        self._ceiling = np.zeros(4)  # T_c; with an infinite rate, T*
        self._damping_gain = robust.torsional_damping if robust is not None else 0.0
        self._damping = torsional_damping_state(self._damping_gain, params.traction.tau_M, dt)
        self._damping_initial = self._damping.copy()
        self.reference = SlipRatioReference(
            params,
            self.tables,
            mode=mode,
            scale=scale,
            constant=config.constant_slip_ratio,
            single_level=config.single_curve_level,
            dt=dt,
        )
        self._level_codes = [LEVEL_CODES[name] for name in self.tables.level_names]
        self.pi = PISlipController(PIGains.slow(c), PIGains.fast(c), dt)
        self.law, self._law_state, self._law_parameters, self._guard, self._law_work = _slip_law(
            params, dt, config, self.pi
        )
        self._law_initial = self._law_state.copy()
        self._forces, self._applied = np.zeros(4), np.zeros(4)  # the laws' per-axle inputs, copied in (writable)
        self._normal_forces = np.zeros(4)  # the axle guard's (RobustSettings.guard_own_load)
        self._guard_initial = self._guard.copy()
        cut_on = robust is not None and robust.readhesion_cut is not None and self.law == LAW_PI
        self._cut = np.array(
            [
                robust.readhesion_cut if cut_on and robust is not None else -1.0,
                READHESION_LINE / robust.reference_margin if robust is not None else math.inf,
                params.geometry.r / params.traction.R,
                1.0 / rigid_body_gain(params),
                robust.readhesion_gate if robust is not None else 0.0,
            ]
        )
        self._law_inputs = self.law != LAW_PI or cut_on  # the estimated adhesion forces and acceleration are read
        self._per_axle_loads = robust is not None and (robust.axle_guard and (robust.guard_own_load or cut_on))
        self.pd = SpeedDifferentialPD(c.K_P, c.K_D, c.tau_D, dt, n_axles=3)
        self._measured_feedforward = config.feedforward == "measured"
        # _slip_step's arguments after the period's inputs (the arrays are only ever updated in place)
        self._fixed = (
            self._held,
            self._traction,
            self._ceiling,
            ceiling_rate * self.dt,
            robust is not None and robust.hold_on_ceiling_rise,
            config.invalid_status_mask,
            self.reference.state,
            *self.reference.kernel_args(),
            self._law_state,
            self._law_parameters,
            self.dt,
            self.pd.state,
            self.pd.gains,
            robust is not None and robust.axle_guard,
            self._guard,
            self._damping_gain,
            self._damping,
            np.zeros(4),
            self.law,
            self._law_work,
            self._cut,
            robust is not None and robust.guard_own_load,
            np.zeros(3),
        )
        self._warm_up()

    def _states(self) -> tuple[np.ndarray, ...]:
        return (
            self._held,
            self._ceiling,
            self.reference.state,
            self._law_state,
            self.pd.state,
            self._guard,
            self._damping,
        )

    def reset(self) -> None:
        self._held[:] = 0.0
        self.pi.reset()
        self.pd.reset()
        self.reference.reset()
        self._ceiling[:] = 0.0
        self._law_state[...] = self._law_initial
        self._guard[...] = self._guard_initial
        self._damping[...] = self._damping_initial

    def step(
        self, estimate: Estimate, motor_velocity: ArrayLike, motor_torque: ArrayLike, notch: float
    ) -> TorqueCommand:
        try:
            lam = float(estimate.slip_ratio[REAR])
            mu = float(estimate.adhesion_coefficient[REAR])
            f_n = float(estimate.normal_force[REAR])
            slip_ratios = np.asarray(estimate.slip_ratio, dtype=float)
            if slip_ratios.shape != (4,):
                slip_ratios = _NO_SLIP_RATIOS
        except (IndexError, TypeError, ValueError):
            lam = mu = f_n = math.nan
            slip_ratios = _NO_SLIP_RATIOS
        measured = float(np.asarray(motor_torque, dtype=float)[REAR]) if self._measured_feedforward else math.nan
        if not self._law_inputs:
            forces, acceleration, applied = _NO_SLIP_RATIOS, math.nan, _NO_SLIP_RATIOS
        else:
            forces, acceleration = _per_axle(self._forces, estimate.adhesion_force), _float(estimate.acceleration)
            applied = _per_axle(self._applied, motor_torque) if self.law == LAW_MPC else _NO_SLIP_RATIOS  # mpc's only
        torque = np.empty(4)
        faults, mode, level, reaction, reference = _slip_step(
            self._motor_velocity(motor_velocity),
            self._notch(notch),
            float(estimate.velocity),
            lam,
            mu,
            f_n,
            estimate.status,
            measured,
            slip_ratios,
            forces,
            acceleration,
            applied,
            _per_axle(self._normal_forces, estimate.normal_force) if self._per_axle_loads else _NO_SLIP_RATIOS,
            torque,
            *self._fixed,
        )
        level = self._level_codes[level] if self.reference.mode in ("adaptive", "continuous") else LEVEL_UNKNOWN
        return TorqueCommand(
            stamp_ns=int(estimate.stamp_ns),
            torque_setpoint=torque,
            reaction_torque=reaction,
            slip_ratio_reference=reference,
            detected_level=level,
            mode=mode,
            fault_flags=faults,
        )


_NO_SLIP_RATIOS = np.full(4, math.nan)

Controller = TractiveEffortController | RuleBasedController | SlipController
"""What make_controller builds: step(estimate, motor_velocity, motor_torque, notch) -> TorqueCommand."""


def _per_axle(out: NDArray[np.float64], values: ArrayLike) -> NDArray[np.float64]:
    """out filled with four per-axle floats [11, 12, 21, 22], or with NaN when values are not that (malformed)."""
    try:
        if np.shape(values) != (4,):
            raise ValueError
        out[:] = values
    except (TypeError, ValueError):
        out[:] = math.nan
    return out


def _float(value: float) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _slip_law(
    params: LocoParameters, dt: float, config: ControllerConfig, pi: PISlipController
) -> tuple[int, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(law, rear state, parameters, guard states (3 rows), scratch) of config.kind's slip law (LAW_PI ... LAW_MPC)."""
    if config.kind == "smc":
        s = config.smc
        design = smc_design(
            params,
            integral=s.integral,
            reaching_time_s=s.reaching_time_s,
            damping_ratio=s.damping_ratio,
            adhesion_force_error_N=s.adhesion_force_error_N,
            slip_resolution_mps=s.slip_resolution_mps,
        )
        return (
            LAW_SMC,
            np.zeros(SMC_STATE_SIZE),
            smc_parameters(params, design),
            np.zeros((3, SMC_STATE_SIZE)),
            np.zeros(1),
        )
    if config.kind == "mpc":
        m = config.mpc
        model = mpc_model(params, dt, m.horizon)
        parameters = mpc_parameters(
            params, model, rate_limit=m.rate_limit_Nm_per_s, iterations=m.iterations, tolerance=m.tolerance
        )
        state = mpc_state(m.horizon)
        return LAW_MPC, state, parameters, np.tile(state, (3, 1)), np.zeros(5 * m.horizon)
    guard = np.zeros((3, pi.state.size))  # the axle guard's PI states (pi_slip's layout), one row per front axle
    guard[:, PI_FAST_ACTIVE] = 1.0
    return LAW_PI, pi.state, pi.gains, guard, np.zeros(1)


def make_controller(
    params: LocoParameters, dt: float, config: ControllerConfig | None = None, tables: ReferenceTables | None = None
) -> Controller:
    """The controller of config.kind; all have step(estimate, motor_velocity, motor_torque, notch) -> TorqueCommand."""
    config = config or ControllerConfig()
    if config.kind == "none":
        return TractiveEffortController(params, dt, config)
    if config.kind == "rule_based":
        return RuleBasedController(params, dt, config)
    return SlipController(params, dt, config, tables=tables)


def controller_config(section: Mapping[str, object], source: str) -> ControllerConfig:
    """ControllerConfig from a scenario's `controller:` mapping; a bad key is a one-line ConfigError."""
    names = {f.name for f in dataclasses.fields(ControllerConfig)}
    for key in section:
        if key not in names:
            raise ConfigError(f"{source}: controller.{key}: unknown key (expected one of: {', '.join(sorted(names))})")
    values: dict[str, Any] = dict(section)  # checked by the settings' and ControllerConfig's own validation
    for name, settings in SETTINGS_SECTIONS.items():  # robust, smc, mpc
        if name not in values:
            continue
        given = values[name]
        fields = {f.name for f in dataclasses.fields(settings)}
        if not isinstance(given, Mapping):
            raise ConfigError(f"{source}: controller.{name}: expected a mapping, got {given!r}")
        for key in given:
            if key not in fields:
                raise ConfigError(
                    f"{source}: controller.{name}.{key}: unknown key (expected one of: {', '.join(sorted(fields))})"
                )
        try:
            values[name] = settings(**given)
        except ValueError as error:
            raise ConfigError(f"{source}: controller.{error}") from None
    if "reference_scale" in values:
        scale = {"very_low": 1.0, "low": 1.0, "wet": 1.0, "dry": 1.0}
        scale.update(values["reference_scale"])
        values["reference_scale"] = scale
    try:
        return ControllerConfig(**values)
    except (ValueError, TypeError) as error:
        raise ConfigError(f"{source}: controller.{error}") from None


def build_controller(scenario: Scenario, params: LocoParameters) -> Controller:
    """The scenario's controller; the offline loop and the controller node both build it here."""
    return make_controller(params, scenario.dt, controller_config(scenario.controller, scenario.source))
