"""pyproject.toml: every dependency bounded on both sides, the installed (tested) versions inside the bounds,
``py.typed`` shipped with both packages."""

from __future__ import annotations

import os
import tomllib
from importlib import metadata

import pytest
from packaging.requirements import Requirement

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
with open(os.path.join(ROOT, "pyproject.toml"), "rb") as f:
    PROJECT = tomllib.load(f)

CORE = [Requirement(r) for r in PROJECT["project"]["dependencies"]]
EXTRAS = PROJECT["project"]["optional-dependencies"]
TESTED_EXTRAS = [Requirement(r) for extra in ("test", "tensorboard") for r in EXTRAS[extra]]


@pytest.mark.parametrize("req", CORE + TESTED_EXTRAS, ids=str)
def test_dependency_has_both_bounds_and_admits_the_installed_version(req):
    ops = {s.operator for s in req.specifier}
    assert ops & {">=", ">", "=="} and ops & {"<", "<=", "=="}, f"{req} needs a lower and an upper bound"
    try:
        installed = metadata.version(req.name)
    except metadata.PackageNotFoundError:
        pytest.skip(f"{req.name} is not installed here")
    assert req.specifier.contains(installed, prereleases=True), f"installed {req.name} {installed} is outside {req}"


def test_gymnax_excludes_the_five_value_step_api():
    (gymnax,) = [r for r in CORE if r.name == "gymnax"]
    assert not gymnax.specifier.contains("0.0.9") and gymnax.specifier.contains("1.1.0")


def test_py_typed_is_shipped_with_both_packages():
    data = PROJECT["tool"]["setuptools"]["package-data"]
    for pkg in ("lsts_jax", "envs_jax"):
        assert "py.typed" in data[pkg]
        assert os.path.isfile(os.path.join(ROOT, pkg, "py.typed"))
