"""The shape of the package: no import cycles between its modules and packages, layers that
only point down, and no module over about 600 lines.

The import graph is read from the source (every ``import``, module-level and inside
functions alike), so nothing is imported to check it. A node is a top-level module or
package of ``jaxftc`` (``jaxftc.studies`` stands for all of ``jaxftc/studies/``).
"""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "jaxftc"
#: the command-line front end: the library never imports it
CLI = {"jaxftc.cli", "jaxftc.__main__"}
#: the physics at the bottom: plants know no estimator, controller, loop or study
PHYSICS = {"jaxftc.plants", "jaxftc.sv", "jaxftc.linalg", "jaxftc._pytree"}
ABOVE_PHYSICS = {"jaxftc.observers", "jaxftc.controllers", "jaxftc.closedloop",
                 "jaxftc.simulate", "jaxftc.studies", "jaxftc.tuning",
                 "jaxftc.scenarios", "jaxftc.design"}
MAX_LINES = 600
#: modules still over MAX_LINES, each with the size it may not grow past (to split next);
#: the list only shrinks
TOO_LONG: dict[str, int] = {}


def _modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        parts = list(p.relative_to(PKG.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _node(name: str) -> str:
    return ".".join(name.split(".")[:2])


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    g: dict[str, set[str]] = {}
    for name, path in mods.items():
        src = _node(name)
        for n in ast.walk(ast.parse(path.read_text())):
            if isinstance(n, ast.Import):
                targets = [a.name for a in n.names]
            elif isinstance(n, ast.ImportFrom) and n.level == 0 and n.module:
                targets = [n.module] + [f"{n.module}.{a.name}" for a in n.names
                                        if f"{n.module}.{a.name}" in mods]
            else:
                continue
            for t in targets:
                if t.startswith("jaxftc.") and _node(t) != src:
                    g.setdefault(src, set()).add(_node(t))
    return g


def _cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(g.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    assert _cycles(_graph()) == []


def _cli_graph() -> dict[str, set[str]]:
    """The imports between the modules of ``jaxftc/cli/`` (``from jaxftc.cli import studies``
    is an edge to ``jaxftc.cli.studies``, not to the package's ``__init__``)."""
    mods = {m: p for m, p in _modules().items() if m == "jaxftc.cli" or
            m.startswith("jaxftc.cli.")}
    g: dict[str, set[str]] = {}
    for name, path in mods.items():
        for n in ast.walk(ast.parse(path.read_text())):
            if isinstance(n, ast.Import):
                targets = [a.name for a in n.names]
            elif isinstance(n, ast.ImportFrom) and n.level == 0 and n.module:
                subs = [f"{n.module}.{a.name}" for a in n.names if f"{n.module}.{a.name}" in mods]
                targets = subs if len(subs) == len(n.names) else [n.module, *subs]
            else:
                continue
            for t in targets:
                if t in mods and t != name:
                    g.setdefault(name, set()).add(t)
    return g


def test_no_import_cycles_between_cli_modules():
    g = _cli_graph()
    assert "jaxftc.cli.common" in g or "jaxftc.cli.studies" in g  # the graph was read
    assert _cycles(g) == []


def test_python_m_jaxftc_runs_the_cli():
    main = PKG / "__main__.py"
    assert main.exists()
    tree = ast.parse(main.read_text())
    assert any(isinstance(n, ast.ImportFrom) and n.module == "jaxftc.cli" and
               any(a.name == "console" for a in n.names) for n in ast.walk(tree))


def test_no_compatibility_modules():
    """Nothing is released: no old import paths (one name, one home)."""
    gone = ("montecarlo.py", "montecarlo_cli.py", "tuning_cli.py", "runner.py")
    assert [g for g in gone if (PKG / g).exists()] == []


def test_the_library_never_imports_the_cli():
    g = _graph()
    bad = {a: sorted(b & CLI) for a, b in g.items() if a not in CLI and b & CLI}
    assert bad == {}


def test_physics_imports_nothing_above_it():
    g = _graph()
    bad = {a: sorted(g.get(a, set()) & ABOVE_PHYSICS) for a in PHYSICS
           if g.get(a, set()) & ABOVE_PHYSICS}
    assert bad == {}


def test_studies_and_simulation_import_no_front_end():
    g = _graph()
    for a in ("jaxftc.studies", "jaxftc.simulate", "jaxftc.tuning", "jaxftc.design"):
        assert not g.get(a, set()) & (CLI | {"jaxftc.figures", "jaxftc.figures_ch4"}), a


def test_module_sizes():
    sizes = {str(p.relative_to(PKG.parent)): len(p.read_text().splitlines())
             for p in _modules().values()}
    over = {k: v for k, v in sizes.items() if v > MAX_LINES and v > TOO_LONG.get(k, 0)}
    assert over == {}, f"modules over {MAX_LINES} lines: {over}"
    shrunk = {k for k, v in TOO_LONG.items() if sizes.get(k, 0) <= MAX_LINES}
    assert not shrunk, f"drop these from TOO_LONG, they fit now: {sorted(shrunk)}"


def test_python_m_jaxftc_prints_the_version():
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "jaxftc", "--version"], capture_output=True,
                       text=True, timeout=120, cwd=PKG.parent)
    assert r.returncode == 0, r.stderr
    assert "jaxftc" in r.stdout + r.stderr
