"""Figures and the HTML animation, from the saved flat-walk trajectory (no solve needed).

The fixture comes from ``test/data/make_fixture.py``. The HTML page is loaded in headless Chromium
(installed by ``make setup``); its screenshot is kept in ``test/artifacts/`` for a human to look at.
"""
from __future__ import annotations

import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parent / "data" / "flat_walk_trajectory.npz"
ARTIFACTS = Path(__file__).resolve().parent / "artifacts"
FIGURES = ("gait", "snapshots", "base", "forces", "torques", "cem")
MIN_BYTES = {"snapshots": 150_000}  # the robot drawings; plots are >= 20 kB
MIN_PIXEL_STD = 10.0  # of 0..255 grey levels: a blank or single-colour image is ~0


@pytest.fixture(scope="module")
def fixture():
    from tocsd_ros.core.environment import make_environment
    from tocsd_ros.core.robot import load_robot
    from tocsd_ros.io.render import load_trajectory_files

    trajectory, _ = load_trajectory_files(DATA)
    return trajectory, make_environment("handrails"), load_robot("talos")  # rails: more surfaces to draw


def _fake_plan(trajectory):
    """A PlanResult around the fixture with a made-up CEM history (two iterations, one failure)."""
    from tocsd_ros.core.errors import ErrorCode
    from tocsd_ros.core.planner import CandidateRecord, PlanResult

    def record(iteration, index, violations):
        return CandidateRecord(iteration, index, [], float(violations or math.nan), violations,
                               None if violations is not None else "worker crashed", None, None, None, {})

    candidates = [record(1, i, v) for i, v in enumerate([7, 3, None, 12])]
    candidates += [record(2, i, v) for i, v in enumerate([2, 0, 5, 4])]
    return PlanResult("test", ErrorCode.SUCCESS, "ok", True, 0, trajectory, [], 1.0, 2, 8, [3, 0], candidates,
                      None, 1, "handrails")


@pytest.fixture(scope="module")
def rendered(fixture, tmp_path_factory):
    from tocsd_ros.io.render import render_plan

    trajectory, environment, robot = fixture
    out = tmp_path_factory.mktemp("figures")
    paths = render_plan(_fake_plan(trajectory), environment, robot, out)
    return out, paths


def test_fixture_is_small_and_consistent(fixture):
    trajectory, _, robot = fixture
    assert DATA.stat().st_size + DATA.with_suffix(".json").stat().st_size < 1_000_000
    assert trajectory.q.shape == (len(trajectory.times), robot.model.nq)
    assert trajectory.forces.shape == (len(trajectory.times) - 1, len(trajectory.end_effectors), 3)
    assert math.isclose(sum(p.duration for p in trajectory.schedule), trajectory.duration, abs_tol=1e-9)


def test_contact_intervals_end_on_phase_boundaries(fixture):
    from tocsd_ros.io.figures import contact_intervals, phase_boundaries

    trajectory = fixture[0]
    edges = {0.0, trajectory.duration, *phase_boundaries(trajectory)}
    for e in range(len(trajectory.end_effectors)):
        for start, end, surface in contact_intervals(trajectory, e):
            assert any(math.isclose(start, b, abs_tol=1e-9) for b in edges)
            assert any(math.isclose(end, b, abs_tol=1e-9) for b in edges)
            assert trajectory.surface_names[surface] == "ground"
    # the feet alternate: the left foot is lifted during phase 2, the right one during phase 4
    left = contact_intervals(trajectory, trajectory.end_effectors.index("left_foot"))
    assert [(round(a, 6), round(b, 6)) for a, b, _ in left] == [(0.0, 0.3), (0.8, 1.9)]


def test_friction_margins_only_in_contact(fixture):
    from tocsd_ros.io.figures import friction_margins

    trajectory, environment, _ = fixture
    margins = friction_margins(trajectory, environment)
    assert np.array_equal(np.isfinite(margins), trajectory.contact[:-1])
    k, e = 5, trajectory.end_effectors.index("right_foot")  # single support on the right foot, ground mu 0.8
    fx, fy, fz = trajectory.forces[k, e]
    # the TO's 4-sided pyramid on the ground (axis_u = x): min(f_n, mu f_n - |f_x|, mu f_n - |f_y|)
    assert margins[k, e] == pytest.approx(min(fz, 0.8 * fz - abs(fx), 0.8 * fz - abs(fy)))
    assert margins[k, e] > 100.0  # carrying the robot


def test_every_figure_is_a_non_trivial_png(rendered):
    from PIL import Image

    out, paths = rendered
    assert sorted(p.name for p in paths) == sorted([f"{n}.png" for n in FIGURES] + ["animation.html"])
    for name in FIGURES:
        path = out / f"{name}.png"
        assert path.stat().st_size >= MIN_BYTES.get(name, 20_000), name
        with Image.open(path) as image:
            image.verify()  # a complete, valid PNG
        with Image.open(path) as image:
            assert image.width >= 600 and image.height >= 300, (name, image.size)
            grey = np.asarray(image.convert("L"), float)
        assert grey.std() > MIN_PIXEL_STD, (name, grey.std())


def test_a_plan_in_segments_draws_its_searches_one_after_the_other(fixture, tmp_path):
    import dataclasses

    from PIL import Image

    from tocsd_ros.core.composition import iteration_offsets
    from tocsd_ros.io.figures import plot_cem

    plan = _fake_plan(fixture[0])
    second = [dataclasses.replace(c, segment=2) for c in plan.candidates]
    composed = dataclasses.replace(plan, candidates=plan.candidates + second, best_violations_per_iteration=[3, 0, 5, 1],
                                   segment_count=2, segments=[{"segment": 1, "cem_iterations": 2},
                                                              {"segment": 2, "cem_iterations": 2}])
    assert iteration_offsets(composed.segments) == {1: 0, 2: 2}
    assert iteration_offsets(plan.segments) == {1: 0}
    with Image.open(plot_cem(composed, tmp_path / "cem.png")) as image:
        assert np.asarray(image.convert("L"), float).std() > MIN_PIXEL_STD


def test_snapshots_show_a_robot(rendered):
    """Dark robot links cover a real part of the snapshot strip (not just surfaces and axes)."""
    from PIL import Image

    with Image.open(rendered[0] / "snapshots.png") as image:
        grey = np.asarray(image.convert("L"), float)
    assert (grey < 80).mean() > 0.03


def test_render_main_on_trajectory_files(tmp_path, capsys):
    from tocsd_ros.io.render import render_main

    assert render_main([str(DATA), "--out", str(tmp_path)]) == 0
    written = sorted(p.name for p in tmp_path.iterdir())
    assert written == sorted([f"{n}.png" for n in FIGURES if n != "cem"] + ["animation.html"])
    assert render_main([str(tmp_path / "missing.npz"), "--out", str(tmp_path)]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_html_is_self_contained(rendered):
    html = (rendered[0] / "animation.html").read_text()
    assert "<canvas" in html and "tocsd-data" in html
    assert "http://" not in html and "https://" not in html and "<script src" not in html
    assert len(html) < 2_000_000


def _chromium(*args: str, user_dir: Path) -> subprocess.CompletedProcess:
    def run(profile: Path) -> subprocess.CompletedProcess:
        return subprocess.run(
            [shutil.which("chromium"), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
             "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={profile}", "--window-size=1200,800", "--virtual-time-budget=1000", *args],
            capture_output=True, text=True, timeout=120)

    try:
        return run(user_dir)
    except subprocess.TimeoutExpired:
        # Seen once in a fresh-clone run (2026-12-18): a --screenshot that never returned after the same
        # page's --dump-dom had drawn; rerunning the file passed. One more try, with a fresh profile.
        return run(user_dir.with_name(user_dir.name + "-retry"))


@pytest.mark.skipif(shutil.which("chromium") is None,
                    reason="chromium is not installed (make setup installs it as root: apt-get install chromium)")
def test_html_animation_draws_in_headless_chromium(rendered, tmp_path):
    from PIL import Image

    url = (rendered[0] / "animation.html").as_uri()
    dom = _chromium("--dump-dom", url, user_dir=tmp_path / "profile-dom")
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert "<canvas" in dom.stdout
    assert 'data-tocsd-drawn="frames=' in dom.stdout, "the page's script did not draw a frame"
    shot = tmp_path / "html_screenshot.png"
    run = _chromium(f"--screenshot={shot}", url, user_dir=tmp_path / "profile-shot")
    assert run.returncode == 0 and shot.is_file(), run.stderr[-2000:]
    ARTIFACTS.mkdir(exist_ok=True)
    shutil.copy(shot, ARTIFACTS / "html_screenshot.png")
    with Image.open(shot) as image:
        grey = np.asarray(image.convert("L"), float)
    assert grey.std() > MIN_PIXEL_STD
    assert (grey < 80).mean() > 0.02  # the dark robot links were drawn on the canvas


def test_render_main_on_a_recording(fixture, tmp_path):
    """``tocsd render FILE.mcap``: a plan written by recorder.write_plan renders with its CEM figure."""
    from tocsd_ros.core.planner import request_for_scenario
    from tocsd_ros.ros.recorder import write_plan
    from tocsd_ros.io.render import render_main

    plan = _fake_plan(fixture[0])
    plan.scenario = "flat"
    recording = write_plan(plan, request_for_scenario("flat"), tmp_path / "rec")
    assert render_main([str(recording), "--out", str(tmp_path / "out")]) == 0
    written = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert written == sorted([f"{n}.png" for n in FIGURES] + ["animation.html"])


def test_render_uses_the_environment_recorded_in_the_file(fixture, tmp_path, monkeypatch):
    """A plan with a custom surface is drawn against the recorded scene, not the scenario's preset."""
    from tocsd_ros.core.environment import make_surface
    from tocsd_ros.core.planner import request_for_scenario
    from tocsd_ros.io import render
    from tocsd_ros.ros.recorder import write_plan

    block = make_surface("custom_block", (1.2, 0.3, 0.25), (0, 0, 1), (1, 0, 0), 0.3, 0.2, 0.6, (), None,
                         thickness=0.25)
    request = request_for_scenario("flat", extra_surfaces=(block,))
    plan = _fake_plan(fixture[0])
    plan.scenario = "flat"
    recording = write_plan(plan, request, tmp_path / "rec")
    seen = []
    real = render.render_plan
    monkeypatch.setattr(render, "render_plan", lambda result, env, robot, out: seen.append(env) or
                        real(result, env, robot, out))
    assert render.render_main([str(recording), "--out", str(tmp_path / "out")]) == 0
    (environment,) = seen
    assert [s.name for s in environment.surfaces] == [s.name for s in request.environment.surfaces]
    assert "custom_block" in [s.name for s in environment.surfaces]
    assert environment.surfaces[-1].thickness == 0.25
    assert environment.surfaces[-1].origin.tolist() == [1.2, 0.3, 0.25]
