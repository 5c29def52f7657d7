"""The slip controller of seed Chapter 5 and the baselines, one `step` per PCC period.

    ctrl = make_controller(params, dt, ControllerConfig(kind="seed"))
    cmd = ctrl.step(estimate, motor_velocity, motor_torque, notch)   # -> TorqueCommand

Per axle order [11, 12, 21, 22]; wheelset 22 (index 3) is the reference wheelset.

'seed' / 'pi_constant' / 'pi_single_curve' / 'robust' (class SlipController), per period:
 1. T*_ij from the notch and each motor's own speed, (2.1)-(2.3), (3.38).
 2. lambda_R from the rear wheelset's estimates: Algorithm 1 + pseudo-static table
    times the level's scale ('seed'), one table ('pi_single_curve') or a constant.
 3. T_react from the PI of Fig 5.3 (pi_slip.py); T_22 = T*_22 - T_react (Fig 2.6).
 4. T_ij (ij = 11, 12, 21) = clip(T_22 + K_P (omega_22 - omega_ij) - K_D D omega_ij, 0, T*_ij)
    (Fig 5.1, speed_differential.py). The feed-forward is the torque commanded to
    wheelset 22 this period (T_Mref = T of Fig 2.6; `feedforward="measured"` uses
    the drive's applied-torque feedback instead).

'robust' (SlipController with RobustSettings; issue 14, evidence in docs/controller.md): the
seed's steps 1-4 with three changes:
 a. lambda_R = reference_margin x scale[level] x lambda_peak (step 2; default margin 0.7).
 b. T* is replaced by a ceiling T_c that follows T* down at once and up at most at
    T_Mmax / ceiling_rise_time_s (steps 3-4: the PI's upper limit, T_22 = T_c - T_react, the PD's clip).
 c. anti-windup against the notch ceiling: while T_react > 0, a rise of T_c shifts T_react and the
    PI integrator by the same amount, so T_22 stays where the slip loop had it.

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
 * notch non-finite: the last valid notch (0 at first); clipped to 0..8.
Finally every axle is clipped to [0, T*] and any residual NaN replaced by 0.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal, Mapping

import numpy as np

from loco_core.errors import ConfigError
from loco_core.params import LocoParameters
from loco_core.scenario import Scenario
from loco_core.signals import (FAULT_ESTIMATE_INVALID, FAULT_ESTIMATE_STALE, FAULT_INPUT_NAN, FAULT_NONE, LEVEL_CODES,
                               MODE_FALLBACK, MODE_SLIP_CONTROL, MODE_TRACTIVE_EFFORT, STATUS_IMU_INVALID,
                               STATUS_MOTOR_INVALID, STATUS_NOT_CONVERGED, STATUS_RADAR_INVALID, STATUS_RADAR_STALE,
                               Estimate, TorqueCommand)
from loco_core.traction import NOTCH_MAX, max_motor_torque, torque_setpoint
from loco_slip_control.pi_slip import PIGains, PISlipController
from loco_slip_control.reference import ReferenceTables, SlipRatioReference, cached_reference_tables
from loco_slip_control.speed_differential import SpeedDifferentialPD

REAR = 3
FRONT = slice(0, 3)
ControllerKind = Literal["seed", "none", "rule_based", "pi_constant", "pi_single_curve", "robust"]
KINDS = ("seed", "none", "rule_based", "pi_constant", "pi_single_curve", "robust")
SLIP_KINDS = ("seed", "pi_constant", "pi_single_curve", "robust")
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
    """The choices of kind 'robust' (issue 14; evidence in docs/controller.md).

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
    """

    reference_margin: float = 0.7
    ceiling_rise_time_s: float | None = 0.5
    hold_on_ceiling_rise: bool = True

    def __post_init__(self) -> None:
        if not (isinstance(self.reference_margin, (int, float)) and math.isfinite(self.reference_margin)
                and 0.0 < self.reference_margin <= 2.0):
            raise ValueError(f"robust.reference_margin: must be in (0, 2], got {self.reference_margin!r}")
        if self.ceiling_rise_time_s is not None and not (
                isinstance(self.ceiling_rise_time_s, (int, float)) and math.isfinite(self.ceiling_rise_time_s)
                and self.ceiling_rise_time_s > 0.0):
            raise ValueError(f"robust.ceiling_rise_time_s: must be a finite number > 0 or null, "
                             f"got {self.ceiling_rise_time_s!r}")
        if not isinstance(self.hold_on_ceiling_rise, bool):
            raise ValueError(f"robust.hold_on_ceiling_rise: must be true or false, got {self.hold_on_ceiling_rise!r}")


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
    robust: the settings of kind 'robust' (RobustSettings; ignored by the other kinds).
    """

    kind: ControllerKind = "seed"
    reference_scale: Mapping[str, float] = field(default_factory=_default_scale)
    constant_slip_ratio: float = 0.025
    single_curve_level: str = "low"
    rule_based: RuleBasedThresholds = field(default_factory=RuleBasedThresholds)
    robust: RobustSettings = field(default_factory=RobustSettings)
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


class _Base:
    """Shared input conditioning: T* per axle with NaN-safe motor speeds and notch."""

    def __init__(self, params: LocoParameters, dt: float):
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
        self.params = params
        self.dt = float(dt)
        self._traction = params.traction
        self._geometry = params.geometry
        self._last_speed = np.zeros(4)
        self._last_notch = 0.0
        self.r_over_R = params.geometry.r / params.traction.R

    def _inputs(self, motor_velocity, notch) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, int]:
        """(omega, finite mask, T*, notch, faults)."""
        faults = FAULT_NONE
        omega = np.asarray(motor_velocity, dtype=float)
        if omega.shape != (4,):
            raise ValueError(f"motor_velocity: expected 4 values (axles 11, 12, 21, 22), got shape {omega.shape}")
        ok = np.isfinite(omega)
        if not ok.all():
            faults |= FAULT_INPUT_NAN
            omega = np.where(ok, omega, self._last_speed)
        self._last_speed = omega
        try:
            n = float(notch)
        except (TypeError, ValueError):
            n = math.nan
        if not math.isfinite(n):
            faults |= FAULT_INPUT_NAN
            n = self._last_notch
        n = min(max(n, 0.0), float(NOTCH_MAX))
        self._last_notch = n
        t_star = torque_setpoint(n, omega, self._traction, self._geometry)
        return omega, ok, t_star, n, faults

    @staticmethod
    def _finish(stamp_ns: int, torque: np.ndarray, t_star: np.ndarray, reaction: float, reference: float,
                level: int, mode: int, faults: int) -> TorqueCommand:
        if not np.isfinite(torque).all():
            faults |= FAULT_INPUT_NAN
            torque = np.nan_to_num(torque, nan=0.0, posinf=0.0, neginf=0.0)
        torque = np.minimum(np.maximum(torque, 0.0), t_star)
        return TorqueCommand(stamp_ns=int(stamp_ns), torque_setpoint=torque,
                             reaction_torque=float(reaction) if math.isfinite(reaction) else 0.0,
                             slip_ratio_reference=float(reference) if math.isfinite(reference) else 0.0,
                             detected_level=int(level), mode=int(mode), fault_flags=int(faults))


class TractiveEffortController(_Base):
    """'none': the tractive-effort curve only, T_ij = T*_ij (2.1)-(2.3)."""

    kind = "none"

    def __init__(self, params: LocoParameters, dt: float, config: ControllerConfig | None = None):
        super().__init__(params, dt)

    def reset(self) -> None:
        self._last_speed[:] = 0.0
        self._last_notch = 0.0

    def step(self, estimate: Estimate, motor_velocity, motor_torque, notch) -> TorqueCommand:
        _, _, t_star, _, faults = self._inputs(motor_velocity, notch)
        return self._finish(estimate.stamp_ns, t_star.copy(), t_star, 0.0, 0.0, LEVEL_CODES["unknown"],
                            MODE_TRACTIVE_EFFORT, faults)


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
        self.th = (config or ControllerConfig(kind="rule_based")).rule_based
        self.invalid_mask = (config or ControllerConfig()).invalid_status_mask
        self.alpha = dt / (self.th.accel_filter_s + dt)
        self.reset()

    def reset(self) -> None:
        self._last_speed[:] = 0.0
        self._last_notch = 0.0
        self.fraction = np.ones(4)
        self._accel = np.zeros(4)
        self._prev_surface = None
        self._since_slip = np.full(4, np.inf)
        self._since_step = np.zeros(4)
        self._slipping = np.zeros(4, dtype=bool)

    def step(self, estimate: Estimate, motor_velocity, motor_torque, notch) -> TorqueCommand:
        omega, ok, t_star, _, faults = self._inputs(motor_velocity, notch)
        th, dt = self.th, self.dt
        surface = self.r_over_R * omega
        if self._prev_surface is None:
            self._prev_surface = surface.copy()
        raw = (surface - self._prev_surface) / dt
        self._accel += self.alpha * (np.where(ok, raw, 0.0) - self._accel)
        self._prev_surface = surface
        v_ref, a_ref = estimate.velocity, estimate.acceleration
        usable = math.isfinite(v_ref) and math.isfinite(a_ref) and not (estimate.status & self.invalid_mask)
        mode = MODE_SLIP_CONTROL
        if not usable:
            faults |= FAULT_ESTIMATE_INVALID
            mode = MODE_FALLBACK
            slowest = int(np.argmin(surface))
            v_ref, a_ref = float(surface[slowest]), float(self._accel[slowest])
        detected = ok & ((surface - v_ref > th.slip_velocity_mps) | (self._accel - a_ref > th.acceleration_mps2))
        onset = detected & ~self._slipping
        f = self.fraction
        f = np.where(onset, np.minimum(f, 1.0 - th.cut_fraction), f)
        f = np.where(detected & ~onset, f - th.cut_rate_per_s * dt, f)
        self._since_slip = np.where(detected, 0.0, self._since_slip + dt)
        recovering = ~detected & (self._since_slip >= th.hold_s) & (f < 1.0)
        self._since_step = np.where(recovering, self._since_step + dt, 0.0)
        stepped = recovering & (self._since_step >= th.step_period_s)
        f = np.where(stepped, f + th.step_fraction, f)
        self._since_step = np.where(stepped, 0.0, self._since_step)
        self.fraction = np.clip(f, th.min_fraction, 1.0)
        self._slipping = detected
        reaction = float(t_star[REAR] * (1.0 - self.fraction[REAR]))
        return self._finish(estimate.stamp_ns, self.fraction * t_star, t_star, reaction, 0.0,
                            LEVEL_CODES["unknown"], mode, faults)


class SlipController(_Base):
    """'seed', 'pi_constant', 'pi_single_curve', 'robust': PI on wheelset 22 + speed-differential PD on the others."""

    def __init__(self, params: LocoParameters, dt: float, config: ControllerConfig | None = None,
                 tables: ReferenceTables | None = None):
        super().__init__(params, dt)
        config = config or ControllerConfig()
        if config.kind not in SLIP_KINDS:
            raise ValueError(f"SlipController runs {', '.join(SLIP_KINDS)}, not {config.kind!r}; use make_controller")
        self.kind = config.kind
        self.config = config
        c = params.controller
        self.tables = tables or cached_reference_tables(params, v_max=config.table_v_max, dv=config.table_dv,
                                                        n_loads=config.table_n_loads)
        mode = {"seed": "adaptive", "pi_constant": "constant", "pi_single_curve": "single_curve",
                "robust": "adaptive"}[config.kind]
        scale = dict(config.reference_scale) if mode == "adaptive" else None
        robust = config.robust if config.kind == "robust" else None
        if robust is not None:
            scale = {name: robust.reference_margin * scale.get(name, 1.0) for name in self.tables.level_names}
        self.robust = robust
        t_max = max_motor_torque(params.traction, params.geometry)
        self._ceiling_rate = (t_max / robust.ceiling_rise_time_s
                              if robust is not None and robust.ceiling_rise_time_s is not None else math.inf)
        self._ceiling = np.zeros(4)
        self.reference = SlipRatioReference(params, self.tables, mode=mode, scale=scale,
                                            constant=config.constant_slip_ratio,
                                            single_level=config.single_curve_level)
        self.pi = PISlipController(PIGains.slow(c), PIGains.fast(c), dt)
        self.pd = SpeedDifferentialPD(c.K_P, c.K_D, c.tau_D, dt, n_axles=3)
        self._level_codes = [LEVEL_CODES[name] for name in self.tables.level_names]
        self._torque = np.zeros(4)

    def reset(self) -> None:
        self._last_speed[:] = 0.0
        self._last_notch = 0.0
        self.pi.reset()
        self.pd.reset()
        self.reference.reset()
        self._ceiling[:] = 0.0

    def step(self, estimate: Estimate, motor_velocity, motor_torque, notch) -> TorqueCommand:
        omega, ok, t_star, _, faults = self._inputs(motor_velocity, notch)
        rise = 0.0
        if self.robust is not None:
            # the rate-limited ceiling T_c: down with T* at once, up at most T_Mmax / ceiling_rise_time_s
            previous = self._ceiling[REAR]
            self._ceiling = np.minimum(t_star, self._ceiling + self._ceiling_rate * self.dt)
            rise = self._ceiling[REAR] - previous
            t_star = self._ceiling.copy()
        v = estimate.velocity
        try:
            lam = float(estimate.slip_ratio[REAR])
            mu = float(estimate.adhesion_coefficient[REAR])
            f_n = float(estimate.normal_force[REAR])
        except (IndexError, TypeError, ValueError):
            lam = mu = f_n = math.nan
        finite = math.isfinite(v) and math.isfinite(lam) and math.isfinite(mu) and math.isfinite(f_n)
        bad_status = estimate.status & self.config.invalid_status_mask
        if estimate.status & STATUS_RADAR_STALE:
            faults |= FAULT_ESTIMATE_STALE
        mode = MODE_SLIP_CONTROL
        if finite and not bad_status:
            lam_r = self.reference.update(mu, f_n, lam, v)
            if rise > 0.0 and self.robust.hold_on_ceiling_rise and self.pi.reaction > 0.0:
                self.pi.shift(rise)   # anti-windup against the notch ceiling: T_22 stays put
            t_react = self.pi.step(lam, lam_r, v, float(t_star[REAR]))
        else:
            faults |= FAULT_INPUT_NAN if not finite else FAULT_ESTIMATE_INVALID
            mode = MODE_FALLBACK
            lam_r = self.reference.reference
            t_react = self.pi.hold(float(t_star[REAR]))
        torque = self._torque
        torque[REAR] = t_star[REAR] - t_react  # Fig 2.6: T = T* - T_react
        feedforward = torque[REAR]
        if self.config.feedforward == "measured":
            measured = float(np.asarray(motor_torque, dtype=float)[REAR])
            if math.isfinite(measured):
                feedforward = measured
        if ok[REAR]:
            for j in range(3):
                if not ok[j]:
                    self.pd.reset(j)
            front = self.pd.step(float(omega[REAR]), omega[FRONT], feedforward, t_star[FRONT])
            torque[FRONT] = np.where(ok[FRONT], front, np.minimum(max(feedforward, 0.0), t_star[FRONT]))
        else:
            self.pd.reset()
            torque[FRONT] = np.minimum(max(feedforward, 0.0), t_star[FRONT])
        level = self._level_codes[self.reference.level] if self.reference.detector else LEVEL_CODES["unknown"]
        return self._finish(estimate.stamp_ns, torque.copy(), t_star, t_react, lam_r, level, mode, faults)


def make_controller(params: LocoParameters, dt: float, config: ControllerConfig | None = None,
                    tables: ReferenceTables | None = None):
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
    values = dict(section)
    if "robust" in values:
        robust = values["robust"]
        fields = {f.name for f in dataclasses.fields(RobustSettings)}
        if not isinstance(robust, Mapping):
            raise ConfigError(f"{source}: controller.robust: expected a mapping, got {robust!r}")
        for key in robust:
            if key not in fields:
                raise ConfigError(f"{source}: controller.robust.{key}: unknown key "
                                  f"(expected one of: {', '.join(sorted(fields))})")
        try:
            values["robust"] = RobustSettings(**robust)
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


def build_controller(scenario: Scenario, params: LocoParameters):
    """The scenario's controller; the offline loop and the controller node both build it here."""
    return make_controller(params, scenario.dt, controller_config(scenario.controller, scenario.source))
