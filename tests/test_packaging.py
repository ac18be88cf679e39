"""The install: bounded dependencies, the committed lock agreeing with them, the deploy-only set."""

from __future__ import annotations

import pytest
from lockfile import DEPLOY, mismatches_with_pyproject, project_requirements, read_lock
from packaging.requirements import Requirement
from packaging.version import Version


def test_every_runtime_dependency_has_an_upper_bound():
    for where, req in project_requirements():
        ops = {s.operator for s in req.specifier}
        assert ops & {"<", "<=", "==", "~="}, f"{where}: {req} has no upper bound"


def test_lock_agrees_with_pyproject():
    assert mismatches_with_pyproject() == []
    pins = read_lock()
    assert {"torch", "rsl-rl-lib", "mujoco", "gymnasium", "wandb", "pytest"} <= set(pins)
    assert pins["rsl-rl-lib"].major == 6


def test_lock_check_catches_disagreement():
    pins = read_lock()
    pins["rsl-rl-lib"] = Version("5.5.1")  # what the project was built on, outside >=6.1,<7
    found = mismatches_with_pyproject(pins)
    assert len(found) == 1 and "rsl-rl-lib" in found[0] and "5.5.1" in found[0]
    del pins["rsl-rl-lib"]
    assert "is not pinned" in mismatches_with_pyproject(pins)[0]


def test_lock_lines_must_be_exact_pins(tmp_path):
    bad = tmp_path / "constraints.txt"
    bad.write_text("numpy==2.4.6\ntorch>=2\n")
    with pytest.raises(ValueError, match="constraints.txt:2: expected 'name==version'"):
        read_lock(bad)


def test_deploy_requirements_are_pyprojects_bounds():
    """requirements-deploy.txt is a subset of the runtime dependencies, with the same bounds."""
    runtime = {r.name.lower(): r for w, r in project_requirements() if w == "dependencies"}
    deploy = [r for w, r in project_requirements() if w == DEPLOY.name]
    assert {r.name for r in deploy} == {"numpy", "mujoco", "onnxruntime", "gymnasium"}
    for r in deploy:
        assert r.specifier == runtime[r.name.lower()].specifier, r
    assert Requirement("torch").name not in {r.name for r in deploy}
