"""The architecture, checked: layer contracts (import-linter, configured in pyproject.toml), no
import cycles between modules, and the public API a notebook user reaches."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_import_contracts_hold():
    """cosim imports nothing from dropfoot; each layer imports only the layers below it; what
    the FMUs run needs only numpy; only the CLI parses arguments."""
    lint_imports = Path(sys.executable).parent / "lint-imports"
    if not lint_imports.exists():
        pytest.skip("import-linter is not installed")
    done = subprocess.run([str(lint_imports), "--config", str(ROOT / "pyproject.toml"),
                           "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    assert "0 broken" in done.stdout


def _strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's algorithm, iteratively: every strongly connected component of size > 1."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    found: list[list[str]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_no_import_cycles_between_modules():
    """No module imports itself through others, function-local imports counted."""
    grimp = pytest.importorskip("grimp")
    graph = grimp.build_graph("dropfoot", "cosim")
    edges = {m: set(graph.find_modules_directly_imported_by(m)) for m in graph.modules}
    # a package's __init__ re-exporting its modules is not a cycle of code
    for module in edges:
        edges[module] = {m for m in edges[module] if not module.startswith(m + ".")}
    assert _strongly_connected(edges) == []


def test_the_cycle_finder_finds_a_cycle():
    assert _strongly_connected({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _strongly_connected({"a": {"b"}, "b": set()}) == []


def test_the_public_api():
    """``import dropfoot`` gives the API without importing the simulators: they load on use."""
    code = ("import sys, dropfoot; before = {'dropfoot.api', 'dropfoot.sim.cosimulation', "
            "'pandas', 'fmpy'} & set(sys.modules); "
            "assert callable(dropfoot.simulate) and callable(dropfoot.optimize); "
            "assert dropfoot.Scenario.__name__ == 'Scenario'; print(sorted(before))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"
    import dropfoot

    assert set(dropfoot.__all__) >= {"simulate", "evaluate", "optimize", "build_fmus",
                                     "validate_fmu", "Scenario", "Run"}
    with pytest.raises(AttributeError):
        dropfoot.no_such_thing  # noqa: B018
