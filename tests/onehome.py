"""Where a name is defined in the package, read from the source with :mod:`ast` (for the "one
name, one home" tests): a module-level assignment or ``def`` counts as a definition unless it
only refers to another name (``X = other.X``, ``X = Y``) or is an import."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "jaxftc"


def _refers(value: ast.AST) -> bool:
    return isinstance(value, (ast.Name, ast.Attribute))


def _literal(value: ast.AST) -> bool:
    try:
        ast.literal_eval(value)
    except ValueError:
        return False
    return True


def definitions(name: str, *, literal: bool = False) -> list[str]:
    """The modules (paths relative to the package) that define ``name`` at module level with
    a value of their own (a literal, a call, a ``def``), each once per definition; with
    ``literal`` only the definitions by a literal value (a number, a tuple of numbers)."""
    out = []
    for p in sorted(PACKAGE.rglob("*.py")):
        for node in ast.parse(p.read_text()).body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                hit = node.name == name
            elif isinstance(node, ast.Assign):
                hit = any(isinstance(t, ast.Name) and t.id == name for t in node.targets) \
                    and not _refers(node.value) and (not literal or _literal(node.value))
            elif isinstance(node, ast.AnnAssign):
                hit = isinstance(node.target, ast.Name) and node.target.id == name \
                    and node.value is not None and not _refers(node.value) \
                    and (not literal or _literal(node.value))
            else:
                hit = False
            if hit:
                out.append(str(p.relative_to(PACKAGE)))
    return out
