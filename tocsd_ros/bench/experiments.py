"""``tocsd bench experiments`` / ``tocsd bench report``: the paper's experiments (Sec. V, Fig. 3-4).

``experiments`` runs a named set (one plan per seed 1..R through ``Planner().plan``, the node's API;
the ``variants`` set's custom tasks are built as a service client's ``PlanMotion`` request and converted
by the node's own ``plan_request_from_msg``) and writes
``<results>/<set>[/<variant>]/seed_<k>/summary.json`` + ``plan.mcap``; finished runs are skipped, so
an interrupted set resumes where it stopped. ``report`` aggregates summaries (from a results directory
or from the committed ``docs/results/runs``) into ``docs/results/README.md``, two PNG figures and one
JSON copy per run under ``docs/results/runs/<set>[/<variant>]/seed_<k>.json``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

SUMMARY_NAME = "summary.json"
RECORDING_NAME = "plan.mcap"
COPY_SIZE_LIMIT = 50_000  # bytes: larger per-run copies are written without indentation
ABLATION_FRACTIONS = (0.3, 0.5, 0.8)  # elites as a fraction of the population (paper Sec. V-C)


@dataclass(frozen=True)
class Variant:
    """One configuration of a set; ``name`` is "" for sets with a single configuration. With ``task`` (the
    keys of a ``tocsd call`` task: robot, environment, goal, options) the run is that custom request,
    and ``scenario`` / ``overrides`` are unused."""
    name: str
    scenario: str
    overrides: dict
    elite_fraction: float | None = None  # nominal fraction (ablation), recorded in the summary
    task: dict | None = None


@dataclass(frozen=True)
class PaperTarget:
    """What the paper reports for a set (Sec. V): successes out of runs, mean wall time (s)."""
    successes: int
    runs: int
    mean_wall_time_s: float
    text: str


@dataclass(frozen=True)
class ExperimentSet:
    name: str
    title: str
    variants: tuple[Variant, ...]
    paper: PaperTarget | None = None


def _chimney(dz: float, search: dict | None = None) -> dict:
    return {"goal": {"base_displacement": (0.0, 0.0, dz)}, "search": dict(search or {})}


def ablation_variants(population: int) -> tuple[Variant, ...]:
    """Elites round(f * N) for f in 30/50/80 %: N = 8 gives 2 (25 %), 4 (50 %), 6 (75 %)."""
    variants = []
    for fraction in ABLATION_FRACTIONS:
        elites = max(1, round(fraction * population))
        variants.append(Variant(f"elites_{elites}", "chimney", _chimney(3.0, {"elites": elites}), fraction))
    return tuple(variants)


# ---------------------------------------------------------------------------------------------
# custom tasks (set "variants"): what a user would send, surfaces given in the request
# ---------------------------------------------------------------------------------------------
FEET, HANDS = ["left_foot", "right_foot"], ["left_hand", "right_hand"]


def _patch(name: str, centre: Sequence[float], half_u: float, half_v: float, allowed: Sequence[str],
           thickness: float = 0.0, normal: Sequence[float] = (0.0, 0.0, 1.0), friction: float = 0.8) -> dict:
    return {"name": name, "origin": list(centre), "normal": list(normal), "axis_u": [1.0, 0.0, 0.0],
            "half_length_u": half_u, "half_length_v": half_v, "friction": friction, "thickness": thickness,
            "allowed_end_effectors": list(allowed)}


def _ground() -> dict:
    return _patch("ground", (0.0, 0.0, 0.0), 50.0, 50.0, FEET)


def _task(surfaces: list[dict], goal: Sequence[float], full_posture: bool = True) -> dict:
    return {"environment": {"preset": "", "surfaces": surfaces},
            "goal": {"base_displacement": list(goal), "constrain_full_posture": full_posture}}


def _corridor(spacing: float, height: float, distance: float, own_rail: bool = True) -> dict:
    """Two solid 2 cm rails ``spacing`` apart, top at ``height``; each hand on its own rail or both on both."""
    rails = [_patch(f"{side}_rail", (distance / 2 + 1.0, sign * spacing / 2, height), distance / 2 + 2.0, 0.01,
                    [f"{side}_hand"] if own_rail else HANDS, thickness=0.02)
             for side, sign in (("left", 1.0), ("right", -1.0))]
    return _task([_ground(), *rails], (distance, 0.0, 0.0))


def _step_up(rise: float, distance: float) -> dict:
    """A solid platform of height ``rise`` from 0.3 m ahead on; end standing on it."""
    top = _patch("platform", (0.3 + 1.0, 0.0, rise), 1.0, 1.0, FEET, thickness=rise)
    return _task([_ground(), top], (distance, 0.0, rise))


def _chimney_climb(width: float, dz: float) -> dict:
    """Two vertical walls ``width`` apart (solid 5 cm slabs, mu 0.9) over the ground: climb ``dz`` from standing."""
    walls = [_patch(f"{side}_wall", (0.0, sign * width / 2, 2.0), 1.0, 2.0, FEET + HANDS, thickness=0.05,
                    normal=(0.0, -sign, 0.0), friction=0.9) for side, sign in (("left", 1.0), ("right", -1.0))]
    return _task([_patch("ground", (0.0, 0.0, 0.0), 50.0, 50.0, FEET, friction=0.9), *walls], (0.0, 0.0, dz),
                 full_posture=False)


def variants() -> tuple[Variant, ...]:
    """Custom tasks not tuned to any preset: corridors (spacing, height, distance, hand restrictions),
    step-ups, walks, chimneys of other widths."""
    tasks = {
        "corridor_issue11": _corridor(0.9, 0.95, 2.0),  # higher and closer than the preset, own rails
        "corridor_issue11_both_hands": _corridor(0.9, 0.95, 2.0, own_rail=False),
        "corridor_preset_geometry": _corridor(1.0, 0.9, 2.0),
        "corridor_low_0.8": _corridor(1.0, 0.8, 2.0),
        "corridor_narrow_0.8": _corridor(0.8, 0.9, 1.5),
        "corridor_long_3m": _corridor(1.0, 0.9, 3.0),
        "corridor_short_1m": _corridor(0.9, 1.0, 1.0),
        "step_up_0.10": _step_up(0.10, 0.6),
        "step_up_0.15": _step_up(0.15, 0.6),
        "walk_1m": _task([_ground()], (1.0, 0.0, 0.0)),
        "walk_2m": _task([_ground()], (2.0, 0.0, 0.0)),
        "side_step_0.3": _task([_ground()], (0.0, 0.3, 0.0)),
        "chimney_1.0_dz0.3": _chimney_climb(1.0, 0.3),
        "chimney_1.2_dz0.3": _chimney_climb(1.2, 0.3),
    }
    return tuple(Variant(name, "custom", {}, task=task) for name, task in tasks.items())


def experiment_sets() -> dict[str, ExperimentSet]:
    from ..core.params import load_scenario

    population = load_scenario("chimney").search.population_size
    return {s.name: s for s in (
        ExperimentSet("handrails", "Handrails, 3 m forward", (Variant("", "handrails", {}),),
                      PaperTarget(10, 10, 100.0, "10/10, mean about 100 s")),
        ExperimentSet("chimney-low", "Chimney, dz = 1 m", (Variant("", "chimney", _chimney(1.0)),),
                      PaperTarget(8, 10, 300.0, "8/10, chimney average about 300 s")),
        ExperimentSet("chimney-high", "Chimney, dz = 3 m", (Variant("", "chimney", _chimney(3.0)),),
                      PaperTarget(5, 10, 300.0, "5/10, chimney average about 300 s")),
        ExperimentSet("ablation", "Ablation: elites on chimney dz = 3 m", ablation_variants(population)),
        ExperimentSet("variants", "Custom tasks through the service's request path", variants()),
        ExperimentSet("vault", "Vault over a 0.65 m box (Talos)", (Variant("", "vault", {}),)),
        ExperimentSet("stairs", "Three 0.1 m steps up (Talos)", (Variant("", "stairs", {}),)),
        # Tiny budget: one real plan in seconds, for tests of the tooling.
        ExperimentSet("smoke", "Smoke test (flat, tiny budget)", (Variant("", "flat", {
            "search": {"population_size": 2, "elites": 1, "max_iterations": 1, "free_phases": 2},
            "trajopt": {"max_solver_iterations": 10, "polish_iterations": 10}}),)),
    )}


# ---------------------------------------------------------------------------------------------
# provenance
# ---------------------------------------------------------------------------------------------
def machine_info() -> dict:
    cpu = platform.processor() or platform.machine()
    memory_gb = None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                memory_gb = round(int(line.split()[1]) / 2 ** 20, 1)  # kB -> GiB
                break
    except OSError:
        pass  # not Linux: keep what platform knows
    return {"cores": os.cpu_count(), "cpu_model": cpu, "memory_gib": memory_gb, "hostname": platform.node(),
            "os": platform.platform()}


def versions() -> dict:
    import casadi
    import pinocchio

    repo = Path(__file__).resolve().parents[2]
    commit, dirty = None, None
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=repo,
                                    capture_output=True, text=True, timeout=10, check=True).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        pass  # installed without a git checkout
    return {"python": platform.python_version(), "casadi": casadi.__version__, "pinocchio": pinocchio.__version__,
            "numpy": np.__version__, "tocsd_ros_commit": commit, "tocsd_ros_dirty": dirty}


# ---------------------------------------------------------------------------------------------
# running
# ---------------------------------------------------------------------------------------------
def run_dir(results: Path, set_name: str, variant: str, seed: int) -> Path:
    return results / set_name / variant / f"seed_{seed}" if variant else results / set_name / f"seed_{seed}"


def _search_overrides(variant: Variant, seed: int, workers: int | None, time_limit_s: float = 0.0) -> dict:
    overrides = {k: dict(v) for k, v in variant.overrides.items()}
    search = overrides.setdefault("search", {})
    search["seed"] = seed
    if workers is not None:
        search["workers"] = workers
    if time_limit_s > 0:
        search["time_limit"] = time_limit_s
    return overrides


def _write_json_atomic(path: Path, data: dict) -> None:
    from ..io.serialization import json_default as _json_default

    # A run killed while writing must not leave a summary that resuming would take as finished.
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(json.dumps(data, indent=2, default=_json_default))
    tmp.replace(path)


def custom_request(task: dict, seed: int, time_limit_s: float = 0.0) -> Any:
    """A task as the node gets it: a client's ``PlanMotion`` request, converted by the node's own function
    with the node's default options (``config/planner.yaml``)."""
    from ..client import build_request
    from ..ros.conversions import plan_request_from_msg
    from ..ros.planner_node import OPTION_PARAMETERS, default_parameters

    options = {**task.get("options", {}), "seed": seed}
    if time_limit_s > 0:
        options["time_limit"] = time_limit_s
    environment = task.get("environment", {})
    request = build_request(task.get("robot", ""), environment.get("preset", ""), environment.get("surfaces", ()),
                            task.get("goal"), options=options, validate=False)
    parameters = default_parameters()
    return plan_request_from_msg(request, parameters["default_robot"],
                                 {name: parameters[name] for name in OPTION_PARAMETERS})


def run_one(planner: Any, set_name: str, variant: Variant, seed: int, directory: Path, workers: int | None,
            machine: dict, software: dict, on_progress: Any = None, time_limit_s: float = 0.0) -> dict:
    """Plan one seed and write its summary.json and plan.mcap; returns the summary."""
    from ..core.params import scenario_to_dict
    from ..core.planner import request_for_scenario
    from ..ros.recorder import write_plan

    if variant.task is not None:
        request = custom_request(variant.task, seed, time_limit_s)
    else:
        request = request_for_scenario(variant.scenario, _search_overrides(variant, seed, workers, time_limit_s))
    reports: list = []

    def collect(report: Any) -> None:
        reports.append(report)
        if on_progress is not None:
            on_progress(report)

    result = planner.plan(request, on_progress=collect)
    directory.mkdir(parents=True, exist_ok=True)
    for stale in directory.glob("*.partial"):  # left by an earlier attempt that was killed
        stale.unlink()
    recording = Path(write_plan(result, request, directory, reports))
    recording = recording.replace(directory / RECORDING_NAME)  # fixed name: the run dir identifies the plan
    summary = result.summary()
    summary.update(experiment=set_name, variant=variant.name, elite_fraction=variant.elite_fraction,
                   goal=list(request.goal.base_displacement), hyperparameters=scenario_to_dict(request.scenario),
                   task=variant.task,
                   machine=machine, versions=software, recording=recording.name)
    _write_json_atomic(directory / SUMMARY_NAME, summary)
    return summary


def select_variants(experiment: ExperimentSet, only: str) -> tuple[Variant, ...]:
    """The set's variants named in ``only`` (comma-separated; empty: all of them), in the set's order."""
    names = [name for name in only.split(",") if name]
    known = [v.name for v in experiment.variants]
    unknown = [name for name in names if name not in known]
    if unknown:
        raise ValueError(f"--only: unknown variants {unknown} of set {experiment.name!r}; known: {known}")
    return tuple(v for v in experiment.variants if not names or v.name in names)


def bench_experiments(argv: Sequence[str] | None = None) -> int:
    sets = experiment_sets()
    parser = argparse.ArgumentParser(prog="tocsd bench experiments",
                                     description="run one of the paper's experiment sets, one plan per seed")
    parser.add_argument("--set", required=True, choices=list(sets), dest="set_name")
    parser.add_argument("--seeds", type=int, default=10, help="seeds 1..R (default 10)")
    parser.add_argument("--results", default="results", help="output directory (default results/)")
    parser.add_argument("--workers", type=int, default=None, help="worker processes (default: one per core)")
    parser.add_argument("--time-limit", type=float, default=0.0, dest="time_limit",
                        help="seconds per plan (the search stops and reports the best plan); 0 = none")
    parser.add_argument("--only", default="", help="comma-separated variant names of the set (default: all)")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error("--seeds must be >= 1")
    try:
        chosen = select_variants(sets[args.set_name], args.only)
    except ValueError as exc:
        parser.error(str(exc))

    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from ..core.errors import PlanningError
    from ..core.planner import Planner

    experiment = sets[args.set_name]
    results = Path(args.results)
    runs = [(v, seed) for v in chosen for seed in range(1, args.seeds + 1)]
    todo = [(v, seed) for v, seed in runs
            if not (run_dir(results, experiment.name, v.name, seed) / SUMMARY_NAME).exists()]
    console = Console(stderr=True, log_path=False)
    console.print(f"[bold]{experiment.title}[/]: {len(runs)} runs, {len(runs) - len(todo)} already done "
                  f"-> {results / experiment.name}")
    if not todo:
        return 0
    machine, software = machine_info(), versions()
    planner = Planner()  # one worker pool for the whole set: solvers are built once
    failed_runs = 0
    bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                   TextColumn("{task.completed}/{task.total} runs"), TextColumn("{task.fields[status]}"),
                   TimeElapsedColumn(), console=console)
    try:
        with bar:
            task = bar.add_task(experiment.name, total=len(todo), status="")
            for variant, seed in todo:
                label = f"{experiment.name}{'/' + variant.name if variant.name else ''} seed {seed}"

                def show(report: Any, label: str = label) -> None:
                    best = report.best_violations if report.best_violations >= 0 else "-"
                    bar.update(task, status=f"{label}: CEM it {report.iteration}, {report.evaluated} candidates, "
                                            f"best {best} violations")

                directory = run_dir(results, experiment.name, variant.name, seed)
                try:
                    s = run_one(planner, experiment.name, variant, seed, directory, args.workers, machine,
                                software, show, args.time_limit)
                except PlanningError as exc:
                    failed_runs += 1
                    bar.console.log(f"{label}: [red]error[/] {exc}")
                else:
                    verdict = ("[green]feasible[/]" if s["feasible"] else
                               f"[red]infeasible[/] ({s['violations']} violations)")
                    bar.console.log(f"{label}: {verdict}, {s['wall_time_s']:.1f} s, "
                                    f"{s['cem_iterations']} CEM iterations, {s['evaluations']} evaluations")
                bar.advance(task)
    finally:
        planner.close()
    return 1 if failed_runs else 0


# ---------------------------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------------------------
@dataclass
class Group:
    """All runs of one set/variant."""
    set_name: str
    variant: str
    runs: list[dict] = field(default_factory=list)

    @property
    def label(self) -> str:
        return f"{self.set_name} / {self.variant}" if self.variant else self.set_name

    @property
    def feasible(self) -> list[dict]:
        return [r for r in self.runs if r.get("feasible")]


def load_summaries(root: Path) -> list[dict]:
    """Experiment summaries under ``root``: ``.../seed_<k>/summary.json`` (results) or ``.../seed_<k>.json`` (runs)."""
    found: dict[tuple, dict] = {}
    for path in sorted(root.rglob("*.json")):
        if path.name != SUMMARY_NAME and not path.stem.startswith("seed_"):
            continue
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if isinstance(data, dict) and data.get("experiment"):
            found.setdefault((data["experiment"], data.get("variant") or "", data.get("seed")), data)
    return list(found.values())


def group_runs(summaries: Iterable[dict]) -> list[Group]:
    order = {name: i for i, name in enumerate(experiment_sets())}
    groups: dict[tuple[str, str], Group] = {}
    for s in summaries:
        key = (s["experiment"], s.get("variant") or "")
        groups.setdefault(key, Group(*key)).runs.append(s)
    for g in groups.values():
        g.runs.sort(key=lambda r: r.get("seed") or 0)

    def sort_key(g: Group) -> tuple:
        elites = int(g.variant.split("_")[1]) if g.variant.startswith("elites_") else 0
        return order.get(g.set_name, len(order)), g.set_name, elites, g.variant

    return sorted(groups.values(), key=sort_key)


def _median(values: Sequence[float]) -> float:
    return float(np.median(values)) if len(values) else math.nan


def _quartiles(values: Sequence[float]) -> tuple[float, float]:
    if not len(values):
        return math.nan, math.nan
    q25, q75 = np.percentile(values, [25, 75])
    return float(q25), float(q75)


def _fmt(value: float, digits: int = 1) -> str:
    return "–" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _median_iqr(values: Sequence[float]) -> str:
    if not len(values):
        return "–"
    q25, q75 = _quartiles(values)
    return f"{_fmt(_median(values))} [{_fmt(q25)}, {_fmt(q75)}]"


def _rate(successes: int, runs: int) -> str:
    return f"{successes}/{runs} ({100 * successes / runs:.0f} %)" if runs else "–"


def _candidate_values(group: Group, key: str) -> list[float]:
    return [c[key] for r in group.runs for c in r.get("candidates", []) if c.get(key) is not None]


def best_candidate(summary: dict) -> dict | None:
    """The scored candidate with the fewest violations (first found on ties), as the planner keeps it; of
    a plan in segments, of the last segment planned (the one that failed, if one did)."""
    candidates = summary.get("candidates", [])
    last = max((c.get("segment", 1) for c in candidates), default=1)
    scored = [c for c in candidates if c.get("violations") is not None and c.get("segment", 1) == last]
    return min(scored, key=lambda c: c["violations"]) if scored else None


def search_history(summary: dict) -> list:
    """Best violations per CEM iteration of the run's search; of a plan in segments, of the last segment
    planned, as ``best_candidate`` (the plan joins its segments' histories, ``segments`` says how long each is)."""
    from ..core.composition import iteration_offsets
    offsets = iteration_offsets(summary.get("segments") or [])
    return summary.get("best_violations_per_iteration", [])[offsets[max(offsets)]:]


def violations_by_iteration(summary: dict, iterations: int) -> list[float]:
    """Best violations after the k-th CEM iteration, k = 1..iterations (``search_history``); a run that
    stopped early keeps its last value (0 once feasible); -1 (nothing scored yet) is NaN."""
    history = [math.nan if v is None or v < 0 else float(v) for v in search_history(summary)]
    if not history:
        return [math.nan] * iterations
    history = history[:iterations]
    return history + [history[-1]] * (iterations - len(history))


def _search(summary: dict) -> dict:
    return summary.get("hyperparameters", {}).get("search", {})


def _max_iterations(groups: Sequence[Group]) -> int:
    found = [_search(r).get("max_iterations") or len(search_history(r))
             for g in groups for r in g.runs]
    return max([k for k in found if k] or [5])


def _elites_label(group: Group) -> str:
    search = _search(group.runs[0]) if group.runs else {}
    elites, population = search.get("elites"), search.get("population_size")
    if elites and population:
        return f"elites {elites} of {population} ({100 * elites / population:.0f} %)"
    return group.variant


def results_table(groups: Sequence[Group]) -> list[str]:
    lines = ["| set | variant | runs | feasible | wall time, all runs: median [IQR] (s) | mean (s) "
             "| wall time, feasible runs: median [IQR] (s) | CEM iterations: median / max | evaluations: median "
             "| candidate solve time: median (s) | candidate solver iterations: median | paper |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    sets = experiment_sets()
    for g in groups:
        walls = [r["wall_time_s"] for r in g.runs]
        iterations = [r["cem_iterations"] for r in g.runs]
        paper = sets[g.set_name].paper if g.set_name in sets else None
        lines.append(" | ".join([
            f"| {g.set_name}", g.variant or "–", str(len(g.runs)), _rate(len(g.feasible), len(g.runs)),
            _median_iqr(walls), _fmt(float(np.mean(walls))), _median_iqr([r["wall_time_s"] for r in g.feasible]),
            f"{_fmt(_median(iterations))} / {max(iterations)}", _fmt(_median([r["evaluations"] for r in g.runs])),
            _fmt(_median(_candidate_values(g, "solve_time_s")), 2),
            _fmt(_median(_candidate_values(g, "solver_iterations"))),
            (paper.text if paper else ("50 % best" if g.set_name == "ablation" else "–")) + " |"]))
    return lines


@dataclass(frozen=True)
class CtColumn:
    """A continuous-time figure (``PhysicsCheck.ct_*``) in the report; ``limit`` is issue 10's bar (SI)."""
    key: str
    title: str
    unit: str
    scale: float  # SI value -> displayed unit
    limit: float | None = None


CT_COLUMNS = (CtColumn("ct_max_stance_slip", "stance slip", "cm", 100.0, 0.01),
              CtColumn("ct_max_penetration", "penetration", "cm", 100.0, 0.01),
              CtColumn("ct_max_node_defect", "node defect", "cm", 100.0, 0.01),
              CtColumn("ct_base_force_residual_max", "base force residual max", "m g", 1.0, 0.1),
              CtColumn("ct_base_force_residual_p95", "base force residual p95", "m g", 1.0))


def continuous_checks(group: Group) -> list[dict]:
    """Physics checks of the feasible runs that carry continuous-time figures."""
    checks = [r.get("physics_check") or {} for r in group.feasible]
    return [c for c in checks if c.get("ct_interpolation") is not None]


def within_ct_limits(check: dict) -> bool:
    return all(check.get(c.key) is not None and check[c.key] <= c.limit for c in CT_COLUMNS if c.limit is not None)


def _median_max(values: Sequence[float], scale: float) -> str:
    if not len(values):
        return "–"
    return f"{_fmt(scale * _median(values), 2)} / {_fmt(scale * max(values), 2)}"


def continuous_table(groups: Sequence[Group]) -> list[str]:
    """Per set: how the feasible plans move between their nodes (median / max over the checked runs)."""
    titles = " | ".join(f"{c.title} ({c.unit}): median / max" for c in CT_COLUMNS)
    lines = [f"| set | variant | feasible | wall time, feasible runs: median (s) | checked | interpolation "
             f"| {titles} | within limits |",
             "|---|---|---|---|---|---|" + "---|" * len(CT_COLUMNS) + "---|"]
    for g in groups:
        checks = continuous_checks(g)
        interpolation = ", ".join(sorted({c["ct_interpolation"] for c in checks})) or "–"
        cells = [_median_max([c[col.key] for c in checks if c.get(col.key) is not None], col.scale)
                 for col in CT_COLUMNS]
        within = f"{sum(within_ct_limits(c) for c in checks)}/{len(checks)}" if checks else "–"
        lines.append(" | ".join([
            f"| {g.set_name}", g.variant or "–", _rate(len(g.feasible), len(g.runs)),
            _fmt(_median([r["wall_time_s"] for r in g.feasible])), f"{len(checks)}/{len(g.feasible)}",
            interpolation, *cells, within + " |"]))
    return lines


def continuous_section(groups: Sequence[Group]) -> list[str]:
    limits = ", ".join(f"{c.title} ≤ {c.scale * c.limit:g} {c.unit}" for c in CT_COLUMNS if c.limit is not None)
    return ["## Between the nodes (continuous-time check)", "",
            "Each feasible plan integrated at its `ct_step_s` under its own control interpolation "
            "(`core/continuous.py`): stance slip from the stance's first node, depth of contact points and "
            "collision spheres in solids (and below thin surfaces where they cover), base-position gap at "
            "the next node, |linear base rows of RNEA| / (m g) over time. `checked`: feasible runs whose "
            f"summary carries these figures (older runs show –). Within limits: {limits}.", "",
            *continuous_table(groups), ""]


def segments_section(groups: Sequence[Group]) -> list[str]:
    """Sets planned in segments (``core/composition.py``): per segment, how many runs planned it, how many
    found it feasible, and its median wall time."""
    rows = []
    for g in groups:
        planned = [r for r in g.runs if r.get("segment_count", 1) > 1]
        if not planned:
            continue
        cells = []
        for index in range(1, max(r["segment_count"] for r in planned) + 1):
            parts = [s for r in planned for s in r.get("segments", []) if s["segment"] == index]
            feasible = sum(1 for s in parts if s["feasible"])
            cells.append(f"{index}: {feasible}/{len(parts)}, {_fmt(_median([s['wall_time_s'] for s in parts]))} s"
                         if parts else f"{index}: not reached")
        rows.append(f"| {g.set_name} | {g.variant or '–'} | {len(planned)} | {planned[0]['segment_count']} | "
                    f"{'; '.join(cells)} |")
    if not rows:
        return []
    return ["## Plans in segments", "",
            "A task longer than its scenario's `segment_length` is planned as equal segments, each a search from "
            "the last one's end state (`core/composition.py`); the first infeasible segment ends the run. Per "
            "segment: runs that found it feasible / runs that planned it, and its median wall time.", "",
            "| set | variant | runs | segments | per segment: feasible / planned, wall time median |",
            "|---|---|---|---|---|", *rows, ""]


def paper_comparison(groups: Sequence[Group]) -> list[str]:
    """One line per paper target: met, or missed and by how much."""
    lines = []
    sets = experiment_sets()
    for g in groups:
        paper = sets[g.set_name].paper if g.set_name in sets else None
        if paper is None or not g.runs:
            continue
        rate, target = len(g.feasible) / len(g.runs), paper.successes / paper.runs
        if rate >= target:
            success = f"success {len(g.feasible)}/{len(g.runs)} meets the paper's {paper.successes}/{paper.runs}"
        else:
            success = (f"success {len(g.feasible)}/{len(g.runs)} misses the paper's {paper.successes}/{paper.runs} "
                       f"by {100 * (target - rate):.0f} percentage points")
        mean = float(np.mean([r["wall_time_s"] for r in g.runs]))
        if mean <= paper.mean_wall_time_s:
            timing = f"mean wall time {mean:.1f} s is within the paper's ≈{paper.mean_wall_time_s:.0f} s"
        else:
            timing = (f"mean wall time {mean:.1f} s is {mean - paper.mean_wall_time_s:.1f} s "
                      f"({mean / paper.mean_wall_time_s:.1f}×) above the paper's ≈{paper.mean_wall_time_s:.0f} s")
        lines.append(f"- **{g.label}**: {success}; {timing}.")
    return lines


def _ablation_rank(group: Group, iterations: int) -> tuple[float, float, float]:
    final = [violations_by_iteration(r, iterations)[-1] for r in group.runs]
    final = [v for v in final if math.isfinite(v)]
    return (-len(group.feasible) / max(len(group.runs), 1), _median(final) if final else math.inf,
            _median([r["wall_time_s"] for r in group.runs]))


def ablation_section(groups: Sequence[Group]) -> list[str]:
    ablation = [g for g in groups if g.set_name == "ablation" and g.runs]
    if not ablation:
        return []
    k_max = _max_iterations(ablation)
    header = " | ".join(f"after it. {k}" for k in range(1, k_max + 1))
    lines = ["## Ablation: elite fraction (chimney dz = 3 m)", "",
             "Best violation count after the k-th CEM iteration: median [25 %, 75 %] over seeds "
             "(a run that became feasible keeps 0).", "",
             f"| variant | elites | feasible | {header} | wall time: median (s) |",
             "|---|---|---|" + "---|" * k_max + "---|"]
    for g in ablation:
        per_k = np.array([violations_by_iteration(r, k_max) for r in g.runs])
        cells = []
        for k in range(k_max):
            column = per_k[:, k][np.isfinite(per_k[:, k])]
            cells.append(_median_iqr(column.tolist()))
        lines.append(f"| {g.variant} | {_elites_label(g)} | {_rate(len(g.feasible), len(g.runs))} | "
                     + " | ".join(cells) + f" | {_fmt(_median([r['wall_time_s'] for r in g.runs]))} |")
    best = min(ablation, key=lambda g: _ablation_rank(g, k_max))
    half = [g for g in ablation if _search(g.runs[0]).get("elites") and _search(g.runs[0]).get("population_size")
            and 2 * _search(g.runs[0])["elites"] == _search(g.runs[0])["population_size"]]
    lines.append("")
    rule = "ranked by success rate, then median final violations, then median wall time"
    if half and best is half[0]:
        lines.append(f"Best: **{best.variant}** — {_elites_label(best)}; {rule} — as in the paper (50 % best).")
    elif half:
        b, h = _ablation_rank(best, k_max), _ablation_rank(half[0], k_max)
        lines.append(f"Best: **{best.variant}** — {_elites_label(best)}; {rule}; the paper found 50 % best. "
                     f"{half[0].variant} trails by {100 * (h[0] - b[0]):.0f} percentage points of success and "
                     f"{_fmt(h[1] - b[1])} median final violations.")
    else:
        lines.append(f"Best: **{best.variant}** — {_elites_label(best)}; {rule}; no 50 % variant was run.")
    lines += _ablation_tie_note(ablation, k_max)
    return lines + [""]


def _ablation_tie_note(ablation: Sequence[Group], k_max: int) -> list[str]:
    """Say so when the ranking rests only on wall times that overlap: the ablation then separates nothing."""
    ranks = [_ablation_rank(g, k_max) for g in ablation]
    if len({r[:2] for r in ranks}) > 1:
        return []
    walls = [[r["wall_time_s"] for r in g.runs] for g in ablation]
    quartiles = [np.percentile(w, [25, 75]) for w in walls]
    overlapping = all(q[0] <= _median(w) <= q[1] for w in walls for q in quartiles)
    if not overlapping:
        return []
    runs = [r for g in ablation for r in g.runs]
    first = sum(1 for r in runs if r.get("cem_iterations") == 1)
    return ["", f"All variants tie on success and final violations, and each median wall time lies inside the "
                f"other variants' interquartile ranges: this ablation does not separate the elite fractions here. "
                f"{first} of {len(runs)} runs were feasible in the first CEM iteration, before the elites are used."]


def violated_groups_section(groups: Sequence[Group]) -> list[str]:
    """Constraint groups violated by the best candidate of each failed run, per set/variant."""
    lines = ["## Constraints still violated in failed runs", "",
             "Groups violated by the best candidate of each infeasible run (before the final polish re-solve): "
             "in how many failed runs, and the median number of violated entries in those runs.", ""]
    rows = []
    for g in groups:
        counts: dict[str, list[int]] = {}
        failed = [r for r in g.runs if not r.get("feasible")]
        for r in failed:
            best = best_candidate(r)
            for name, n in (best or {}).get("violated_groups", {}).items():
                if n:
                    counts.setdefault(name, []).append(n)
        for name, ns in sorted(counts.items(), key=lambda kv: (-len(kv[1]), kv[0])):
            rows.append(f"| {g.label} | {name} | {len(ns)}/{len(failed)} | {_fmt(_median(ns))} |")
    if not rows:
        return lines[:2] + ["No failed run with a scored candidate.", ""]
    return lines + ["| set | constraint group | failed runs violating it | violated entries: median |",
                    "|---|---|---|---|", *rows, ""]


def machine_section(summaries: Sequence[dict]) -> list[str]:
    lines = ["## Machine and software", "", "| host | CPU | cores | memory (GiB) | Python | CasADi | Pinocchio "
             "| NumPy | tocsd_ros commit | runs |", "|---|---|---|---|---|---|---|---|---|---|"]
    seen: dict[tuple, int] = {}
    for s in summaries:
        m, v = s.get("machine", {}), s.get("versions", {})
        commit = (v.get("tocsd_ros_commit") or "–")[:10] + (" (modified)" if v.get("tocsd_ros_dirty") else "")
        key = (m.get("hostname", "–"), m.get("cpu_model", "–"), m.get("cores", "–"), m.get("memory_gib", "–"),
               v.get("python", "–"), v.get("casadi", "–"), v.get("pinocchio", "–"), v.get("numpy", "–"), commit)
        seen[key] = seen.get(key, 0) + 1
    lines += ["| " + " | ".join(str(x) for x in key) + f" | {n} |" for key, n in seen.items()]
    solvers = sorted({str(solver) for s in summaries
                      if (solver := s.get("hyperparameters", {}).get("trajopt", {}).get("linear_solver"))})
    here = f"; here Ipopt with {', '.join(solvers)}" if solvers else ""
    return lines + ["", f"Paper: 16-core laptop CPU, Ipopt with HSL MA97{here}.", ""]


def _group_tick(g: Group, n: int) -> str:
    return (f"{g.set_name}\n{g.variant}" if g.variant else g.set_name) + f"\n(n={n})"


def walltime_figure(groups: Sequence[Group], path: Path) -> Path:
    """Box plots of wall time per set/variant: all runs | feasible runs (as the paper's Fig. 3)."""
    import matplotlib

    matplotlib.use("Agg")  # off-screen rendering
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(max(8.0, 2.2 * len(groups)), 4.2), sharey=True)
    for ax, title, pick in ((axes[0], "All runs", lambda g: g.runs),
                            (axes[1], "Successful runs", lambda g: g.feasible)):
        data = [[r["wall_time_s"] for r in pick(g)] for g in groups]
        positions = list(range(1, len(groups) + 1))
        filled = [(p, d) for p, d in zip(positions, data) if d]
        if filled:
            ax.boxplot([d for _, d in filled], positions=[p for p, _ in filled], widths=0.5)
            for p, d in filled:  # the individual runs: few seeds, so show them
                ax.scatter(np.full(len(d), p) + np.linspace(-0.08, 0.08, len(d)), d, s=12, color="black", alpha=0.5,
                           zorder=3)
        for p, d in zip(positions, data):
            if not d:
                ax.text(p, 0.5, "no successful\nruns", ha="center", va="center", fontsize=8, color="grey",
                        transform=ax.get_xaxis_transform())
        ax.set_xticks(positions, [_group_tick(g, len(d)) for g, d in zip(groups, data)], fontsize=8)
        ax.set_xlim(0.4, len(groups) + 0.6)
        ax.set_title(title)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("planning wall time (s)")
    axes[0].set_ylim(bottom=0)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def ablation_figure(groups: Sequence[Group], path: Path) -> Path | None:
    """Best violations after the k-th CEM iteration, median and 25-75 % band per elite fraction (Fig. 4)."""
    ablation = [g for g in groups if g.set_name == "ablation" and g.runs]
    if not ablation:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k_max = _max_iterations(ablation)
    ks = np.arange(1, k_max + 1)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for g in ablation:
        per_k = np.array([violations_by_iteration(r, k_max) for r in g.runs])
        with np.errstate(all="ignore"):
            median = np.nanmedian(per_k, axis=0)
            q25, q75 = np.nanpercentile(per_k, [25, 75], axis=0)
        line, = ax.plot(ks, median, marker="o", label=f"{_elites_label(g)}, n={len(g.runs)}")
        ax.fill_between(ks, q25, q75, color=line.get_color(), alpha=0.2)
    ax.set_xticks(ks)
    ax.set_xlabel("CEM iteration k")
    ax.set_ylabel("best violated constraints after iteration k")
    ax.set_title("Elite-fraction ablation, chimney dz = 3 m (median, 25–75 % band)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def copy_runs(summaries: Sequence[dict], runs_dir: Path) -> int:
    """One JSON per run under ``runs/<set>[/<variant>]/seed_<k>.json``; returns how many were written."""
    from ..io.serialization import json_default as _json_default

    written = 0
    for s in summaries:
        base = runs_dir / s["experiment"] / s["variant"] if s.get("variant") else runs_dir / s["experiment"]
        target = base / f"seed_{s.get('seed')}.json"
        text = json.dumps(s, indent=1, default=_json_default)
        if len(text.encode()) > COPY_SIZE_LIMIT:
            text = json.dumps(s, separators=(",", ":"), default=_json_default)  # smaller, nothing dropped
        if target.is_file() and target.read_text() == text:
            continue  # unchanged (e.g. regenerating from the committed copies)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(text)
        written += 1
    return written


def write_report(summaries: Sequence[dict], docs: Path, source: str) -> Path:
    docs.mkdir(parents=True, exist_ok=True)
    groups = group_runs(summaries)
    walltime_figure(groups, docs / "walltime_boxplots.png")
    ablation_png = ablation_figure(groups, docs / "ablation_violations.png")
    lines = ["# Experiment results (paper Sec. V)", "",
             f"Generated by `tocsd bench report {source}` from {len(summaries)} runs; every run's summary is in "
             f"[`runs/`](runs/) and `tocsd bench report {docs / 'runs'} --docs {docs}` regenerates this page. "
             "Wall times are the planner's own (CEM-MD search, the polish where it ran, physics check; solver "
             "builds in the worker pool happen in the set's first runs).", "",
             "## Success rate and timing", "", *results_table(groups), "",
             *continuous_section(groups), *segments_section(groups),
             "## Against the paper", "",
             *(paper_comparison(groups) or ["No set with a paper target was run."]), "",
             *ablation_section(groups), *violated_groups_section(groups), *machine_section(summaries),
             "## Figures", "",
             "Wall time per set (left: all runs, right: successful runs; as the paper's Fig. 3):", "",
             "![wall time per set](walltime_boxplots.png)", ""]
    if ablation_png is not None:
        lines += ["Best violations after each CEM iteration per elite fraction (as the paper's Fig. 4):", "",
                  "![ablation](ablation_violations.png)", ""]
    readme = docs / "README.md"
    readme.write_text("\n".join(lines))
    return readme


def bench_report(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="tocsd bench report",
                                     description="aggregate experiment runs into docs/results (README, figures, runs/)")
    parser.add_argument("results", help="results directory of `tocsd bench experiments`, or docs/results/runs")
    parser.add_argument("--docs", default="docs/results", help="output directory (default docs/results)")
    args = parser.parse_args(argv)
    start = time.monotonic()
    summaries = load_summaries(Path(args.results))
    if not summaries:
        print(f"no experiment summaries under {args.results}")
        return 1
    docs = Path(args.docs)
    copied = copy_runs(summaries, docs / "runs")
    readme = write_report(summaries, docs, args.results)
    print(f"{len(summaries)} runs -> {readme} (+ figures; {copied} run files written under {docs / 'runs'}) "
          f"in {time.monotonic() - start:.1f} s")
    return 0
