"""Live progress display for terminal runs (rich), fed by the planner's progress callback."""
from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from tocsd_ros.core.params import SearchSettings
from tocsd_ros.core.planner import STAGE_COMPILING, STAGE_CONTINUING, Progress as PlanProgress


def objective_text(progress: PlanProgress) -> str:
    """The kept plan's objective value, e.g. "min_time: 4.21" ("-" until one is feasible)."""
    if progress.objective == "feasibility":
        return ""
    value = "-" if progress.best_objective is None else f"{progress.best_objective:.4g}"
    return f"{progress.objective}: {value}"


def stage_text(progress: PlanProgress) -> str | None:
    """The line a report of a stage other than searching gets (None: a search report)."""
    if progress.stage == STAGE_COMPILING:
        return "compiling this robot's derivatives (once a machine, minutes of gcc; not counted against the time limit)"
    if progress.stage == STAGE_CONTINUING and progress.feasible_found:  # min_time's last retimed near miss
        return f"optimising the last retimed near miss on (kept plan: {objective_text(progress)})"
    if progress.stage == STAGE_CONTINUING:
        return f"no feasible candidate; optimising the best one on ({progress.best_violations} violations)"
    return None


class ProgressDisplay:
    """One bar over all candidate evaluations of a plan, plus a line per evaluated candidate."""

    def __init__(self, search: SearchSettings, enabled: bool = True, segments: int = 1) -> None:
        self.enabled = enabled
        self.console = Console(stderr=True)
        self.total = search.population_size * search.max_iterations * segments
        self.bar = Progress(TextColumn("[bold]{task.fields[segment]}CEM it {task.fields[iteration]}"), BarColumn(),
                            TextColumn("{task.completed}/{task.total} candidates"),
                            TextColumn("best violations: {task.fields[best]}"),
                            TextColumn("{task.fields[objective]}"), TimeElapsedColumn(),
                            console=self.console, disable=not enabled)
        self.task = self.bar.add_task("plan", total=self.total, iteration=0, best="-", objective="", segment="")

    def __enter__(self) -> "ProgressDisplay":
        self.bar.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.bar.__exit__(*exc)

    def update(self, progress: PlanProgress) -> None:
        line = stage_text(progress)
        if line is not None:
            if self.enabled:
                self.console.log(line)
            return
        best = progress.best_violations if progress.best_violations >= 0 else "-"
        segment = f"segment {progress.segment}/{progress.segments} " if progress.segments > 1 else ""
        self.bar.update(self.task, completed=progress.evaluated, iteration=progress.iteration, best=best,
                        objective=objective_text(progress), segment=segment)
        c = progress.last_candidate
        if c is not None and self.enabled:
            outcome = f"{c.violations} violations" if c.violations is not None else f"failed ({c.failure})"
            timing = f", {c.solver_iterations} it, {c.solve_time_s:.1f} s" if c.solve_time_s is not None else ""
            self.console.log(f"it {c.iteration} cand {c.index}: {outcome}{timing}; "
                             f"phases {len(c.schedule)}")
