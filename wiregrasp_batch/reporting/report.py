"""``report OUT``: a static HTML page and CSVs from a sweep's results.sqlite. Touches files."""

from __future__ import annotations

import csv
import hashlib
import html
import json
import os
import re

from wiregrasp_batch.errors import InputError
from wiregrasp_batch.files import make_dir, write_atomic
from wiregrasp_batch.sweep.store import PART_COLUMNS, Store

_CSS = """body{font-family:sans-serif;margin:1.5em}table{border-collapse:collapse}
td,th{border:1px solid #bbb;padding:4px 8px;text-align:right}td.l,th.l{text-align:left}
tr.error{background:#fdd}img.thumb{height:80px}"""

# Counts images that loaded or failed, so a headless browser can check them from the DOM.
_SCRIPT = """<script>
(function(){var imgs=document.images,ok=0,bad=0,n=imgs.length;
function done(){document.body.setAttribute('data-images',ok+'/'+n+' loaded, '+bad+' failed');}
if(!n){done();return;}
for(var i=0;i<n;i++){var im=imgs[i];
 if(im.complete){if(im.naturalWidth>0)ok++;else bad++;}
 else{im.addEventListener('load',function(){ok++;done();});
      im.addEventListener('error',function(){bad++;done();});}}
done();})();
</script>"""


_PICTURES = (("candidates.png", "Fig. 4"), ("best_grasp.png", "best grasp"))
_SAFE_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]*")


def _inside(path: str, folder: str) -> bool:
    """Whether ``path``, links resolved, lies in ``folder``."""
    base = os.path.realpath(folder)
    return os.path.commonpath([os.path.realpath(path), base]) == base


def _report_dir(out: str) -> str:
    """OUT/report and OUT/report/img (made), refused if a link or anything but a plain folder
    stands where they go, or if anything leads them out of OUT."""
    rep = os.path.join(out, "report")
    make_dir(os.path.join(rep, "img"), out)
    for d in (rep, os.path.join(rep, "img")):
        if not _inside(d, out):
            raise InputError(d, "leads outside the sweep folder; move it away")
    return rep


def _part_pictures(out: str, rep: str, part: dict) -> list:
    """Copy a part's pictures into the report; returns their links (HTML), and a note (escaped
    text) for each picture a finished part should have and has not.

    The part's folder is OUT/parts/<the last component of its out_dir> whatever the database
    says (out_dir is relative to OUT; rows of older sweeps hold a longer path), and only if that
    name is a plain one; the copies are named from a digest of the part's key.
    """
    done = part["status"] == "done"
    name = os.path.basename(str(part["out_dir"] or "").rstrip("/"))
    if not _SAFE_NAME.fullmatch(name):
        return ["(no part folder: the store names none a sweep makes)"] if done else []
    folder = os.path.join(out, "parts", name)
    if done and not os.path.isdir(folder):
        return [_esc(f"(no pictures: the part folder parts/{name} is missing, moved or "
                     f"deleted)")]
    key = hashlib.sha256(f"{part['sha256']}|{part['params_hash']}".encode(
        "utf-8", "backslashreplace")).hexdigest()[:16]
    links, missing = [], []
    grasps = isinstance(part["n_combinations"], int) and part["n_combinations"] > 0
    for src_name, label in _PICTURES:
        src = os.path.join(folder, src_name)
        if not (os.path.isfile(src) and _inside(src, out)):
            if done and (src_name == "candidates.png" or grasps):
                missing.append(src_name)
            continue
        dst = f"img/{key}-{src_name}"
        with open(src, "rb") as f:
            data = f.read()
        write_atomic(os.path.join(rep, dst), data)
        links.append(f'<a href="{dst}"><img class="thumb" src="{dst}" alt="{label}"></a>')
    if missing:
        links.append(_esc(f"(missing in parts/{name}: {', '.join(missing)})"))
    return links


def _esc(value) -> str:
    """Any value from the database as HTML text (None: empty)."""
    return "" if value is None else html.escape(str(value), quote=True)


def _num(value, fmt: str, scale: float = 1.0) -> str:
    """A number formatted, or whatever else is stored there, escaped."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return f"{scale * value:{fmt}}"
    return _esc(value)


def best_grasps(conn, sha256: str, params_hash: str, n: int = 3) -> list:
    """A part's ``n`` top-ranked combinations: dicts of idx, indices, successes, trials,
    success_probability, p_lower, p_upper (empty when it was not ranked)."""
    cols = ("idx", "indices", "successes", "trials", "success_probability", "p_lower", "p_upper")
    cur = conn.execute(f"SELECT {', '.join(cols)} FROM combinations WHERE part_sha256=? AND "
                       f"params_hash=? AND rank IS NOT NULL ORDER BY rank LIMIT ?",
                       (sha256, params_hash, n))
    return [dict(zip(cols, r, strict=True)) for r in cur]


def _best_cell(best) -> str:
    """The report's cell of a part's best grasps: one line each (every value escaped)."""
    return "<br>".join(
        f"#{_esc(b['idx'])}: {_esc(b['successes'])}/{_esc(b['trials'])}, p "
        f"{_num(b['success_probability'], '.2f')} ({_num(b['p_lower'], '.2f')}-"
        f"{_num(b['p_upper'], '.2f')})" for b in best)


def _row_html(part: dict, links: list, best=()) -> str:
    done = part["status"] == "done"
    modes = (f"fall {_esc(part['n_fall'])}, tilt {_esc(part['n_tilt'])}, unstable "
             f"{_esc(part['n_unstable'])}" if done else "")
    rate = "" if part["success_rate"] is None else _num(part["success_rate"], ".1f", 100) + " %"
    file_name = os.path.basename(str(part["path"]))
    name = file_name + (f" {part['body']}" if part.get("body") else "")
    note = part["error"] or (f"no grasp: {part['no_grasp_reason']}"
                             if part.get("no_grasp_reason") else "")
    cells = [(_esc(name), "l"), (_esc(part["status"]), "l"), (_esc(part["n_candidates"]), ""),
             (_esc(part["n_combinations"]), ""), (rate, ""), (modes, "l"),
             (_best_cell(best), "l"), (_num(part["wall_s"], ".1f"), ""), (_esc(note), "l"),
             (" ".join(links), "l")]
    tds = "".join(f'<td class="{c}">{v}</td>' if c else f"<td>{v}</td>" for v, c in cells)
    cls = "" if done else ' class="error"'
    return f'<tr{cls} data-part="{_esc(file_name)}">{tds}</tr>'


def write_report(out: str) -> dict:
    """Write OUT/report/index.html, parts.csv and combinations.csv; returns counts.

    Trusts nothing in results.sqlite: every value is escaped into the HTML, and every file
    written lies in OUT/report under a name made here. The store is opened for reading only:
    the report changes nothing in it (and a store it refuses gets no report folder beside it).

    Raises
    ------
    InputError
        No results database, or one the store refuses; a link where the report folder goes.
    OSError
        The report cannot be written (its ``filename`` says where).
    """
    db = os.path.join(out, "results.sqlite")
    if not os.path.isfile(db):
        raise InputError(db, "no such results database")
    store = Store(db, create=False, readonly=True)
    # text that is not UTF-8 (an edited file) is shown with its bytes escaped, not refused
    store.conn.text_factory = lambda b: b.decode("utf-8", "backslashreplace")
    try:
        rep = _report_dir(out)
        parts = store.parts()
        cols = [c for c in PART_COLUMNS if c != "summary_json"]

        def write_parts(f):
            w = csv.writer(f)
            w.writerow(cols)
            for p in parts:
                w.writerow([p[c] for c in cols])

        write_atomic(os.path.join(rep, "parts.csv"), write_parts, text=True)
        counted = []

        def write_combinations(f):
            cur = store.conn.execute(
                "SELECT * FROM combinations ORDER BY part_sha256, params_hash, idx")
            w = csv.writer(f)
            w.writerow([d[0] for d in cur.description])
            for r in cur:
                w.writerow(r)
                counted.append(1)

        write_atomic(os.path.join(rep, "combinations.csv"), write_combinations, text=True)
        ranked = "rank" in store.columns.get("combinations", ())
        best = [best_grasps(store.conn, p["sha256"], p["params_hash"]) if ranked else []
                for p in parts]
    finally:
        store.close()
    n_comb = len(counted)
    rows = [_row_html(p, _part_pictures(out, rep, p), b)
            for p, b in zip(parts, best, strict=True)]
    n_done = sum(p["status"] == "done" for p in parts)
    doc = f"""<!doctype html><html><head><meta charset="utf-8"><title>wiregrasp_batch report
</title><style>{_CSS}</style></head><body>
<h1>wiregrasp_batch sweep report</h1>
<p>{len(parts)} parts: {n_done} done, {len(parts) - n_done} failed; {n_comb} combinations.
<a href="parts.csv">parts.csv</a>, <a href="combinations.csv">combinations.csv</a></p>
<table><thead><tr><th class="l">part</th><th class="l">status</th><th>candidates</th>
<th>combinations</th><th>success rate</th><th class="l">failure modes</th>
<th class="l">best grasps: trials succeeded, p (95 % interval)</th><th>time s</th>
<th class="l">error or no grasp</th><th class="l">pictures</th></tr></thead><tbody>
{chr(10).join(rows)}
</tbody></table>
{_SCRIPT}
</body></html>
"""
    write_atomic(os.path.join(rep, "index.html"), doc)
    return {"parts": len(parts), "done": n_done, "combinations": n_comb,
            "index": os.path.join(rep, "index.html"), "params": json.dumps(None)}
