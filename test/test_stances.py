"""Which stances can carry the weight (core/stances.py) and the chimney search that draws only those."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tocsd_ros.core.cem import CemMD, CemParameters
from tocsd_ros.core.environment import make_environment, make_surface
from tocsd_ros.core.errors import ErrorCode, PlanningError
from tocsd_ros.core.params import load_scenario
from tocsd_ros.core.planner import fixed_phases
from tocsd_ros.core.robot import load_robot
from tocsd_ros.core.schedule import contacts_to_code, decode_member, make_phase
from tocsd_ros.core.stances import _cone, airborne_time, cones_bear_weight, weight_bearing_codes_of_member
from tocsd_ros.core.trajopt import assign_surfaces, within_reach


def cone(normal, axis_u, mu: float) -> tuple[float, ...]:
    return _cone(make_surface("s", [0.0, 0.0, 0.0], normal, axis_u, 1.0, 1.0, mu))


GROUND = cone([0, 0, 1], [1, 0, 0], 0.8)
LEFT_WALL = cone([0, -1, 0], [1, 0, 0], 0.9)
RIGHT_WALL = cone([0, 1, 0], [1, 0, 0], 0.9)


def test_weight_needs_opposing_walls_or_an_upward_surface() -> None:
    assert cones_bear_weight((GROUND,))
    assert cones_bear_weight((LEFT_WALL, RIGHT_WALL))
    assert not cones_bear_weight((LEFT_WALL,))
    assert not cones_bear_weight((LEFT_WALL, LEFT_WALL))  # normal forces all push one way
    assert not cones_bear_weight(())  # flight
    # a wall's friction holds at most mu x the grip: slippery opposing walls still hold, with a harder grip
    assert cones_bear_weight((cone([0, -1, 0], [1, 0, 0], 0.01), cone([0, 1, 0], [1, 0, 0], 0.01)))


@pytest.mark.parametrize("mu, holds", [(0.9, False), (1.1, True)])
def test_a_45_degree_slope_holds_only_with_friction_above_one(mu: float, holds: bool) -> None:
    """At rest the force is vertical: on a 45 degree slope its tangential part equals its normal part,
    inside the pyramid |f_u| <= mu f_n only for mu >= 1."""
    s = 1.0 / math.sqrt(2.0)
    assert cones_bear_weight((cone([s, 0, s], [s, 0, -s], mu),)) is holds


def test_within_reach_moves_a_wall_contact_up_to_the_limb_reach() -> None:
    wall = make_surface("w", [0.0, 0.5, 1.0], [0, -1, 0], [1, 0, 0], 2.0, 2.0, 0.9)
    root = np.array([0.0, 0.085, 0.95])
    aimed = np.array([0.0, 0.085, 0.2])  # the foot's reference point, beside the wall
    target = within_reach(wall, aimed, root, 0.748, 0.812)  # 0.855 m away: beyond the straight leg
    assert target[1] == pytest.approx(0.5)
    assert np.linalg.norm(target - root) == pytest.approx(0.748)
    assert 0.2 < target[2] < 0.95 and target[0] == pytest.approx(0.0)
    within_length = np.array([0.0, 0.085, 0.3])  # 0.757 m: the limb reaches it, unchanged
    assert within_reach(wall, within_length, root, 0.748, 0.812) == pytest.approx(wall.project(within_length))
    far_root = np.array([0.0, -1.0, 0.95])  # the wall out of reach: its point nearest the root
    assert within_reach(wall, aimed, far_root, 0.748, 0.812) == pytest.approx([0.0, 0.5, 0.95])


def test_chimney_member_gets_only_stances_that_carry_the_weight() -> None:
    robot = load_robot("talos")
    scenario = load_scenario("chimney")
    assert scenario.search.weight_bearing_phases == "all"
    env = make_environment(scenario.environment, known_end_effectors=robot.ee_names)
    LF, RF, LH, RH = robot.ee_names
    code = lambda *names: contacts_to_code(names, robot.ee_names)  # noqa: E731
    leading, trailing = fixed_phases(scenario, robot.ee_names)
    displacement = np.asarray(scenario.goal.base_displacement, float)
    drawn = np.array([code(LF), code(LF, RF, LH), code(LF, LH), code(RH), 0, code(RF, LH)])
    logs = np.full(len(drawn), math.log(0.3))
    # redraws of each phase in turn: first an unusable stance again, then a usable one
    offers = {0: [code(RF), code(LF, RH)], 2: [code(RF, RH), code(LH, RH)], 3: [code(LF, RF)], 4: [code(RF, LH, RH)]}
    redraws: list[int] = []

    def redraw(phase: int) -> int:
        redraws.append(phase)
        return offers[phase].pop(0)

    codes = weight_bearing_codes_of_member(robot, env, drawn, logs, leading, trailing, displacement, redraw)
    assert codes.tolist() == [code(LF, RH), code(LF, RF, LH), code(LH, RH), code(LF, RF), code(RF, LH, RH),
                              code(RF, LH)]
    assert redraws == [0, 0, 2, 2, 3, 4]
    # the walls each stance is assigned (feet never on the ground again): both walls in every one
    assignment, _ = assign_surfaces(robot, env, decode_member(codes, logs, robot.ee_names, leading, trailing),
                                    displacement)
    names = [s.name for s in env.surfaces]
    for row in assignment[len(leading):len(leading) + len(codes)]:
        assert {names[k] for k in row if k >= 0} == {"left_wall", "right_wall"}


def test_sample_category_draws_only_allowed_categories() -> None:
    cem = CemMD(CemParameters(n_categories=16, population_size=4, elites=2, max_iterations=1, initial_mean=0.0,
                              initial_sigma=1.0, lower=-1.0, upper=1.0, allowed_categories=[[3, 5], [7]]),
                2, np.random.default_rng(0))
    assert {cem.sample_category(0) for _ in range(200)} == {3, 5}
    assert {cem.sample_category(1) for _ in range(20)} == {7}


def test_weight_bearing_phases_names_its_modes() -> None:
    allowed = r"allowed \['contacts', 'all', 'off'\]"
    with pytest.raises(PlanningError, match=r"weight_bearing_phases = True; " + allowed) as err:
        load_scenario("chimney", {"search": {"weight_bearing_phases": True}})
    assert err.value.code == ErrorCode.INVALID_REQUEST


def test_by_default_only_contacts_that_cannot_carry_the_weight_are_drawn_again() -> None:
    """Default mode ("contacts"): a flight phase Talos can jump stays; on upward surfaces (handrails) no stance is drawn
    again, so the search there is the paper's."""
    robot = load_robot("talos")
    assert load_scenario("handrails").search.weight_bearing_phases == "contacts"

    def never(phase: int) -> int:
        raise AssertionError(f"phase {phase} drawn again")

    for name in ("handrails", "chimney"):
        scenario = load_scenario(name)
        env = make_environment(scenario.environment, known_end_effectors=robot.ee_names)
        leading, trailing = fixed_phases(scenario, robot.ee_names)
        displacement = np.asarray(scenario.goal.base_displacement, float)
        codes = np.arange(15) if name == "handrails" else np.array([0, 3, 0])  # chimney: flights, two feet
        kept = weight_bearing_codes_of_member(robot, env, codes, np.full(len(codes), math.log(0.3)), leading,
                                              trailing, displacement, never, keep_flight=True)
        assert kept.tolist() == codes.tolist()


def test_a_flight_longer_than_the_robot_can_jump_is_drawn_again() -> None:
    """Talos jumps 0.2 m at most (its YAML): flights up to sqrt(8 * 0.2 / g) = 0.404 s; back-to-back flight
    phases are one flight. A robot without the key (Go2) keeps every flight."""
    robot = load_robot("talos")
    assert robot.max_flight_duration == pytest.approx(math.sqrt(8 * 0.2 / 9.81), abs=1e-3)
    assert load_robot("go2").max_flight_duration == math.inf
    scenario = load_scenario("flat")
    env = make_environment(scenario.environment, known_end_effectors=robot.ee_names)
    leading, trailing = fixed_phases(scenario, robot.ee_names)
    both = contacts_to_code(robot.ee_names[:2], robot.ee_names)
    drawn = np.array([0, 0, both, 0])
    logs = np.log([0.25, 0.25, 0.3, 0.5])
    schedule = decode_member(drawn, logs, robot.ee_names, leading, trailing)
    assert [airborne_time(schedule, len(leading) + j, len(leading), 4) for j in range(4)] == pytest.approx(
        [0.25, 0.5, 0.0, 0.5])
    offers = {1: [both], 3: [0, 1]}  # phase 3: a flight again (still 0.5 s), then the left foot
    redraws: list[int] = []

    def redraw(phase: int) -> int:
        redraws.append(phase)
        return offers[phase].pop(0)

    codes = weight_bearing_codes_of_member(robot, env, drawn, logs, leading, trailing,
                                           np.asarray(scenario.goal.base_displacement, float), redraw,
                                           keep_flight=True)
    assert codes.tolist() == [0, both, both, 1]
    assert redraws == [1, 3, 3]


def test_a_free_flight_running_into_a_fixed_flight_counts_it() -> None:
    """After the last free phase, the fixed phases' flights that follow are part of its flight."""
    ee = load_robot("talos").ee_names
    flight, stance = make_phase([], 0.2, ee), make_phase(["left_foot"], 0.3, ee)
    schedule = (stance, flight, flight, make_phase([], 0.15, ee), stance)
    assert airborne_time(schedule, 2, n_leading=1, n_free=2) == pytest.approx(0.55)
    assert airborne_time(schedule, 1, n_leading=1, n_free=2) == pytest.approx(0.2)


@pytest.mark.parametrize("width", [1.0, 1.2])
def test_a_stance_out_of_the_legs_reach_takes_the_walls(width: float) -> None:
    """A custom 0.3 m climb between two walls, standing on the ground at the start: the final two-foot
    stance is 0.3 m above the ground at the goal, 1.05 m below the hips (Talos's straight leg reaches
    0.81 m), so it takes the walls, 0.42-0.52 m beside the feet; the start stays on the ground."""
    robot = load_robot("talos")
    LF, RF, LH, RH = robot.ee_names
    walls = [make_surface(f"{side}_wall", [0.0, sign * width / 2, 2.0], [0.0, -sign, 0.0], [1.0, 0.0, 0.0], 1.0, 2.0,
                          0.9, thickness=0.05) for side, sign in (("left", 1.0), ("right", -1.0))]
    ground = make_surface("ground", [0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], 50.0, 50.0, 0.9,
                          allowed_end_effectors=(LF, RF))
    env = make_environment("", (ground, *walls), known_end_effectors=robot.ee_names)
    feet = (LF, RF)
    schedule = tuple(make_phase(c, 0.4, robot.ee_names) for c in (feet, (LF, LH, RH), (RF, LH, RH), feet))
    assignment, _ = assign_surfaces(robot, env, schedule, np.array([0.0, 0.0, 0.3]))
    names = [s.name for s in env.surfaces]
    assert [names[k] for k in assignment[0][:2]] == ["ground", "ground"]
    assert [names[k] for k in assignment[-1][:2]] == ["left_wall", "right_wall"]
