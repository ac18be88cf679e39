"""The committed lock (``constraints.txt``) against ``pyproject.toml`` and the installed set.

``constraints.txt`` pins every package of a fresh resolve of ``.[test,wandb]`` (made by
``.ci/refresh-constraints``); CI installs with it (``pip install -c constraints.txt``). Two checks:

- `mismatches_with_pyproject`: every requirement of ``pyproject.toml`` (runtime and extras) and of
  ``requirements-deploy.txt`` is pinned, at a version its bounds allow (tests/test_packaging.py);
- `mismatches_with_installed`: what is installed in this environment is what the lock pins
  (``python tests/lockfile.py --installed``, run by ``.ci/run`` after the install).
"""

from __future__ import annotations

import sys
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "constraints.txt"
PYPROJECT = ROOT / "pyproject.toml"
DEPLOY = ROOT / "requirements-deploy.txt"


def read_lock(path: Path = LOCK) -> dict[str, Version]:
    """name (canonical) -> pinned version, from ``name==version`` lines (comments skipped)."""
    pins = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        req = Requirement(line)
        spec = list(req.specifier)
        if len(spec) != 1 or spec[0].operator != "==":
            raise ValueError(f"{path}:{n}: expected 'name==version', got {line!r}")
        pins[canonicalize_name(req.name)] = Version(spec[0].version)
    return pins


def project_requirements() -> list[tuple[str, Requirement]]:
    """(where, requirement) of pyproject.toml's dependencies, its extras and requirements-deploy.txt."""
    project = tomllib.loads(PYPROJECT.read_text())["project"]
    out = [("dependencies", Requirement(r)) for r in project["dependencies"]]
    for extra, reqs in project.get("optional-dependencies", {}).items():
        out += [(f"optional-dependencies.{extra}", Requirement(r)) for r in reqs]
    for line in DEPLOY.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            out.append((DEPLOY.name, Requirement(line)))
    return out


def mismatches_with_pyproject(pins: dict[str, Version] | None = None) -> list[str]:
    pins = read_lock() if pins is None else pins
    problems = []
    for where, req in project_requirements():
        name = canonicalize_name(req.name)
        if name not in pins:
            problems.append(f"{where}: {req} is not pinned in {LOCK.name} (run .ci/refresh-constraints)")
        elif not req.specifier.contains(pins[name], prereleases=True):
            problems.append(f"{where}: {req} does not allow the locked {req.name}=={pins[name]} "
                            f"(change the bound or run .ci/refresh-constraints)")
    return problems


def mismatches_with_installed(pins: dict[str, Version] | None = None) -> list[str]:
    pins = read_lock() if pins is None else pins
    installed = {canonicalize_name(d.metadata["Name"]): Version(d.version) for d in metadata.distributions()}
    problems = []
    for name, version in sorted(pins.items()):
        have = installed.get(name)
        # torch's CPU wheel is "2.13.0+cpu": a pin without a local label matches it (PEP 440)
        if have is None or Version(have.public) != version or (version.local and have != version):
            problems.append(f"{name}: the lock pins {version}, installed: {have or 'nothing'}")
    return problems


if __name__ == "__main__":
    found = mismatches_with_pyproject() + (mismatches_with_installed() if "--installed" in sys.argv else [])
    for p in found:
        print(f"constraints.txt: {p}", file=sys.stderr)
    sys.exit(1 if found else 0)
