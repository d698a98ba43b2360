"""The LMI solutions on disk (jaxftc.design.stored): read back bit for bit, keyed by every
argument, ignored when damaged, off with the compilation cache."""

from __future__ import annotations

import json

import numpy as np
import pytest

from jaxftc import runtime
from jaxftc.design import stored
from jaxftc.design.lmi import solve_L0, solve_S0

THESIS_DS = np.array([[0.0], [0.0], [1.0], [0.0], [0.0], [-1.0]])


@pytest.fixture
def store(tmp_path, monkeypatch):
    """A fresh store folder for the test (the compile-cache setting points there)."""
    monkeypatch.setitem(runtime.SETTINGS, "compile_cache", str(tmp_path))
    return tmp_path / "jaxftc-design"


def _files(folder):
    return sorted(p.name for p in folder.glob("*.json")) if folder.exists() else []


def test_roundtrip_is_exact():
    x = {"a": np.array([[0.1, -0.0], [np.inf, 1e-310]]), "b": (1, 2.5, None, "s", True),
         "c": [np.float64(np.pi), np.int64(3), -1 + 0.5j], "d": np.arange(3, dtype=np.int32)}
    y = stored.decode(json.loads(json.dumps(stored.encode(x))))
    assert y["a"].tobytes() == x["a"].tobytes() and y["a"].dtype == x["a"].dtype
    assert y["b"] == x["b"] and y["c"] == [np.pi, 3, -1 + 0.5j] and y["d"].dtype == np.int32
    with pytest.raises(TypeError, match="cannot store"):
        stored.encode(object())


def test_solution_read_back_bit_for_bit(store):
    S0, info = solve_S0(np.eye(6), THESIS_DS, 3)
    assert _files(store) and "stored" not in info
    S0b, infob = solve_S0(np.eye(6), THESIS_DS, 3)
    assert infob["stored"] is True
    assert S0b.tobytes() == S0.tobytes()
    assert {k: v for k, v in infob.items() if k != "stored"} == info
    # another argument is another problem: solved, and stored beside the first
    S0c, infoc = solve_S0(np.eye(6), THESIS_DS, 3, alpha=3.0)
    assert "stored" not in infoc and len(_files(store)) == 2
    assert not np.allclose(S0c, S0)


def test_damaged_file_is_solved_again(store):
    T3 = np.eye(3)
    C1 = np.eye(3)
    Ds1 = np.array([[0.0], [0.0], [1.0]])
    L0, _ = solve_L0(T3, C1, Ds1)
    (path,) = store.glob("*.json")
    path.write_text("{not json")
    L0b, info = solve_L0(T3, C1, Ds1)
    assert "stored" not in info and L0b.tobytes() == L0.tobytes()
    assert solve_L0(T3, C1, Ds1)[1]["stored"] is True  # rewritten


def test_off_with_the_compile_cache(tmp_path, monkeypatch):
    monkeypatch.setitem(runtime.SETTINGS, "compile_cache", None)
    assert stored.folder() is None
    _, info = solve_S0(np.eye(6), THESIS_DS, 3)
    _, info2 = solve_S0(np.eye(6), THESIS_DS, 3)
    assert "stored" not in info and "stored" not in info2
    assert not list(tmp_path.rglob("*.json"))
