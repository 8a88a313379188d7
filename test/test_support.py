"""Static support capacity (core/support.py): the weight multiple a stance holds at rest, checked with
Pinocchio's own gravity torques and Jacobians at the posture and forces it returns."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from tocsd_ros.bench.support import bench_support
from tocsd_ros.core.environment import make_environment
from tocsd_ros.core.errors import ErrorCode, PlanningError
from tocsd_ros.core.robot import load_robot
from tocsd_ros.core.support import support_capacity


@pytest.fixture(scope="module")
def talos():
    return load_robot("talos")


@pytest.fixture(scope="module")
def chimney(talos):
    return make_environment("chimney", known_end_effectors=talos.ee_names, surface_kinds=talos.surface_kinds)


def pinocchio_torques(robot, result) -> np.ndarray:
    """g(q) - sum J_i^T F_i at the returned posture, from Pinocchio (N m)."""
    data = robot.model.createData()
    tau = pin.computeGeneralizedGravity(robot.model, data, result.q).copy()
    pin.computeJointJacobians(robot.model, data, result.q)
    pin.updateFramePlacements(robot.model, data)
    weight = robot.mass * robot.gravity
    for frame, force in zip(robot.point_frames, result.point_forces):
        jac = pin.getFrameJacobian(robot.model, data, robot.model.getFrameId(frame), pin.LOCAL_WORLD_ALIGNED)[:3]
        tau -= jac.T @ (force * weight)
    return tau


def test_a_wall_stance_holds_its_weight_within_the_effort_limits(talos, chimney) -> None:
    stance = {"left_foot": "left_wall", "right_foot": "right_wall", "left_hand": "left_wall", "right_hand": "right_wall"}
    result = support_capacity(talos, chimney, stance, starts=3)
    tau = pinocchio_torques(talos, result)
    weight = talos.mass * talos.gravity
    assert np.abs(tau[:6]).max() < 1e-6 * weight  # the floating base is in equilibrium
    ratio = np.abs(tau[6:]) / talos.effort_limit[6:]
    assert ratio.max() == pytest.approx(1.0 / result.gamma, rel=1e-5)  # gamma x the load reaches a limit
    assert result.limiting_joints
    assert result.point_forces[:, 2].sum() == pytest.approx(1.0, abs=1e-6)  # all the weight carried
    on_walls = talos.body_positions(result.q)
    for i, owner in enumerate(talos.point_owner):
        surface = chimney.surface(stance[talos.ee_names[owner]])
        force = result.point_forces[i]
        normal = float(np.dot(force, surface.normal))
        assert normal >= -1e-9
        for axis in (surface.axis_u, surface.axis_v):
            assert abs(np.dot(force, axis)) <= surface.friction * normal + 1e-8
        assert abs(np.dot(on_walls[i] - surface.origin, surface.normal)) < 1e-6  # the point is on its wall
    assert np.all(result.q[7:] >= talos.q_lower[7:] - 1e-8) and np.all(result.q[7:] <= talos.q_upper[7:] + 1e-8)
    # measured: 4.08 x its weight at best over 16 starts; the kinematic guess's wall postures were at the hip limits
    assert result.gamma > 2.0


def test_one_wall_gives_no_equilibrium(talos, chimney) -> None:
    result = support_capacity(talos, chimney, {"left_foot": "left_wall", "left_hand": "left_wall"}, starts=2)
    assert result.gamma == 0.0 and result.gammas == [0.0, 0.0]  # every force pushes the same way


def test_a_bad_stance_is_refused_with_what_is_known(talos, chimney) -> None:
    with pytest.raises(PlanningError) as err:
        support_capacity(talos, chimney, {"left_knee": "left_wall"})
    assert err.value.code == ErrorCode.INVALID_REQUEST and "left_foot" in str(err.value)
    with pytest.raises(PlanningError) as err:
        support_capacity(talos, chimney, {"left_foot": "ceiling"})
    assert "left_wall" in str(err.value)


def test_bench_support_prints_each_stance(capsys) -> None:
    assert bench_support(["--stance", "left_foot:ground,right_foot:ground", "--environment", "flat",
                          "--starts", "1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("left_foot on ground, right_foot on ground: holds")
    assert bench_support(["--stance", "left_foot:left_wall", "--starts", "1"]) == 0  # chimney, one wall
    assert "no start found a posture" in capsys.readouterr().out.splitlines()[0]
    assert bench_support(["--stance", "left_foot:nowhere", "--environment", "flat", "--starts", "1"]) == 2



def test_bench_support_takes_custom_surfaces(tmp_path, capsys) -> None:
    walls = tmp_path / "walls.yaml"
    walls.write_text("surfaces:\n" + "".join(
        f"  - {{name: {side}_wall, origin: [0.0, {y}, 2.0], normal: [0.0, {-y / abs(y)}, 0.0], axis_u: [1.0, 0.0, 0.0],"
        f" half_length_u: 1.0, half_length_v: 2.0, friction: 0.9, thickness: 0.05}}\n"
        for side, y in (("left", 0.6), ("right", -0.6))))
    assert bench_support(["--environment", "", "--surfaces", str(walls), "--starts", "2",
                          "--stance", "left_foot:left_wall,right_hand:right_wall"]) == 0
    assert ": holds" in capsys.readouterr().out.splitlines()[0]  # measured: 1.27 x its weight (16 starts)
    assert bench_support(["--environment", "", "--surfaces", str(tmp_path / "none.yaml"),
                          "--stance", "left_foot:left_wall"]) == 2
    assert "cannot read surfaces file" in capsys.readouterr().out
