"""Robot and environment models: Talos from its YAML description, presets, validation messages."""
from __future__ import annotations

import numpy as np
import pytest

from tocsd_ros.core.environment import make_environment, make_surface
from tocsd_ros.core.errors import ErrorCode, PlanningError
from tocsd_ros.core.robot import load_robot


@pytest.fixture(scope="module")
def talos():
    return load_robot("talos")


def test_talos_loads_from_its_description(talos) -> None:
    assert talos.model.nq == 39 and talos.model.nv == 38
    assert talos.n_joints == 32 and len(talos.joint_names) == 32
    assert talos.mass == pytest.approx(90.27, abs=0.01)
    assert talos.ee_names == ["left_foot", "right_foot", "left_hand", "right_hand"]
    assert [e.bit for e in talos.end_effectors] == [0, 1, 2, 3]
    feet = talos.frame_placements(talos.reference_q)[:2]
    assert [abs(f.translation[2]) < 1e-5 for f in feet] == [True, True]  # soles on the ground
    assert feet[0].translation[1] == pytest.approx(0.085, abs=1e-3)
    # the free-flyer's +-DBL_MAX limits are sanitised to infinities; joints keep finite limits
    assert np.all(np.isinf(talos.q_lower[:7])) and np.all(np.isfinite(talos.q_lower[7:]))
    assert np.all(np.isinf(talos.effort_limit[:6])) and np.all(talos.effort_limit[6:] > 0)


def test_unknown_robot_lists_the_known_ones() -> None:
    with pytest.raises(PlanningError,
                       match=r"unknown robot 'atlas'; known robots: \['g1', 'go2', 'solo12', 'talos', 'talos_line_feet'\]") as err:
        load_robot("atlas")
    assert err.value.code is ErrorCode.UNKNOWN_ROBOT


def test_presets(talos) -> None:
    rails = make_environment("handrails", known_end_effectors=talos.ee_names)
    assert [s.name for s in rails.surfaces] == ["ground", "left_rail", "right_rail"]
    left = rails.surface("left_rail")
    assert left.origin[1:].tolist() == [0.5, 0.9] and left.half_length_v == pytest.approx(0.01)
    assert left.friction == 0.8 and left.allowed_end_effectors == ("left_hand", "right_hand")
    chimney = make_environment("chimney")
    walls = [chimney.surface("left_wall"), chimney.surface("right_wall")]
    assert walls[0].normal.tolist() == [0, -1, 0] and walls[1].normal.tolist() == [0, 1, 0]  # inward
    assert {w.friction for w in walls} == {0.9}
    assert [s.name for s in make_environment("flat").surfaces] == ["ground"]
    with pytest.raises(PlanningError, match="unknown environment preset 'moon'; known presets") as err:
        make_environment("moon")
    assert err.value.code is ErrorCode.UNKNOWN_ENVIRONMENT


GOOD = dict(name="step", origin=(1, 0, 0.1), normal=(0, 0, 1), axis_u=(1, 0, 0), half_length_u=0.2,
            half_length_v=0.3, friction=0.7)


@pytest.mark.parametrize("change, message", [
    ({"normal": (0, 0, 0)}, "normal is zero; it must be a unit vector"),
    ({"normal": (0, 0, 2)}, "has norm 2; it must be a unit vector"),
    ({"axis_u": (0, 0, 1)}, "axis_u is not in the plane"),
    ({"axis_u": (2, 0, 0)}, "axis_u .* has norm 2"),
    ({"half_length_u": 0.0}, "half_length_u = 0.0; it must be a finite number > 0"),
    ({"half_length_v": -1.0}, "half_length_v = -1.0"),
    ({"friction": 0.0}, "friction = 0.0; it must be a finite number > 0"),
    ({"friction": float("nan")}, "friction = nan"),
    ({"origin": (0, float("inf"), 0)}, "origin must be finite"),
    ({"name": ""}, "non-empty name"),
])
def test_surface_validation_says_what_is_wrong(change: dict, message: str) -> None:
    with pytest.raises(PlanningError, match=message) as err:
        make_surface(**{**GOOD, **change})
    assert err.value.code is ErrorCode.INVALID_REQUEST


def test_environment_level_validation(talos) -> None:
    with pytest.raises(PlanningError, match=r"unknown end-effectors \['tail'\]; allowed"):
        make_surface(**GOOD, allowed_end_effectors=["tail"], known_end_effectors=talos.ee_names)
    step = make_surface(**GOOD)
    with pytest.raises(PlanningError, match=r"repeated: \['step'\]"):
        make_environment("", [step, step])
    with pytest.raises(PlanningError, match="no surfaces"):
        make_environment("")
    custom = make_environment("flat", [step])
    assert [s.name for s in custom.surfaces] == ["ground", "step"]
    assert custom.surface("step").distance(np.array([1.0, 0.0, 0.5])) == pytest.approx(0.4)
