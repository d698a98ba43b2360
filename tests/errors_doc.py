"""The refusal tables of ``docs/errors.md`` read as data, for ``tests/test_bad_inputs.py``:
each row's input (the command line or the Python call, as the page prints it), its whole
message and its exit status; and the rendering of a test case into the page's input form, so
the table and the test's cases are compared both ways."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "errors.md"
#: the sections whose tables are cases of tests/test_bad_inputs.py (the others name their own
#: test files: the controller, plant and durability tables)
SECTIONS = ("Command line", "Outputs, studies, caches and bounds (issue 27)", "Python API")
#: in a documented message, text left out (e.g. the list of registered kinds, which a plugin
#: loaded earlier in the same process extends)
ELLIPSIS = "…"
#: how the page prints the 3000-deep nested value of the ``nested too deeply`` cases
DEEP_SHOWN = "[[[...3000 brackets...]]]"
_CLI_ROW = re.compile(r"^\| (.+?) \| (.+) \| (\d+) \|$")
_API_ROW = re.compile(r"^\| (`.+?) \| (\w+: .+) \|$")


def rows(text: str | None = None) -> dict[str, tuple[str, int | None]]:
    """``{input cell: (message, exit status or None for a Python call)}`` of the tables of
    :data:`SECTIONS`; a repeated input raises (one row per case)."""
    text = DOC.read_text() if text is None else text
    out: dict[str, tuple[str, int | None]] = {}
    section = None
    for line in text.splitlines():
        if line.startswith("## "):
            section = line[3:].strip()
            continue
        if section not in SECTIONS or not line.startswith("| `") and not line.startswith(
                "| "):
            continue
        m = _CLI_ROW.match(line)
        if m and m.group(1).startswith("`"):
            key, msg, code = m.group(1), m.group(2), int(m.group(3))
        else:
            m = _API_ROW.match(line)
            if not m:
                continue
            key, msg, code = m.group(1), m.group(2), None
        if key in out:
            raise ValueError(f"docs/errors.md: two rows for {key}")
        out[key] = (msg, code)
    return out


def cli_input(argv: list[str], env: dict[str, str] | None = None, *,
              deep: str | None = None) -> str:
    """The page's input cell of a command-line case: ```jaxftc ARGV``` (shell-quoted, the
    test folder written ``DIR``), with ``VAR=value`` in front for an environment case."""
    shown = [a.replace(deep, DEEP_SHOWN) if deep else a for a in argv]
    pre = "".join(f"{k}={shlex.quote(v)} " for k, v in (env or {}).items())
    return f"`{pre}jaxftc {shlex.join(shown)}`"


def _normalise(s: str) -> str:
    # the memory a machine has free is not the documented machine's
    return re.sub(r"more than the [0-9.]+ [kMGTP]?B available", "more than the N B available",
                  s)


def same_message(documented: str, actual: str, folder: str) -> bool:
    """``actual`` is the whole ``documented`` message, its ``DIR`` being ``folder`` and each
    :data:`ELLIPSIS` any text."""
    doc = _normalise(documented.replace("DIR", folder))
    pattern = ".*?".join(re.escape(p) for p in doc.split(ELLIPSIS))
    return re.fullmatch(pattern, _normalise(actual), flags=re.S) is not None
