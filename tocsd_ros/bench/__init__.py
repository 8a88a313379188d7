"""``tocsd bench``: benchmarks and experiments (scripts that print numbers, never timed tests)."""
from __future__ import annotations

import sys
from typing import Callable, Sequence


def bench_main(argv: Sequence[str]) -> int:
    from .load import bench_load, bench_shutdown
    from .pool import bench_pool
    from .stage_ocp import bench_stage_ocp
    from .support import bench_support
    from .trajopt import bench_trajopt

    commands: dict[str, Callable[[Sequence[str]], int]] = {"trajopt": bench_trajopt, "pool": bench_pool,
                                                           "load": bench_load, "shutdown": bench_shutdown,
                                                           "support": bench_support, "stage-ocp": bench_stage_ocp}
    try:
        from .experiments import bench_experiments, bench_report

        commands.update(experiments=bench_experiments, report=bench_report)
    except ImportError:
        pass
    if not argv or argv[0] not in commands:
        print(f"usage: tocsd bench {{{','.join(commands)}}} ...", file=sys.stderr)
        return 2
    return commands[argv[0]](list(argv[1:]))
