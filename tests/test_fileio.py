"""Atomic writes: the old file survives a failed write, and no temporary file is left."""

from __future__ import annotations

import json
import math
import os
import stat
from pathlib import Path

import numpy as np
import pytest

from ipi_mav.fileio import (
    atomic_path,
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_text,
    json_clean,
    json_text,
)


def test_write_replaces_and_leaves_nothing_else(tmp_path: Path) -> None:
    target = tmp_path / "table.csv"
    atomic_write_text(target, "a,b\n1,2\n")
    atomic_write_bytes(target, b"c\n")
    assert target.read_bytes() == b"c\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.csv"]


def test_failed_write_keeps_the_old_file_and_removes_the_temporary(tmp_path: Path) -> None:
    target = tmp_path / "params.parm"
    target.write_text("old\n")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("disk full")
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["params.parm"]


def test_temporary_keeps_the_suffix_and_files_follow_the_umask(tmp_path: Path) -> None:
    target = tmp_path / "plot.png"
    with atomic_path(target) as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path and tmp.exists()
        tmp.write_bytes(b"\x89PNG")
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~umask


def test_json_clean_of_number_lists_matches_item_by_item() -> None:
    # the fast path (plain ints, or plain finite floats) and the per-item one agree
    assert json_clean([1.5, 2.0, -3.25]) == [1.5, 2.0, -3.25]
    assert json_clean((1, 2, 3)) == [1, 2, 3]
    assert json_clean([1.5, math.nan, math.inf]) == [1.5, None, None]
    assert json_clean([1, 2.5, True]) == [1, 2.5, True]
    assert json_clean([np.float64(1.5), np.int64(2)]) == [1.5, 2]
    assert json_clean([]) == []
    src = [0.5, 1.5]
    out = json_clean(src)
    assert out == src and out is not src  # a copy, as before


def test_inline_lists_are_the_same_data_on_fewer_lines(tmp_path: Path) -> None:
    data = {"n": 1, "floats": [0.1, math.nan, 2.0], "ints": list(range(5)), "empty": [],
            "nested": {"rows": [[1, 2], {"é": (3, 4)}], "none": {}}, 7: "seven"}
    text = json_text(data, inline_lists=True)
    assert json.loads(text) == json.loads(json.dumps(json_clean(data), indent=2))
    assert '"floats": [0.1, null, 2.0],' in text and '"ints": [0, 1, 2, 3, 4],' in text
    assert '"rows": [\n      [1, 2],\n      {\n        "\\u00e9": [3, 4]\n' in text
    flat = {"a": {"b": "c", "d": None, "e": {}}, "f": 1.5}  # no list: the same text
    assert json_text(flat, inline_lists=True) == json.dumps(flat, indent=2)
    assert (json_text(flat, inline_lists=True, sort_keys=True)
            == json.dumps(flat, indent=2, sort_keys=True))
    atomic_write_json(tmp_path / "s.json", data, inline_lists=True)
    assert (tmp_path / "s.json").read_text() == text + "\n"
    assert json_text({"x": math.nan, "y": [math.inf]}, inline_lists=True) == (
        '{\n  "x": null,\n  "y": [null]\n}')
