"""docs/api.md's example runs as written, and says what it shows: a grasp found, written,
read back with its number and lifted again to the same verdict."""

import contextlib
import io
import json
import os
import re

import pytest

pytest.importorskip("mujoco")

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")


def _example() -> str:
    with open(os.path.join(ROOT, "docs", "api.md")) as f:
        text = f.read()
    section = text.split("## Example", 1)[1].split("\n## ", 1)[0]
    (code,) = re.findall(r"```python\n(.*?)```", section, re.S)
    return code


def test_the_api_example_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("WIREGRASP_CACHE_DIR", str(tmp_path / "cache"))
    out = io.StringIO()
    names = {}
    with contextlib.redirect_stdout(out):
        exec(compile(_example(), "docs/api.md", "exec"), names)  # noqa: S102
    printed = out.getvalue()
    doc = json.loads((tmp_path / "best_grasp.json").read_text())
    best = doc["grasps"][0]
    assert doc["placement"]["orientation"] == "flat" and doc["part"]["units"] == "mm"
    assert f"send grasp {best['grasp']}" in printed
    assert best["robust"] is True and best["trials"] == 35  # the block is a sure grasp
    assert f"again: success grasp {best['grasp']}" in printed
    given = names["given"]
    assert given.ids.tolist() == [best["grasp"]] and given.placement == doc["placement"]
    assert len([ln for ln in printed.splitlines() if "bend on the bed" in ln]) == 4
