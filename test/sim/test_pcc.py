"""The PCC supervisor (loco_sim.pcc): validation, watchdog, fallback ramp, resume, deadlines; no ROS."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from loco_core.params import CONFIG_DIR, load_parameters
from loco_core.traction import max_motor_torque
from loco_sim.pcc import DEFAULT_FALLBACK_RAMP_S, DEFAULT_WATCHDOG_PERIODS, PccConfig, PccSupervisor, command_problem

PERIOD_NS = 1_000_000  # 1 kHz
CEILING = 5000.0
WATCHDOG = 5
RAMP_S = 0.010  # 10 periods
TORQUE = np.array([1000.0, 1100.0, 1200.0, 1300.0])


def supervisor(**policy) -> PccSupervisor:
    policy = {"watchdog_periods": WATCHDOG, "fallback_ramp_s": RAMP_S, **policy}
    return PccSupervisor(PccConfig(period_ns=PERIOD_NS, torque_ceiling_Nm=CEILING, **policy))


def stamp(k: int) -> int:
    return k * PERIOD_NS


def run_periods(pcc: PccSupervisor, commands: dict[int, np.ndarray], periods: int, *, late: set[int] = frozenset()):
    """Lock-step-like periods with deadlines: the command of period k arrives before (or, if late, after) its
    deadline."""
    outcomes = []
    for k in range(periods):
        deadline = stamp(k) + PERIOD_NS
        pcc.sample_sent(stamp(k), stamp(k))
        if k in commands:
            arrival = deadline + 1 if k in late else deadline - PERIOD_NS // 2
            pcc.receive(stamp(k), commands[k], arrival)
        outcomes.append(pcc.close_period(stamp(k), deadline))
    return outcomes


def test_valid_on_time_commands_are_applied_as_they_are():
    pcc = supervisor()
    outcomes = run_periods(pcc, {k: TORQUE * (1 + 0.01 * k) for k in range(20)}, 20)
    for k, outcome in enumerate(outcomes):
        np.testing.assert_array_equal(outcome.torque, TORQUE * (1 + 0.01 * k))
        assert outcome.valid_command and not outcome.fallback
    assert pcc.counters.deadline_misses == pcc.counters.fallback_periods == 0
    assert pcc.summary()["latency_s"]["count"] == 20
    assert pcc.summary()["latency_s"]["p50"] == pytest.approx(PERIOD_NS // 2 * 1e-9)


def test_missing_commands_hold_the_last_valid_torque_then_ramp_to_zero_after_the_watchdog():
    pcc = supervisor()
    outcomes = run_periods(pcc, {0: TORQUE, 1: TORQUE}, 30)
    for k in range(2, 2 + WATCHDOG - 1):  # held while the watchdog counts
        np.testing.assert_array_equal(outcomes[k].torque, TORQUE)
        assert not outcomes[k].fallback
    first = 2 + WATCHDOG - 1  # the WATCHDOG-th period without a command
    assert outcomes[first].fallback and outcomes[first].entered_fallback
    assert not outcomes[first - 1].fallback
    ramp_periods = round(RAMP_S * 1e9 / PERIOD_NS)
    for i in range(ramp_periods + 3):
        expected = TORQUE * max(0.0, 1.0 - (i + 1) / ramp_periods)
        np.testing.assert_allclose(outcomes[first + i].torque, expected, rtol=0, atol=1e-9)
    assert pcc.counters.fallback_entries == 1
    assert pcc.counters.deadline_misses == 28
    assert pcc.counters.fallback_periods == 30 - first


def test_a_late_command_counts_as_missed_and_is_not_applied():
    pcc = supervisor()
    outcomes = run_periods(pcc, {0: TORQUE, 1: 2 * TORQUE}, 2, late={1})
    np.testing.assert_array_equal(outcomes[1].torque, TORQUE)  # held: the late one is not applied
    assert not outcomes[1].valid_command and pcc.counters.deadline_misses == 1
    assert pcc.summary()["latency_s"]["count"] == 2  # its latency is still measured


def test_lockstep_without_deadline_applies_whatever_came_in():
    pcc = supervisor()
    pcc.receive(stamp(0), TORQUE, 10**12)  # however late: no deadline
    np.testing.assert_array_equal(pcc.close_period(stamp(0)).torque, TORQUE)


@pytest.mark.parametrize(
    "bad",
    [
        [math.nan, 0.0, 0.0, 0.0],
        [0.0, math.inf, 0.0, 0.0],
        [-1.0, 0.0, 0.0, 0.0],
        [CEILING * 1.001, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0],
    ],
)
def test_an_invalid_command_is_rejected_and_the_last_valid_torque_held(bad):
    pcc = supervisor()
    outcomes = run_periods(pcc, {0: TORQUE, 1: np.array(bad)}, 2)
    np.testing.assert_array_equal(outcomes[1].torque, TORQUE)
    assert not outcomes[1].valid_command
    assert pcc.counters.invalid_commands == 1 and pcc.counters.deadline_misses == 0


def test_nan_commands_for_the_watchdog_time_trigger_the_fallback():
    pcc = supervisor()
    nan = np.full(4, math.nan)
    outcomes = run_periods(pcc, {0: TORQUE, **{k: nan for k in range(1, 20)}}, 20)
    assert [o.fallback for o in outcomes].index(True) == WATCHDOG
    assert all(np.all(np.isfinite(o.torque)) for o in outcomes)


def test_the_first_valid_command_ends_the_fallback():
    pcc = supervisor()
    commands = {0: TORQUE, 15: 0.5 * TORQUE, 16: 0.6 * TORQUE}
    outcomes = run_periods(pcc, commands, 17)
    assert outcomes[14].fallback
    assert outcomes[15].resumed and not outcomes[15].fallback
    np.testing.assert_array_equal(outcomes[15].torque, 0.5 * TORQUE)
    np.testing.assert_array_equal(outcomes[16].torque, 0.6 * TORQUE)
    assert pcc.counters.fallback_entries == 1


def test_a_command_for_an_older_sample_is_stale_and_ignored():
    pcc = supervisor()
    pcc.receive(stamp(3), TORQUE, 0)
    assert pcc.receive(stamp(2), 2 * TORQUE, 1) is False
    assert pcc.counters.stale_commands == 1
    np.testing.assert_array_equal(pcc.close_period(stamp(3)).torque, TORQUE)


def test_a_second_fallback_ramps_from_the_torque_applied_when_it_began():
    pcc = supervisor()
    commands = {0: TORQUE, 20: 2 * TORQUE}
    outcomes = run_periods(pcc, commands, 40)
    second = [k for k, o in enumerate(outcomes) if o.entered_fallback]
    assert second == [WATCHDOG, 20 + WATCHDOG]
    np.testing.assert_allclose(outcomes[20 + WATCHDOG].torque, 2 * TORQUE * (1 - 1 / 10), atol=1e-9)


def test_command_problem_names_what_is_wrong():
    assert command_problem(TORQUE, CEILING) is None
    assert "non-finite" in command_problem([math.nan, 0, 0, 0], CEILING)
    assert "negative" in command_problem([-0.1, 0, 0, 0], CEILING)
    assert "ceiling" in command_problem([CEILING * 1.01, 0, 0, 0], CEILING)
    assert "shape" in command_problem([1.0, 2.0], CEILING)


def test_the_ceiling_is_the_tractive_effort_curve_at_notch_8():
    params = load_parameters()
    config = PccConfig.for_train(params, 1000.0)
    assert config.torque_ceiling_Nm == max_motor_torque(params.traction, params.geometry)
    assert config.period_ns == PERIOD_NS


@pytest.mark.parametrize("policy", [{"watchdog_periods": 0}, {"fallback_ramp_s": -1.0}, {"period_ns": 0}])
def test_bad_policy_values_are_rejected(policy):
    values = {"period_ns": PERIOD_NS, "torque_ceiling_Nm": CEILING, **policy}
    with pytest.raises(ValueError, match=next(iter(policy))):
        PccConfig(**values)


def test_the_sim_node_params_file_states_the_supervisor_defaults():
    params = yaml.safe_load((CONFIG_DIR / "loco_sim.yaml").read_text())["loco_sim"]["ros__parameters"]
    assert params["fallback_periods"] == DEFAULT_WATCHDOG_PERIODS
    assert params["fallback_ramp_s"] == DEFAULT_FALLBACK_RAMP_S
