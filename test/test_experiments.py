"""The experiment tooling: `tocsd bench report` on hand-written summaries, and one tiny real run."""
from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from tocsd_ros.bench.experiments import (bench_experiments, bench_report, experiment_sets, select_variants,
                                         violations_by_iteration)

FIXTURE = Path(__file__).parent / "data" / "results_fixture"
MIN_PNG_BYTES = 10_000  # a rendered figure, not an empty canvas


def table_rows(readme: str, heading: str = "## Success rate and timing") -> dict[tuple[str, str], list[str]]:
    """Cells of the table under ``heading``, keyed by (set, variant)."""
    section = readme.split(heading, 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| ") and len(cells) > 5 and cells[2][:1].isdigit():
            rows[(cells[0], cells[1])] = cells
    return rows


def check_report(docs: Path) -> str:
    readme = (docs / "README.md").read_text()
    rows = table_rows(readme)
    assert set(rows) == {("handrails", "–"), ("chimney-low", "–"), ("chimney-high", "–"),
                         ("ablation", "elites_2"), ("ablation", "elites_4"), ("ablation", "elites_6")}
    # runs, feasible, all-runs median [IQR], mean, feasible-runs median [IQR], CEM iterations, evaluations,
    # candidate solve time, solver iterations
    assert rows[("handrails", "–")][2:11] == ["3", "2/3 (67 %)", "110.0 [100.0, 155.0]", "133.3",
                                              "100.0 [95.0, 105.0]", "3.0 / 5", "24.0", "2.50", "50.0"]
    assert rows[("chimney-low", "–")][3:7] == ["1/2 (50 %)", "300.0 [275.0, 325.0]", "300.0", "250.0 [250.0, 250.0]"]
    assert rows[("chimney-high", "–")][3:7] == ["0/2 (0 %)", "450.0 [425.0, 475.0]", "450.0", "–"]
    assert rows[("ablation", "elites_4")][3] == "1/2 (50 %)"
    assert "10/10, mean about 100 s" in rows[("handrails", "–")][11]
    # continuous-time figures of the feasible runs: feasible, feasible wall time, checked, interpolation,
    # slip, penetration, node defect (cm), force residual max, p95 (m g): median / max; within limits
    ct = table_rows(readme, "## Between the nodes")
    assert set(ct) == set(rows)
    assert ct[("handrails", "–")][2:] == ["2/3 (67 %)", "100.0", "2/2", "first_order_hold", "18.20 / 36.00",
                                          "9.60 / 19.00", "14.05 / 28.00", "0.56 / 1.06", "0.21 / 0.40", "1/2"]
    assert ct[("chimney-low", "–")][2:] == ["1/2 (50 %)", "250.0", "0/1", "–", "–", "–", "–", "–", "–", "–"]
    assert ct[("chimney-high", "–")][4:] == ["0/0"] + ["–"] * 7
    # targets missed, and by how much
    assert "misses the paper's 10/10 by 33 percentage points" in readme
    assert "33.3 s (1.3×) above the paper's ≈100 s" in readme
    assert "misses the paper's 5/10 by 50 percentage points" in readme
    # ablation: per-iteration medians (a feasible run keeps 0) and the verdict
    assert ("| elites_4 | elites 4 of 8 (50 %) | 1/2 (50 %) | 21.0 [20.5, 21.5] | 9.0 [8.5, 9.5] | 3.0 [1.5, 4.5]"
            in readme)
    assert "Best: **elites_4**" in readme and "as in the paper" in readme
    # constraint groups of failed runs' best candidates
    assert "| handrails | stick | 1/1 | 8.0 |" in readme
    assert "| chimney-high | stick | 2/2 | 3.5 |" in readme
    assert "| chimney-high | torque | 1/2 | 1.0 |" in readme
    assert "Fixture CPU @ 2.0GHz" in readme
    for name in ("walltime_boxplots.png", "ablation_violations.png"):
        png = docs / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > MIN_PNG_BYTES
    return readme


def test_report_from_results_and_from_committed_runs(tmp_path: Path) -> None:
    docs = tmp_path / "docs"
    assert bench_report([str(FIXTURE), "--docs", str(docs)]) == 0
    first = check_report(docs)
    copies = sorted(p.relative_to(docs / "runs").as_posix() for p in (docs / "runs").rglob("*.json"))
    assert len(copies) == 13
    assert "handrails/seed_3.json" in copies and "ablation/elites_6/seed_2.json" in copies
    copy = json.loads((docs / "runs" / "handrails" / "seed_3.json").read_text())
    original = json.loads((FIXTURE / "handrails" / "seed_3" / "summary.json").read_text())
    assert copy == original  # nothing dropped
    # The committed layout regenerates the same page, also in place.
    again = tmp_path / "again"
    assert bench_report([str(docs / "runs"), "--docs", str(again)]) == 0
    second = check_report(again)
    assert second.split("## Success rate", 1)[1] == first.split("## Success rate", 1)[1]
    assert bench_report([str(docs / "runs"), "--docs", str(docs)]) == 0
    check_report(docs)


def test_report_without_summaries(tmp_path: Path) -> None:
    assert bench_report([str(tmp_path), "--docs", str(tmp_path / "docs")]) == 1


def test_a_plan_in_segments_is_judged_by_its_last_segments_search() -> None:
    """The joined plan's history is every segment's in turn: the per-iteration figures read the last one's
    (segment 1 feasible at its first iteration, segment 2 still 224 rows short after five)."""
    summary = {"best_violations_per_iteration": [0, 1376, 1376, 1302, 1302, 224],
               "segments": [{"cem_iterations": 1}, {"cem_iterations": 5}]}
    assert violations_by_iteration(summary, 5) == [1376, 1376, 1302, 1302, 224]
    assert violations_by_iteration({"best_violations_per_iteration": [9, 0]}, 3) == [9, 0, 0]


def test_ablation_elites_from_population() -> None:
    sets = experiment_sets()
    variants = sets["ablation"].variants
    assert [v.name for v in variants] == ["elites_2", "elites_4", "elites_6"]
    assert all(v.overrides["goal"]["base_displacement"][2] == 3.0 for v in variants)
    assert sets["chimney-low"].variants[0].overrides["goal"]["base_displacement"] == (0.0, 0.0, 1.0)


def test_smoke_run_writes_summary_and_resumes(tmp_path: Path) -> None:
    argv = ["--set", "smoke", "--seeds", "1", "--results", str(tmp_path)]
    assert bench_experiments(argv) == 0
    run = tmp_path / "smoke" / "seed_1"
    summary = json.loads((run / "summary.json").read_text())
    assert summary["experiment"] == "smoke" and summary["variant"] == "" and summary["seed"] == 1
    required = {"feasible", "violations", "wall_time_s", "cem_iterations", "evaluations", "contact_sequence",
                "scenario", "best_violations_per_iteration", "physics_check", "candidates", "polish", "goal",
                "hyperparameters", "machine", "versions", "recording"}
    assert required <= set(summary)
    assert summary["hyperparameters"]["search"]["population_size"] == 2
    assert summary["machine"]["cores"] >= 1 and summary["versions"]["casadi"]
    assert (run / summary["recording"]).stat().st_size > 0
    assert summary["candidates"] and "solve_time_s" in summary["candidates"][0]
    assert not list(run.glob("*.npz")) and not list(run.glob("*.partial"))
    mtime = (run / "summary.json").stat().st_mtime_ns
    start = time.monotonic()
    assert bench_experiments(argv) == 0
    assert time.monotonic() - start < 5.0  # nothing planned
    assert (run / "summary.json").stat().st_mtime_ns == mtime


def test_unknown_set_is_rejected() -> None:
    with pytest.raises(SystemExit):
        bench_experiments(["--set", "nope"])


def test_a_subset_of_variants_is_chosen_by_name(capsys) -> None:
    variants = experiment_sets()["variants"]
    chosen = select_variants(variants, "walk_2m,corridor_long_3m")
    assert [v.name for v in chosen] == ["corridor_long_3m", "walk_2m"]  # the set's order
    assert select_variants(variants, "") == variants.variants
    with pytest.raises(SystemExit):
        bench_experiments(["--set", "variants", "--only", "walk_2m,walk_9m"])
    assert "unknown variants ['walk_9m']" in capsys.readouterr().err


COMMITTED = Path(__file__).resolve().parents[1] / "docs" / "results"
# What every committed feasible plan must satisfy, at the nodes and integrated at 1 ms between them.
NODE_LIMITS = {"max_base_wrench_residual": 1e-2, "max_contact_drift": 1e-4, "max_integration_residual": 1e-4,
               "max_penetration": 0.01}
CONTINUOUS_LIMITS = {"ct_max_stance_slip": 0.01, "ct_max_penetration": 0.01, "ct_max_node_defect": 0.01,
                     "ct_base_force_residual_max": 0.1}


JOINT_RANGE_EXCESS_RAD = 1e-3


def test_committed_runs_hold_between_the_nodes_and_regenerate_the_report(tmp_path: Path) -> None:
    runs = sorted((COMMITTED / "runs").rglob("*.json"))
    assert runs, "docs/results/runs holds the committed experiment runs"
    failures, ranged_runs = [], 0
    for path in runs:
        summary = json.loads(path.read_text())
        if not summary["feasible"]:
            continue
        check = summary["physics_check"]
        assert check["ct_interpolation"] == "first_order_hold", path  # checked between the nodes
        for limits in (NODE_LIMITS, CONTINUOUS_LIMITS):
            failures += [f"{path.relative_to(COMMITTED)}: {k} = {check[k]:.4g} > {v}"
                         for k, v in limits.items() if check[k] > v]
        # runs recorded since joint ranges are held between the nodes (82b6255) report how far a joint
        # went past its range; the earlier ones do not have the figure
        excess = check.get("ct_max_joint_position_excess")
        if excess is not None and excess > JOINT_RANGE_EXCESS_RAD:
            failures.append(f"{path.relative_to(COMMITTED)}: ct_max_joint_position_excess = {excess:.4g} rad")
        ranged_runs += excess is not None
    assert not failures, "\n".join(failures)
    assert ranged_runs >= 9  # the handrails set's feasible runs at least
    docs = tmp_path / "docs"
    assert bench_report([str(COMMITTED / "runs"), "--docs", str(docs)]) == 0
    committed = (COMMITTED / "README.md").read_text()
    regenerated = (docs / "README.md").read_text()
    assert regenerated.split("## Success rate", 1)[1] == committed.split("## Success rate", 1)[1]


def test_variants_go_through_the_service_request_path() -> None:
    from tocsd_ros.bench.experiments import custom_request
    from tocsd_ros.core.errors import ErrorCode, PlanningError

    variants = experiment_sets()["variants"].variants
    assert len(variants) >= 12 and len({v.name for v in variants}) == len(variants)
    kinds = {v.name.split("_")[0] for v in variants}
    assert {"corridor", "step", "walk", "chimney"} <= kinds
    issue = next(v for v in variants if v.name == "corridor_issue11")
    request = custom_request(issue.task, seed=3, time_limit_s=50.0)
    assert request.scenario.name == "custom" and request.environment.preset == ""
    rails = {s.name: s for s in request.environment.surfaces}
    assert rails["left_rail"].allowed_end_effectors == ("left_hand",) and rails["left_rail"].thickness == 0.02
    assert rails["left_rail"].origin[1:].tolist() == [0.45, 0.95]
    s = request.scenario.search
    assert (s.seed, s.time_limit, s.free_phases) == (3, 50.0, 10)  # 2 m: 10 free phases, derived
    assert request.goal.base_displacement == (2.0, 0.0, 0.0) and request.goal.constrain_full_posture
    bad = {**issue.task, "options": {"objective": "fastest"}}
    with pytest.raises(PlanningError) as info:
        custom_request(bad, seed=1)
    assert info.value.code is ErrorCode.INVALID_REQUEST and "min_time" in info.value.message
