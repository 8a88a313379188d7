"""Contact-sequence encoding: codes <-> end-effector sets, log-durations, fixed phases around free ones."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tocsd_ros.core.errors import ErrorCode, PlanningError
from tocsd_ros.core.params import load_scenario
from tocsd_ros.core.schedule import (code_to_contacts, contacts_to_code, decode_member, duration_from_log,
                                     encode_phases, log_from_duration, make_phase, phase_from_dict)

EE = ["left_foot", "right_foot", "left_hand", "right_hand"]


def test_codes_round_trip_with_the_robot_bit_order() -> None:
    assert code_to_contacts(0, EE) == ()
    assert code_to_contacts(1, EE) == ("left_foot",)
    assert code_to_contacts(0b1010, EE) == ("right_foot", "right_hand")
    assert code_to_contacts(15, EE) == tuple(EE)
    for code in range(16):
        assert contacts_to_code(code_to_contacts(code, EE), EE) == code
    assert contacts_to_code(["right_hand", "left_foot"], EE) == 9


def test_durations_round_trip() -> None:
    assert duration_from_log(-0.625) == pytest.approx(0.535, abs=1e-3)  # the paper's 0.5 s start
    for seconds in (0.2, 0.5, 0.7):
        assert duration_from_log(log_from_duration(seconds)) == pytest.approx(seconds)


def test_decode_and_encode_members_between_fixed_phases() -> None:
    scenario = load_scenario("handrails")
    leading = tuple(phase_from_dict(p, EE, fixed=True) for p in scenario.leading_phases)
    trailing = tuple(phase_from_dict(p, EE, fixed=True) for p in scenario.trailing_phases)
    codes, logs = np.array([3, 13, 0]), np.array([-1.0, -0.5, math.log(0.3)])
    schedule = decode_member(codes, logs, EE, leading, trailing)
    assert [p.contacts for p in schedule] == [("left_foot", "right_foot"), ("left_foot", "right_foot"),
                                              ("left_foot", "left_hand", "right_hand"), (),
                                              ("left_foot", "right_foot")]
    assert schedule[0].fixed and schedule[-1].fixed and not any(p.fixed for p in schedule[1:-1])
    assert schedule[3].duration == pytest.approx(0.3)
    back_codes, back_logs = encode_phases(schedule[1:-1], EE)
    assert back_codes.tolist() == codes.tolist() and np.allclose(back_logs, logs)


def test_bad_phases_are_refused_with_what_is_allowed() -> None:
    with pytest.raises(PlanningError, match="unknown end-effector 'tail'.*allowed") as err:
        make_phase(["tail"], 0.3, EE)
    assert err.value.code is ErrorCode.INVALID_REQUEST
    for bad in (-0.1, 0.0, float("nan"), float("inf")):
        with pytest.raises(PlanningError, match="duration"):
            make_phase(["left_foot"], bad, EE)
    with pytest.raises(PlanningError, match="not in contact"):
        make_phase(["left_foot"], 0.3, EE, surfaces={"right_foot": "ground"})
    with pytest.raises(PlanningError, match="out of range 0..15"):
        code_to_contacts(16, EE)
    for bad in (0.0, -0.05, float("nan"), "0.05", True):
        with pytest.raises(PlanningError, match="max_step must be a finite number > 0 s"):
            phase_from_dict({"end_effectors": [], "duration": 0.2, "max_step": bad}, EE, fixed=True)
    with pytest.raises(PlanningError, match="fixed phases only"):
        make_phase([], 0.2, EE, max_step=0.05)
    with pytest.raises(PlanningError, match=r"unknown phase keys \['max_stepp'\]; allowed"):
        phase_from_dict({"end_effectors": [], "duration": 0.2, "max_stepp": 0.05}, EE, fixed=True)


def test_a_fixed_phases_max_step_survives_the_file_round_trip() -> None:
    from tocsd_ros.io.serialization import phase_from_dict as read, phase_to_dict as write
    flight = phase_from_dict({"end_effectors": [], "duration": 0.2, "max_step": 0.05}, EE, fixed=True)
    assert flight.max_step == 0.05 and flight.as_dict()["max_step"] == 0.05
    assert read(write(flight)) == flight == read(write(flight), EE)
    plain = phase_from_dict({"end_effectors": ["left_foot"], "duration": 0.2}, EE, fixed=True)
    assert "max_step" not in write(plain) and read(write(plain)) == plain
