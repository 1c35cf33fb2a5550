"""Tests of the depth setpoint schedule (``--depth-steps``)."""

from __future__ import annotations

import math

import pytest

from ipi_mav.autopilot.schedule import MAX_DEPTH_M, DepthSchedule, DepthStep, parse_depth_steps
from ipi_mav.errors import ConfigError


def test_parse_two_steps_and_lookup() -> None:
    sched = parse_depth_steps("0:20,60:30")
    assert sched.steps == (DepthStep(0.0, 20.0), DepthStep(60.0, 30.0))
    assert sched.target_at(0.0) == 20.0
    assert sched.target_at(59.999) == 20.0
    assert sched.target_at(60.0) == 30.0  # a step holds from its own time on
    assert sched.target_at(1e6) == 30.0
    assert sched.end_time_s == 60.0


def test_no_target_before_first_step() -> None:
    sched = parse_depth_steps(" 10 : 5.5 , 20:7 ")
    assert sched.target_at(0.0) is None
    assert sched.target_at(9.9) is None
    assert sched.target_at(10.0) == 5.5


def test_round_trip_text() -> None:
    sched = parse_depth_steps("0:20.25,60.5:30")
    assert parse_depth_steps(sched.to_text()) == sched
    assert parse_depth_steps(["0:20.25", "60.5:30"]) == sched


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("", "malformed"),
        ("0:20,", "malformed"),
        ("0-20", "TIME_S:DEPTH_M"),
        ("0:20:1", "TIME_S:DEPTH_M"),
        ("a:20", "not numeric"),
        ("0:nan", "depth_m=nan"),
        ("0:-1", "depth_m=-1.0"),
        (f"0:{MAX_DEPTH_M * 2}", "depth_m="),
        ("-5:20", "time_s=-5.0"),
        ("inf:20", "time_s=inf"),
        ("60:20,0:30", "increase strictly"),
        ("0:20,0:30", "increase strictly"),
    ],
)
def test_bad_input_names_the_problem(text: str, needle: str) -> None:
    with pytest.raises(ConfigError, match=needle):
        parse_depth_steps(text)


def test_bad_input_is_a_value_error_too() -> None:
    with pytest.raises(ValueError):
        DepthSchedule(())
    with pytest.raises(ValueError):
        DepthStep(0.0, math.inf)


def test_constant_and_pairs() -> None:
    assert DepthSchedule.constant(12.0).target_at(0.0) == 12.0
    assert DepthSchedule.from_pairs([(0, 1), (5, 2)]).target_at(5.0) == 2.0
