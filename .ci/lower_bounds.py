"""Print the lower bound of every dependency that pyproject.toml declares, as pip constraints (`name==low`).

`make test-oldest` installs the project with these constraints in its own venv and runs the suite there, so
the lower ends of the declared ranges are tested as the constraints file (constraints.txt) tests the upper
ones. Every dependency must have a lower bound (`>=` or `==`); one without is an error, not a silent skip.

    python .ci/lower_bounds.py [pyproject.toml]   # -> stdout
"""

import re
import sys
import tomllib
from pathlib import Path

_REQUIREMENT = re.compile(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*(\[[^\]]*\])?\s*([^;]*)(;.*)?$")


def lower_bounds(pyproject):
    """{name: lowest version} of the runtime dependencies and every optional extra (self-references skipped)."""
    project = tomllib.loads(Path(pyproject).read_text())["project"]
    requirements = list(project.get("dependencies", []))
    for extra in project.get("optional-dependencies", {}).values():
        requirements += extra
    out = {}
    for req in requirements:
        m = _REQUIREMENT.match(req)
        if m is None:
            raise SystemExit(f"{pyproject}: cannot read the requirement {req!r}")
        name, specifiers = m.group(1).lower().replace("_", "-"), m.group(3)
        if name == project["name"]:
            continue
        low = [s.strip()[2:].strip() for s in specifiers.split(",") if s.strip()[:2] in (">=", "==")]
        if len(low) != 1:
            raise SystemExit(f"{pyproject}: {req!r} needs exactly one lower bound (>= or ==)")
        if out.get(name, low[0]) != low[0]:
            raise SystemExit(f"{pyproject}: {name} is declared with two lower bounds ({out[name]}, {low[0]})")
        out[name] = low[0]
    return out


def main(argv):
    pyproject = argv[1] if len(argv) > 1 else Path(__file__).resolve().parents[1] / "pyproject.toml"
    for name, low in sorted(lower_bounds(pyproject).items()):
        print(f"{name}=={low}")


if __name__ == "__main__":
    main(sys.argv)
