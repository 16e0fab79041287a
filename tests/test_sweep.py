"""Sweeps: resume after SIGKILL, broken files, duplicates, parameter changes, Ray, report."""

import contextlib
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time

import pytest
import shapes
from helpers import assert_error_line, run_cli

from wiregrasp_batch.cli import main

# two trials per grasp, one round: the sweep's rows, not the race (tests/test_answer.py)
FAST = ["--backend", "mujoco", "--lift-s", "0.3", "--settle-s", "0.05", "--lift-ramp-s", "0.02",
        "--max-combinations", "4", "--trials", "2", "--fixed-trials", "--workers", "1", "--quiet"]


def make_parts(folder, n=3, broken=True, duplicate=True):
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(n):
        shapes.write_binary_stl(folder / f"box{k}.stl", shapes.square(30.0 + 4 * k, 8.0))
    if duplicate:
        (folder / "sub").mkdir(exist_ok=True)
        shutil.copy(folder / "box0.stl", folder / "sub" / "copy_of_box0.STL")
    if broken:
        (folder / "broken.stl").write_bytes(b"solid nothing here\n")
    return folder


def rows(db, sql):
    with sqlite3.connect(db) as c:
        return c.execute(sql).fetchall()


def sweep(*args, capsys=None):
    code = main(["sweep", *map(str, args), *FAST])
    if capsys is not None:
        capsys.readouterr()
    return code


def test_broken_file_duplicates_resume_and_params(tmp_path, capsys):
    parts = make_parts(tmp_path / "in")
    out = tmp_path / "out"
    db = out / "results.sqlite"
    assert sweep(parts, "--out", out, capsys=capsys) == 1  # one part failed
    status = dict(rows(db, "SELECT path, status FROM parts"))
    assert sorted(os.path.basename(p) for p in status) == ["box0.stl", "box1.stl", "box2.stl",
                                                           "broken.stl"]
    assert [s for p, s in status.items() if p.endswith("broken.stl")] == ["error"]
    err = rows(db, "SELECT error FROM parts WHERE status='error'")[0][0]
    assert err == "not an STL file (neither a binary STL nor ASCII 'solid ... facet')"
    # The duplicate is recorded once, under both paths.
    assert rows(db, "SELECT COUNT(*) FROM part_paths")[0][0] == 5
    assert rows(db, "SELECT COUNT(*) FROM combinations")[0][0] == 12
    before = rows(db, "SELECT sha256, finished_at FROM parts ORDER BY sha256")

    # Rerun: everything skipped, nothing rewritten; the earlier failure still counts.
    assert sweep(parts, "--out", out, capsys=capsys) == 1
    assert rows(db, "SELECT sha256, finished_at FROM parts ORDER BY sha256") == before
    # --retry-errors retries the broken one only.
    assert sweep(parts, "--out", out, "--retry-errors", capsys=capsys) == 1
    after = dict(rows(db, "SELECT sha256, finished_at FROM parts"))
    changed = [s for s, t in before if after[s] != t]
    assert len(changed) == 1

    # A parameter change recomputes every good part under a new params_hash.
    code = main(["sweep", str(parts), "--out", str(out), *FAST, "--fall-threshold-mm", "4"])
    capsys.readouterr()
    assert code == 1
    assert rows(db, "SELECT COUNT(DISTINCT params_hash) FROM parts")[0][0] == 2
    assert rows(db, "SELECT COUNT(*) FROM parts WHERE status='done'")[0][0] == 6


def test_sigkill_mid_sweep_then_resume_loses_and_duplicates_nothing(tmp_path):
    """Killed once a part is stored, its write-ahead log deleted first: every stored part is
    in the database itself (checkpointed as it is stored), nothing half written."""
    parts = make_parts(tmp_path / "in", n=4, broken=False, duplicate=False)
    out = tmp_path / "out"
    db = out / "results.sqlite"
    wal = out / "results.sqlite-wal"
    cmd = [sys.executable, "-m", "wiregrasp_batch", "sweep", str(parts), "--out", str(out),
           *FAST]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.time() + 300
    done = 0
    while time.time() < deadline and proc.poll() is None:
        if db.exists():
            try:
                done = rows(db, "SELECT COUNT(*) FROM parts WHERE status='done'")[0][0]
            except sqlite3.OperationalError:
                done = 0
            # a part stored, and its log emptied into the database
            if done >= 1 and (not wal.exists() or wal.stat().st_size == 0):
                break
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep finished before it could be killed"
    for name in ("results.sqlite-wal", "results.sqlite-shm"):
        with contextlib.suppress(FileNotFoundError):
            os.unlink(out / name)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert rows(db, "PRAGMA quick_check") == [("ok",)]
    kept = rows(db, "SELECT sha256, finished_at FROM parts WHERE status='done'")
    assert 1 <= len(kept) < 4
    n_comb_kept = rows(db, "SELECT COUNT(*) FROM combinations")[0][0]
    assert n_comb_kept == 4 * len(kept)  # every part's rows complete, or absent

    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    final = rows(db, "SELECT sha256, finished_at FROM parts WHERE status='done'")
    assert len(final) == 4 and len({s for s, _ in final}) == 4
    assert set(kept) <= set(final)  # finished parts were not recomputed
    assert rows(db, "SELECT COUNT(*) FROM combinations")[0][0] == 16


def test_ray_path_gives_the_same_rows_as_the_local_path(tmp_path, capsys):
    ray = pytest.importorskip("ray")
    parts = make_parts(tmp_path / "in", n=2, broken=True, duplicate=False)
    local, viaray = tmp_path / "local", tmp_path / "ray"
    assert sweep(parts, "--out", local, capsys=capsys) == 1
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        code = main(["sweep", str(parts), "--out", str(viaray), *FAST, "--ray", "auto"])
        capsys.readouterr()
    finally:
        ray.shutdown()
    assert code == 1
    q = ("SELECT p.path, p.status, p.n_combinations, p.n_success, c.idx, c.indices, c.verdict, "
         "c.max_tilt_deg FROM parts p LEFT JOIN combinations c ON c.part_sha256 = p.sha256 "
         "ORDER BY p.path, c.idx")
    a = [(os.path.basename(r[0]),) + r[1:] for r in rows(local / "results.sqlite", q)]
    b = [(os.path.basename(r[0]),) + r[1:] for r in rows(viaray / "results.sqlite", q)]
    assert a == b and len(a) == 9


def test_no_stl_found_is_usage_error(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    code, _, err = run_cli(capsys, "sweep", tmp_path / "empty", "--out", tmp_path / "o", *FAST)
    assert_error_line(code, err, tmp_path / "empty", "no STL files found")
    assert not (tmp_path / "o").exists()  # no store, no lock, no folder


def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def _dump_dom(chromium, url, profile, size=(1400, 1000)):
    """The page's DOM after its scripts ran, as headless Chromium sees it (no network) in a
    window of ``size`` px."""
    r = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                        "--no-first-run", "--disable-background-networking",
                        "--disable-component-update", "--disable-sync",
                        f"--window-size={size[0]},{size[1]}", "--hide-scrollbars",
                        f"--user-data-dir={profile}", "--virtual-time-budget=5000",
                        "--dump-dom", url], capture_output=True, text=True, timeout=120)
    return r.stdout


def _parts_csv(out):
    import csv

    with open(out / "report" / "parts.csv", newline="") as f:
        return {os.path.basename(r["path"]): r for r in csv.DictReader(f)}


def test_report_opens_in_headless_chromium(tmp_path, capsys):
    import re

    parts = make_parts(tmp_path / "in", n=2)
    out = tmp_path / "out"
    sweep(parts, "--out", out, capsys=capsys)
    assert main(["report", str(out)]) == 0
    capsys.readouterr()
    index = out / "report" / "index.html"
    for f in ("parts.csv", "combinations.csv"):
        assert (out / "report" / f).stat().st_size > 0
    # parts.csv: each done part's grasp to send, its lower bound and whether it is robust
    table = _parts_csv(out)
    for name in ("box0.stl", "box1.stl"):
        row = table[name]
        assert row["best_grasp"].isdigit() and float(row["best_p_lower"]) > 0
        assert row["robust"] in ("0", "1")
    assert table["broken.stl"]["best_grasp"] == ""
    chromium = _chromium()
    if chromium is None:
        pytest.skip("no Chromium on this machine (.ci/run installs Debian's chromium)")
    dom = _dump_dom(chromium, index.as_uri(), tmp_path / "chrome")
    for name in ("box0.stl", "box1.stl", "broken.stl"):
        assert f'data-part="{name}"' in dom
    # 2 done parts x (Fig. 4 + best grasp) images, all loaded by the browser.
    assert 'data-images="4/4 loaded, 0 failed"' in dom
    # the columns of the answer, and the grasp to send of each done part in its row
    for col in ("best_grasp", "p_lower", "robust", "files"):
        assert f'data-col="{col}"' in dom
    for name in ("box0.stl", "box1.stl"):
        row = re.search(rf'<tr[^>]* data-part="{name}">(.*?)</tr>', dom, re.S).group(1)
        assert f">{table[name]['best_grasp']}</td>" in row
        assert (">yes</td>" if table[name]["robust"] == "1" else ">no</span></td>") in row
        # links to the part's files, relative to the report, to files that exist
        links = re.findall(r'href="(\.\./parts/[^"]+)"', row)
        assert {os.path.basename(h) for h in links} >= {"results.json", "scene.xml",
                                                         "best_grasp.json"}
        for h in links:
            assert (out / "report" / h).resolve().is_file(), h
    # the chart: one bar per done part and the sweep's, drawn from the page itself
    chart = re.search(r'<svg[^>]*data-chart="verdicts".*?</svg>', dom, re.S).group(0)
    assert chart.count('class="success"') == 3
    # sorted by the browser: part names descending, from the page's own address
    dom = _dump_dom(chromium, index.as_uri() + "#sort=-part", tmp_path / "chrome")
    assert 'data-sorted="-part"' in dom
    assert re.findall(r'<tr[^>]* data-part="([^"]+)"', dom) == ["broken.stl", "box1.stl",
                                                               "box0.stl"]


def test_the_report_fits_a_1400_px_window(tmp_path, capsys):
    """A sweep of a part with a 150-character name, a box laid flat and a part without a
    successful grasp, in headless Chromium at 1400 x 1000: the table (units, orientation and
    size columns, a not-robust row and a no-grasp row marked, thumbnails that open full size)
    ends inside the window and the page scrolls no wider than it."""
    import re

    folder = tmp_path / "in"
    folder.mkdir()
    long_name = "bracket_" + "x" * 140 + ".stl"
    shapes.write_binary_stl(folder / long_name, shapes.square(30.0, 8.0))
    shapes.write_binary_stl(folder / "slab.stl", shapes.box(size=(40.0, 8.0, 30.0)))
    out = tmp_path / "out"
    assert main(["sweep", str(folder), "--out", str(out), *FAST, "--orientation", "flat"]) == 0
    nogrip = tmp_path / "in2"
    nogrip.mkdir()
    shapes.write_binary_stl(nogrip / "short_tips.stl", shapes.square(34.0, 8.0))
    assert main(["sweep", str(nogrip), "--out", str(out), *FAST, "--tip-length-mm", "0.2"]) == 0
    assert main(["report", str(out)]) == 0
    capsys.readouterr()
    page = (out / "report" / "index.html").read_text()
    for col in ("units", "orientation", "size", "robust", "p_lower"):
        assert f'data-col="{col}"' in page
    slab = re.search(r'<tr([^>]*) data-part="slab.stl">(.*?)</tr>', page, re.S)
    assert slab.group(1) == ' class="weak"'  # 2 fixed trials: not robust
    assert ">mm</td>" in slab.group(2) and ">flat</td>" in slab.group(2)
    size = re.search(r'<td data-v="([0-9.]+)">([0-9. x]+)</td>', slab.group(2))
    dims = [float(v) for v in size.group(2).split(" x ")]
    assert dims[2] == 8.0 and sorted(dims[:2]) == [30.0, 40.0]  # laid on its 40 x 30 face
    assert float(size.group(1)) == 40.0
    assert '<tr class="nogrip" data-part="short_tips.stl">' in page
    assert 'target="_blank" title="Fig. 4: click to enlarge"' in page
    chromium = _chromium()
    if chromium is None:
        pytest.skip("no Chromium on this machine (.ci/run installs Debian's chromium)")
    dom = _dump_dom(chromium, (out / "report" / "index.html").as_uri(), tmp_path / "chrome")
    fits = re.search(r'data-fits="(\d+) (\d+) (\d+)"', dom)
    assert fits, dom[:500]
    window, page_w, right = map(int, fits.groups())
    assert window == 1400
    assert page_w <= window and right <= window, (window, page_w, right)


def test_report_has_an_explicit_row_for_a_part_without_a_successful_grasp(tmp_path, capsys):
    """Tips too short to reach under the box (0.2 mm): every grasp falls. The part is done,
    with no grasp to send, and the report says so in its row."""
    parts = make_parts(tmp_path / "in", n=1, broken=False, duplicate=False)
    out = tmp_path / "out"
    code = main(["sweep", str(parts), "--out", str(out), *FAST, "--max-combinations", "2",
                 "--tip-length-mm", "0.2"])
    assert code == 0 and main(["report", str(out)]) == 0
    capsys.readouterr()
    row = _parts_csv(out)["box0.stl"]
    assert row["status"] == "done" and row["n_success"] == "0" and row["best_grasp"] == ""
    page = (out / "report" / "index.html").read_text()
    assert '<tr class="nogrip" data-part="box0.stl">' in page
    assert ("no successful grasp: none of 2 succeeded (fall 2, tilt 0, unstable 0)" in page)
    assert "failure modes" in page and "failures.png" in page
    assert "1 without a successful grasp" in page


def test_params_hash_ignores_speed_only_options():
    """Backend, batch size and parking failed worlds change speed, not results: a sweep resumed
    with them changed must not recompute; a physics parameter must."""
    from wiregrasp_batch.params import Config, SimParams

    base = Config().params_hash()
    fast = Config(sim=SimParams(backend="mujoco", max_worlds=64, retire_failed=False,
                                deterministic=True))
    assert fast.params_hash() == base
    assert Config(sim=SimParams(lift_s=5.0)).params_hash() != base
