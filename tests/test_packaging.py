"""The package as installed (issue 22): dependency ranges, the constraints file that pins what `make test`
installs, the lower bounds that `make test-oldest` installs, and the files the wheel ships."""

import importlib.metadata
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
# Their APIs move between minor releases: each needs an upper bound (issue 22).
MOVING = ("jax", "jaxlib", "equinox", "lineax", "optimistix", "opencv-contrib-python-headless", "numpy")


def _name(req):
    return req.name.lower().replace("_", "-")


def _requirements(extras=True):
    reqs = [Requirement(r) for r in PROJECT["dependencies"]]
    if extras:
        for extra in PROJECT["optional-dependencies"].values():
            reqs += [Requirement(r) for r in extra]
    return [r for r in reqs if _name(r) != PROJECT["name"]]


def _pins(path):
    pins = {}
    for line in Path(path).read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==(\S+)", line)
            assert m, f"{path}: not a pin: {line!r}"
            pins[m.group(1).lower().replace("_", "-")] = m.group(2)
    return pins


def _lower_bounds():
    out = subprocess.run(
        [sys.executable, str(ROOT / ".ci" / "lower_bounds.py"), str(ROOT / "pyproject.toml")],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return dict(line.split("==") for line in out.split())


def test_runtime_dependencies_are_ranges_with_upper_bounds_where_apis_move():
    runtime = {_name(r): r.specifier for r in _requirements(extras=False)}
    for name in MOVING:
        spec = runtime[name]
        assert any(s.operator == "<" for s in spec), f"{name} {spec}: needs an upper bound"
        assert not any(s.operator == "==" for s in spec), f"{name} {spec}: pinned, not a range"
    for name, spec in runtime.items():
        assert any(s.operator == ">=" for s in spec), f"{name} {spec}: needs a lower bound"


def test_constraints_pin_every_declared_dependency_inside_its_range():
    pins = _pins(ROOT / "constraints.txt")
    for req in _requirements():
        name = _name(req)
        assert name in pins, f"constraints.txt does not pin {name} (declared {req})"
        assert Version(pins[name]) in req.specifier, f"constraints.txt: {name}=={pins[name]} outside {req}"


def test_lower_bounds_are_inside_the_ranges_and_differ_from_the_pins_where_a_range_is_open():
    lows, pins = _lower_bounds(), _pins(ROOT / "constraints.txt")
    for req in _requirements():
        name = _name(req)
        assert Version(lows[name]) in req.specifier, f"lower bound {lows[name]} of {req} outside it"
    # the two ends of a range are two tested points, not one (jax 0.10.0 vs the pinned 0.10.2)
    assert Version(lows["jax"]) < Version(pins["jax"])
    assert Version(lows["optimistix"]) <= Version(pins["optimistix"])


def test_lower_bounds_refuse_a_dependency_without_one(tmp_path):
    (tmp_path / "pyproject.toml").write_text('[project]\nname = "x"\ndependencies = ["numpy<3"]\n')
    run = subprocess.run(
        [sys.executable, str(ROOT / ".ci" / "lower_bounds.py"), str(tmp_path / "pyproject.toml")],
        capture_output=True,
        text=True,
    )
    assert run.returncode != 0 and "numpy<3" in run.stderr


def test_make_installs_with_the_constraints_and_test_oldest_with_the_lower_bounds():
    make = (ROOT / "Makefile").read_text()
    installs = [line.strip() for line in make.splitlines() if "pip install" in line and "-e" in line]
    assert installs and all(" -c " in line for line in installs), installs
    assert "test-oldest:" in make and "lower_bounds.py" in make


def test_the_installed_versions_are_the_tested_ones():
    """Under make test: the constraints' pins; under make test-oldest (FLATPORT_LOWER_BOUNDS set): the lower
    bounds. Either way the suite ran on the set it claims to have run on."""
    lower = os.environ.get("FLATPORT_LOWER_BOUNDS")
    expected = _pins(lower) if lower else _pins(ROOT / "constraints.txt")
    for req in _requirements(extras=False):
        name = _name(req)
        installed = Version(importlib.metadata.version(name))
        assert installed == Version(expected[name]), (
            f"{name} {installed} installed, {expected[name]} expected"
        )
        assert installed in SpecifierSet(str(req.specifier))


def test_the_package_ships_py_typed():
    tool = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert "py.typed" in tool["package-data"]["flatport"]
    assert (ROOT / "flatport" / "py.typed").is_file()


def test_py_typed_is_in_the_installed_package():
    import flatport

    assert (Path(flatport.__file__).parent / "py.typed").is_file()
