"""The stage-structured form of a candidate (``bench/stage_ocp.py``, fatrop's form) is the product's NLP
written forward: on a rolled-out point its rows are the product's rows."""
from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from tocsd_ros.bench.stage_ocp import stage_ocp
from tocsd_ros.core import trajopt
from tocsd_ros.core.environment import make_environment
from tocsd_ros.core.params import load_scenario
from tocsd_ros.core.robot import load_robot
from tocsd_ros.core.schedule import make_phase, phase_from_dict
from tocsd_ros.core.transcription import sizes_for


def _trot_candidate():
    scenario = load_scenario("solo12_flat")
    robot = load_robot(scenario.robot)
    environment = make_environment(scenario.environment, (), robot.ee_names, robot.surface_kinds)
    lf, rf, lh, rh = robot.ee_names
    schedule = (tuple(phase_from_dict(p, robot.ee_names, fixed=True) for p in scenario.leading_phases)
                + (make_phase([lf, rh], 0.2, robot.ee_names), make_phase([rf, lh], 0.2, robot.ee_names))
                + tuple(phase_from_dict(p, robot.ee_names, fixed=True) for p in scenario.trailing_phases))
    settings = dataclasses.replace(scenario.trajopt, compile_derivatives=False)
    shape = trajopt.shape_for(robot, environment, schedule, settings)
    problem = trajopt.get_problem(robot, shape, settings)
    args = trajopt.setup_candidate(robot, environment, scenario.goal, schedule, settings, problem.layout,
                                   shape)["args"]
    return robot, shape, problem, args


def test_stage_ocp_rows_are_the_product_rows_on_a_rolled_out_point() -> None:
    robot, shape, problem, args = _trot_candidate()
    ocp = stage_ocp(robot, shape, problem.layout, args)
    s = sizes_for(robot, shape)
    n_int, w = shape.n_intervals, s.node_width
    structure = ocp.structure
    assert structure["N"] == n_int and structure["nx"] == [w] * (n_int + 1)
    assert structure["nu"] == [s.nu] * n_int + [0]
    n_rows = ocp.nlp["g"].numel()
    assert n_rows == w * n_int + sum(structure["ng"]) == len(ocp.args["lbg"]) == len(ocp.args["ubg"])
    rows_of = ca.Function("g", [ocp.nlp["x"], ocp.nlp["p"]], [ocp.nlp["g"]])
    stage_start = np.concatenate([[0], np.cumsum([w + ng for ng in structure["ng"][:-1]])])

    # Roll the guess out: each node's state is the integration of the previous node and the controls.
    x = ocp.args["x0"].copy()
    for k in range(n_int):
        gap = np.asarray(rows_of(x, ocp.args["p"])).ravel()[stage_start[k]:stage_start[k] + w]
        assert np.allclose(gap[s.nx:], 0.0)  # the next node's controls are the stage's controls
        x[ocp.to_product[w * (k + 1):w * (k + 1) + s.nx]] -= gap[:s.nx]
    stage_rows = np.asarray(rows_of(x, ocp.args["p"])).ravel()
    gaps = np.concatenate([stage_rows[a:a + w] for a in stage_start[:-1]])
    assert np.abs(gaps).max() < 1e-12

    product_x = x[ocp.to_product]
    product_rows = problem.all_rows(product_x, args["p"])
    integration = problem.layout.rows["integration"]
    assert np.abs(product_rows[integration]).max() < 1e-9  # the forward rule is the product's rule
    used = np.isfinite(args["lbg"]) | np.isfinite(args["ubg"])
    used[integration.ravel()] = False
    others = np.concatenate([stage_rows[a + w:a + w + ng] for a, ng in zip(stage_start[:-1], structure["ng"])]
                            + [stage_rows[stage_start[-1]:]])
    assert len(others) == int(used.sum())
    assert np.allclose(others, product_rows[used], atol=1e-9, rtol=1e-9)
    # the rolled-out guess is not feasible: the comparison covers rows that are far from their bounds too
    assert trajopt.violation_count(product_x, product_rows, args, 1e-5) > 0


def test_fatrop_accepts_the_structure() -> None:
    robot, shape, problem, args = _trot_candidate()
    ocp = stage_ocp(robot, shape, problem.layout, args)
    # fatrop checks at construction that the Jacobian is [A B -I] per stage with no other coupling
    solver = ca.nlpsol("fatrop", "fatrop", ocp.nlp, {"structure_detection": "manual", **ocp.structure,
                                                     "fatrop": {"max_iter": 1, "print_level": 0},
                                                     "print_time": False})
    solver(**ocp.args)
    assert solver.stats()["N"] == shape.n_intervals
