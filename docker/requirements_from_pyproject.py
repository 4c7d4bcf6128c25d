"""Print the requirements of pyproject.toml's core plus the named extras, one per line, for ``pip install -r``.

The images install dependencies from this list *before* copying the code, so editing the code does not
reinstall them (docker/Dockerfile, docker/Dockerfile.cpu). Standard library only (Python >= 3.11).

    python docker/requirements_from_pyproject.py pyproject.toml hf,openai > requirements.txt
"""

from __future__ import annotations

import sys
import tomllib


def requirements(pyproject: str, extras: list[str]) -> list[str]:
    project = tomllib.load(open(pyproject, "rb"))["project"]
    optional = project.get("optional-dependencies", {})
    unknown = [e for e in extras if e not in optional]
    if unknown:
        raise SystemExit(f"unknown extras {unknown}; pyproject.toml has {sorted(optional)}")
    out = list(project.get("dependencies", []))
    for extra in extras:
        out += [r for r in optional[extra] if r not in out]
    return out


if __name__ == "__main__":
    print("\n".join(requirements(sys.argv[1], [e for e in sys.argv[2].split(",") if e])))
