"""Build the notebooks (``NN_name.ipynb``) from their percent-format sources (``NN_name.py``).

The ``.py`` files are the source of truth (small diffs, linted by ruff); the ``.ipynb`` files
are generated from them with nbformat's v4 API, with no outputs and deterministic cell ids,
and committed beside them so that they open directly in Jupyter. Regenerate after editing a
source::

    python notebooks/_build.py            # write every NN_*.ipynb
    python notebooks/_build.py --check    # exit 1 if an .ipynb is out of date

Source format (the subset of jupytext's "percent" format used here):

- ``# %%`` starts a code cell, ``# %% [markdown]`` a markdown cell;
- a markdown cell's lines are comments: ``# text`` becomes ``text``, a bare ``#`` an empty line;
- lines before the first ``# %%`` are a file header for the ``.py`` only (not in the notebook);
- blank lines at the start and end of a cell are dropped.

No IPython magics: the sources must stay plain Python (the inline matplotlib backend is
ipykernel's default).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import nbformat
from nbformat import v4

HERE = Path(__file__).resolve().parent
#: the notebooks built by this script, in order
SOURCES = sorted(p for p in HERE.glob("[0-9][0-9]_*.py"))

KERNELSPEC = {"display_name": "Python 3", "language": "python", "name": "python3"}
LANGUAGE_INFO = {"name": "python", "pygments_lexer": "ipython3"}


def parse_cells(text: str) -> list[tuple[str, str]]:
    """``[(kind, source)]`` with kind ``"code"`` or ``"markdown"`` from a percent-format text."""
    cells: list[tuple[str, list[str]]] = []
    for line in text.splitlines():
        stripped = line.strip()
        if stripped.startswith("# %%"):
            rest = stripped[4:].strip()
            if rest not in ("", "[markdown]"):
                raise ValueError(f"unsupported cell marker {line!r}: use '# %%' or "
                                 "'# %% [markdown]'")
            cells.append(("markdown" if rest == "[markdown]" else "code", []))
        elif cells:
            cells[-1][1].append(line)
    out = []
    for kind, lines in cells:
        if kind == "markdown":
            md = []
            for ln in lines:
                if ln.strip() == "":
                    md.append("")
                elif ln == "#" or ln.startswith("# "):
                    md.append(ln[2:])
                else:
                    raise ValueError(f"markdown cell line is not a comment: {ln!r}")
            lines = md
        while lines and not lines[0].strip():
            lines = lines[1:]
        while lines and not lines[-1].strip():
            lines = lines[:-1]
        if lines:
            out.append((kind, "\n".join(lines)))
    return out


def build_notebook(source: Path) -> nbformat.NotebookNode:
    """The notebook of one percent-format source, outputs empty, ids ``c00``, ``c01``, ..."""
    cells = []
    for i, (kind, src) in enumerate(parse_cells(Path(source).read_text())):
        cell = v4.new_markdown_cell(src) if kind == "markdown" else v4.new_code_cell(src)
        cell["id"] = f"c{i:02d}"
        cells.append(cell)
    nb = v4.new_notebook(cells=cells, metadata={"kernelspec": dict(KERNELSPEC),
                                                "language_info": dict(LANGUAGE_INFO)})
    nbformat.validate(nb)
    return nb


def target(source: Path) -> Path:
    return Path(source).with_suffix(".ipynb")


def render(nb: nbformat.NotebookNode) -> str:
    return nbformat.writes(nb, version=4) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true",
                    help="only check that every .ipynb matches its source (exit 1 if not)")
    args = ap.parse_args(argv)
    stale = []
    for src in SOURCES:
        text = render(build_notebook(src))
        dst = target(src)
        if dst.is_file() and dst.read_text() == text:
            continue
        stale.append(dst.name)
        if not args.check:
            dst.write_text(text)
    if args.check:
        for name in stale:
            print(f"out of date: {name} (run python notebooks/_build.py)", file=sys.stderr)
        return 1 if stale else 0
    print(f"wrote {len(stale)} notebook(s)" + (f": {', '.join(stale)}" if stale else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
