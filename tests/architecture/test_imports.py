"""The architecture as tests, so that `make test` (and CI) fails on a violating import.

The layer and independence rules are import-linter contracts in pyproject.toml (also `make lint`);
module-level cycles are checked here on grimp's graph, the one import-linter builds, which counts
imports inside functions and under TYPE_CHECKING (design loops too).
"""

from __future__ import annotations

import graphlib
import subprocess
import sys
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parents[2]


def module_cycle(*packages: str) -> list[str] | None:
    """One import cycle between the modules of `packages`, or None."""
    graph = grimp.build_graph(*packages, include_external_packages=False, cache_dir=None)
    deps = {m: graph.find_modules_directly_imported_by(m) for m in graph.modules}
    try:
        graphlib.TopologicalSorter(deps).prepare()
    except graphlib.CycleError as exc:
        return list(exc.args[1])
    return None


def test_import_linter_contracts_are_kept() -> None:
    lint = Path(sys.executable).with_name("lint-imports")
    proc = subprocess.run([str(lint), "--no-cache"], cwd=ROOT, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert "0 broken" in proc.stdout


def test_no_import_cycle_between_modules() -> None:
    cycle = module_cycle("shared", "services", "deploy")
    assert cycle is None, f"import cycle: {' -> '.join(cycle or [])}"


def test_a_cycle_closed_under_type_checking_or_in_a_function_is_found(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pkg = tmp_path / "loopy"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from loopy import b\n")
    (pkg / "b.py").write_text("def f():\n    from loopy.c import g\n    return g\n")
    (pkg / "c.py").write_text("def g():\n    return 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert module_cycle("loopy") is None
    (pkg / "c.py").write_text("import loopy.a\n")
    cycle = module_cycle("loopy")
    assert cycle is not None and {"loopy.a", "loopy.b", "loopy.c"} <= set(cycle)
