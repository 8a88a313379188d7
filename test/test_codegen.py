"""The derivative cache: a formulation is derived and compiled once per machine, later processes load
its libraries and sparsity patterns without deriving anything, and the key follows what the
functions depend on."""
from __future__ import annotations

import copy
import dataclasses

import casadi as ca
import numpy as np
import pytest

from tocsd_ros.core import codegen
from tocsd_ros.core.robot import load_robot
from tocsd_ros.core.transcription import PARAMETERIZATIONS, ProblemShape, formulation_key, sizes_for

pytestmark = pytest.mark.skipif(not codegen.compiler_available(), reason="needs a C compiler")


def _toy() -> tuple[dict[str, ca.Function], dict[str, ca.Sparsity]]:
    x = ca.SX.sym("x", 3)
    jac = ca.jacobian(ca.vertcat(ca.sin(x[0]) * x[1], x[2] ** 2), x)
    return {"jac": ca.Function("toy_jac", [x], [jac.nz[:]])}, {"jac": jac.sparsity()}


def test_a_formulation_is_derived_once_then_loaded(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("TOCSD_CACHE_DIR", str(tmp_path))
    calls = []

    def make():
        calls.append(1)
        return _toy()

    assert not codegen.is_cached("toy v1")
    first, first_patterns = codegen.cached_derivatives("toy v1", make)
    again, again_patterns = codegen.cached_derivatives("toy v1", make)
    assert len(calls) == 1 and codegen.is_cached("toy v1")
    assert again_patterns["jac"] == first_patterns["jac"] == _toy()[1]["jac"]
    point = np.array([0.3, -1.2, 2.0])
    expected = np.array([np.cos(0.3) * -1.2, np.sin(0.3), 4.0])  # nonzeros, column-major
    np.testing.assert_allclose(np.asarray(again["jac"](point)).ravel(), expected, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(first["jac"](point)).ravel(), expected, rtol=1e-12)
    codegen.cached_derivatives("toy v2", make)  # another formulation: derived again
    assert len(calls) == 2


def test_a_missing_library_is_rebuilt(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("TOCSD_CACHE_DIR", str(tmp_path))
    codegen.cached_derivatives("toy", _toy)
    for library in (tmp_path / "codegen").glob("*.so"):
        library.unlink()
    assert not codegen.is_cached("toy")
    functions, _ = codegen.cached_derivatives("toy", _toy)
    assert codegen.is_cached("toy")
    assert np.asarray(functions["jac"](np.zeros(3))).ravel().tolist() == [0.0, 0.0, 0.0]


def test_the_formulation_key_follows_what_the_functions_depend_on() -> None:
    robot = load_robot("talos")
    sizes = sizes_for(robot, ProblemShape("talos", "tangent", 10, 4))
    key = formulation_key(robot, sizes, PARAMETERIZATIONS["tangent"])
    assert formulation_key(robot, sizes_for(robot, ProblemShape("talos", "tangent", 30, 4)),
                           PARAMETERIZATIONS["tangent"]) == key  # the interval count is not part of it
    assert formulation_key(robot, dataclasses.replace(sizes, n_s=5), PARAMETERIZATIONS["tangent"]) != key
    assert formulation_key(robot, sizes, PARAMETERIZATIONS["quaternion"]) != key
    sphere = dataclasses.replace(robot.collision_spheres[0], radius=robot.collision_spheres[0].radius + 0.01)
    other = copy.copy(robot)
    other.collision_spheres = (sphere,) + tuple(robot.collision_spheres[1:])
    assert formulation_key(other, sizes, PARAMETERIZATIONS["tangent"]) != key
