"""The package stands on its own: every file its docstrings cite is in the repository, and every declared
dependency is used."""
import re
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted((ROOT / "jaxves").glob("*.py"))
#: a path into the repository (a top-level folder, or a bare upper-case name such as README.md)
CITED = re.compile(r"\b((?:docs|benchmarks|sweeps|tests|notebooks|reference)/[\w./-]*\w\.(?:md|json|toml|py)"
                   r"|[A-Z][A-Z_]+\.md)\b")
#: dependencies that no module imports by name: jax's compiler, xarray's NetCDF engine (engine="netcdf4")
INDIRECT = {"jaxlib", "netcdf4"}
IMPORT_NAMES = {"pillow": "PIL"}


@pytest.mark.parametrize("source", SOURCES, ids=[p.name for p in SOURCES])
def test_cited_files_exist(source):
    missing = sorted({m for m in CITED.findall(source.read_text()) if not (ROOT / m).exists()})
    assert not missing, f"{source.name} cites files that are not in the repository: {missing}"


def test_every_dependency_is_used():
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    names = {re.split(r"[<>=!~ \[]", d, maxsplit=1)[0].lower() for d in deps}
    code = "\n".join(p.read_text() for p in SOURCES)
    unused = sorted(n for n in names - INDIRECT
                    if not re.search(rf"^\s*(import|from) {IMPORT_NAMES.get(n, n)}\b", code, re.M))
    assert not unused, f"declared in pyproject.toml but never imported: {unused}"


def test_jax_is_new_enough_for_the_sweeps():
    """jaxves.sweep calls jax.shard_map(..., check_vma=), public since jax 0.6.1 (jax.experimental.shard_map
    before, with check_rep)."""
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    bounds = {d.split(">=")[0]: tuple(int(x) for x in d.split(">=")[1].split(".")) for d in deps
              if d.startswith(("jax>=", "jaxlib>="))}
    assert bounds["jax"] == bounds["jaxlib"] >= (0, 6, 1)
    assert "jax.shard_map(" in (ROOT / "jaxves" / "sweep.py").read_text()
