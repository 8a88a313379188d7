"""``tocsd bench stage-ocp``: the benchmark's handrail candidate rewritten as a stage-structured optimal
control problem, the form fatrop (in the casadi wheel) requires, solved by fatrop and by Ipopt + MUMPS on
that same NLP, beside the product's own solve of the candidate. Measured, not adopted (issue #10's notes).

fatrop needs ``x_{k+1} = F(x_k, u_k)`` explicitly, with every other row of stage k a function of
``(x_k, u_k)`` only. Under the product's first-order hold an interval depends on the controls at both of
its nodes, so the controls move into fatrop's state: its state at node k is the product's whole node
``y_k = (x_k, u_k)`` and its control is the next node's controls ``u_{k+1}``. The state update is the
transcription's own integration rule, written forward (``TangentBase.integrate``); every other interval
row and the stage cost are the product's, evaluated at the integrated next state. Rows the candidate
leaves unbounded are left out, as in the product's solve. Derivatives are CasADi's own of this NLP
(interpreted, the same for both solvers): the record splits each solve into function evaluations and the
rest (the linear algebra, for fatrop its own ``compute_sd_time``).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from typing import Sequence

import casadi as ca
import numpy as np

from ..core import trajopt
from ..core.environment import make_environment
from ..core.params import TrajOptSettings, load_scenario
from ..core.robot import RobotModel, load_robot
from ..core.transcription import FAMILIES, PARAMETERIZATIONS, Layout, ProblemShape, interval_functions, sizes_for
from .trajopt import FREE_PHASES, bench_schedule

SOLVERS = ("product", "fatrop", "ipopt")


@dataclass
class StageOcp:
    """The stage-structured NLP of one candidate, its bounds and start, and how its variables map back."""
    nlp: dict
    structure: dict  # fatrop's N, nx, nu, ng
    args: dict  # x0, lbx, ubx, lbg, ubg, p
    to_product: np.ndarray  # the product's x is x_stage[to_product]


def stage_ocp(robot: RobotModel, shape: ProblemShape, layout: Layout, args: dict) -> StageOcp:
    """The candidate whose product bounds, parameters and start are ``args`` (``trajopt.setup_candidate``)
    as a stage-structured OCP: variables ``y_0, u'_0, y_1, u'_1, ..., y_K`` (``u'_k`` = the controls of
    node k+1), rows per stage ``y_{k+1} - (x_{k+1}(y_k, u'_k), u'_k)`` then the product's other interval
    and node rows of stage k, then the last node's rows."""
    base_par = PARAMETERIZATIONS[shape.parameterization]
    s = sizes_for(robot, shape)
    stage, terminal = interval_functions(robot, s, base_par)
    assert FAMILIES[0].name == "integration"  # each interval's first rows
    n_integration = int(np.prod(s.rows_of(FAMILIES[0])))
    w, nu, n_int = s.node_width, s.nu, shape.n_intervals

    node, control, ps = ca.SX.sym("y", w), ca.SX.sym("u_next", nu), ca.SX.sym("ps", s.n_stage_params)
    h = ps[0]
    base, joints, velocity = node[0:s.nb], node[s.nb:s.nb + s.nj], node[s.nb + s.nj:s.nx]
    acceleration, acceleration_next = node[s.nx:s.nx + s.nv], control[0:s.nv]
    increment = h * velocity + h * h * (acceleration / 3 + acceleration_next / 6)
    state_next = ca.vertcat(base_par.integrate(base, increment[0:6]), joints + increment[6:],
                            velocity + h * (acceleration + acceleration_next) / 2)
    cost, rows, _ = stage(ca.vertcat(node, state_next, control), ps)
    step = ca.Function("stage_ocp_step", [node, control, ps],
                       [cost, ca.vertcat(state_next, control), rows[n_integration:]])

    stride = w + nu
    n_x = stride * n_int + w
    x, p = ca.MX.sym("x", n_x), ca.MX.sym("p", layout.n_p)
    starts = stride * np.arange(n_int + 1)
    nodes_at = starts[:, None] + np.arange(w)  # (K+1, w)
    controls_at = starts[:-1, None] + w + np.arange(nu)  # (K, nu)

    def columns(index: np.ndarray) -> ca.MX:
        return ca.reshape(x[index.ravel().tolist()], index.shape[1], index.shape[0])

    p_stage = layout.p_stage
    costs, predicted, path = step.map(n_int)(columns(nodes_at[:-1]), columns(controls_at),
                                             ca.reshape(p[p_stage.ravel().tolist()], p_stage.shape[1], n_int))
    stages = ca.vec(ca.vertcat(columns(nodes_at[1:]) - predicted, path))  # stage-major
    last = terminal(x[int(starts[-1]):], p[layout.p_terminal.tolist()])

    # The product's rows: per interval its integration rows first, then the others; the last node's after.
    per_stage = rows.numel()
    lbg, ubg = args["lbg"], args["ubg"]

    def used(indices: np.ndarray) -> np.ndarray:
        """Positions of the rows the candidate bounds (the product's solve leaves the others out too)."""
        return np.nonzero(np.isfinite(lbg[indices]) | np.isfinite(ubg[indices]))[0]

    n_path = per_stage - n_integration
    selected, lower, upper, ng = [], [], [], []
    for k in range(n_int):
        product_rows = per_stage * k + n_integration + np.arange(n_path)
        keep = used(product_rows)
        offset = (w + n_path) * k
        selected += list(range(offset, offset + w)) + (offset + w + keep).tolist()
        lower += [np.zeros(w), lbg[product_rows[keep]]]
        upper += [np.zeros(w), ubg[product_rows[keep]]]
        ng.append(len(keep))
    last_rows = per_stage * n_int + np.arange(layout.n_g - per_stage * n_int)
    keep_last = used(last_rows)
    lower.append(lbg[last_rows[keep_last]])
    upper.append(ubg[last_rows[keep_last]])
    ng.append(len(keep_last))

    product_nodes = w * np.arange(n_int + 1)[:, None] + np.arange(w)
    lbx, ubx, x0 = np.full(n_x, -np.inf), np.full(n_x, np.inf), np.zeros(n_x)
    for target, source in ((lbx, args["lbx"]), (ubx, args["ubx"]), (x0, args["x0"])):
        target[nodes_at.ravel()] = source[product_nodes.ravel()]
    x0[controls_at.ravel()] = args["x0"][product_nodes[1:, s.nx:].ravel()]
    nlp = {"x": x, "p": p, "f": ca.sum2(costs),
           "g": ca.vertcat(stages[selected], last[keep_last.tolist()])}
    structure = {"N": n_int, "nx": [w] * (n_int + 1), "nu": [nu] * n_int + [0], "ng": ng}
    return StageOcp(nlp, structure, {"x0": x0, "lbx": lbx, "ubx": ubx, "lbg": np.concatenate(lower),
                                     "ubg": np.concatenate(upper), "p": args["p"]}, nodes_at.ravel())


def _solver(problem: StageOcp, name: str, settings: TrajOptSettings) -> ca.Function:
    if name == "fatrop":
        return ca.nlpsol("stage_ocp_fatrop", "fatrop", problem.nlp, {
            "structure_detection": "manual", **problem.structure, "print_time": False,
            "fatrop": {"max_iter": settings.max_solver_iterations, "tol": 1e-6, "mu_init": settings.mu_init,
                       "print_level": 0}})
    ipopt = trajopt.solver_options(settings)
    ipopt["max_iter"] = settings.max_solver_iterations
    return ca.nlpsol("stage_ocp_ipopt", "ipopt", problem.nlp, {"print_time": False, "ipopt": ipopt})


def _evaluation_time(name: str, stats: dict) -> float:
    if name == "fatrop":
        return sum(v for k, v in stats["fatrop"].items() if k.startswith("eval_") and k.endswith("_time"))
    return sum(v for k, v in stats.items() if k.startswith("t_wall_nlp_"))


def stage_ocp_record(scenario_name: str, solver_name: str) -> dict:
    scenario = load_scenario(scenario_name)
    robot = load_robot(scenario.robot)
    environment = make_environment(scenario.environment, known_end_effectors=robot.ee_names)
    schedule = bench_schedule(scenario_name, robot.ee_names)
    settings = scenario.trajopt
    record = {"scenario": scenario_name, "solver": solver_name, "max_iterations": settings.max_solver_iterations}
    if solver_name == "product":
        # the product's Ipopt on its own NLP (compiled derivatives), run to its budget as bench trajopt does
        result = trajopt.solve_schedule(environment, scenario.goal, schedule, settings, robot_name=scenario.robot,
                                        stop_when_feasible=False)
        st = result.stats
        return {**record, "variables": st.variables, "rows": st.solver_rows, "iterations": st.iterations,
                "solve_time_s": st.solve_time_s, "evaluation_time_s": st.function_eval_time_s,
                "violations": result.violations, "status": st.status}
    shape = trajopt.shape_for(robot, environment, schedule, settings)
    problem = trajopt.get_problem(robot, shape, settings)
    args = trajopt.setup_candidate(robot, environment, scenario.goal, schedule, settings, problem.layout,
                                   shape)["args"]
    start = time.perf_counter()
    ocp = stage_ocp(robot, shape, problem.layout, args)
    solver = _solver(ocp, solver_name, settings)
    build = time.perf_counter() - start
    start = time.perf_counter()
    solution = solver(**ocp.args)
    solve = time.perf_counter() - start
    stats = solver.stats()
    x = np.asarray(solution["x"]).ravel()[ocp.to_product]
    violations = trajopt.violation_count(x, problem.all_rows(x, args["p"]), args, settings.violation_tolerance)
    return {**record, "variables": int(ocp.nlp["x"].numel()), "rows": int(ocp.nlp["g"].numel()),
            "build_time_s": build, "iterations": int(stats.get("iter_count", 0)), "solve_time_s": solve,
            "evaluation_time_s": _evaluation_time(solver_name, stats), "violations": violations,
            "status": str(stats.get("return_status")),
            **({"search_direction_time_s": stats["fatrop"]["compute_sd_time"]} if solver_name == "fatrop" else {})}


def _format(r: dict) -> str:
    iterations = max(r["iterations"], 1)
    rest = r["solve_time_s"] - r["evaluation_time_s"]
    return (f"{r['scenario']:<10} {r['solver']:<8} vars {r['variables']:>6} rows {r['rows']:>6}  "
            f"solve {r['solve_time_s']:7.1f} s  it {r['iterations']:>3}  "
            f"evaluations {1e3 * r['evaluation_time_s'] / iterations:7.1f} ms/it  "
            f"rest {1e3 * rest / iterations:6.1f} ms/it  violations {r['violations']} ({r['status']})")


def bench_stage_ocp(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tocsd bench stage-ocp", description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="handrails", choices=sorted(FREE_PHASES))
    parser.add_argument("--solvers", default=",".join(SOLVERS),
                        help=f"comma-separated, in run order; allowed {list(SOLVERS)}")
    args = parser.parse_args(argv)
    solvers = [s.strip() for s in args.solvers.split(",") if s.strip()]
    unknown = [s for s in solvers if s not in SOLVERS]
    if not solvers or unknown:
        parser.error(f"--solvers: unknown {unknown or 'empty list'}; allowed {list(SOLVERS)}")
    records = []
    for name in solvers:
        record = stage_ocp_record(args.scenario, name)
        print(_format(record), flush=True)
        records.append(record)
    print(json.dumps(records))
    return 0


if __name__ == "__main__":
    sys.exit(bench_stage_ocp())
