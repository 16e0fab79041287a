"""``report OUT``: a static HTML page and CSVs from a sweep's results.sqlite. Touches files."""

from __future__ import annotations

import contextlib
import csv
import hashlib
import html
import json
import os
import re
import tempfile

from wiregrasp_batch.errors import InputError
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
    """OUT/report (made), refused if a link or anything else would lead it out of OUT."""
    rep = os.path.join(out, "report")
    for d in (rep, os.path.join(rep, "img")):
        if os.path.islink(d) or (os.path.lexists(d) and not os.path.isdir(d)):
            raise InputError(d, "is not a plain folder inside the sweep folder; move it away")
        os.makedirs(d, exist_ok=True)
        if not _inside(d, out):
            raise InputError(d, "leads outside the sweep folder; move it away")
    return rep


def _write_file(path: str, write, mode: str = "w") -> None:
    """Write through a temporary file and rename: a link at ``path`` is replaced, never
    followed, and a kill never leaves half a file."""
    d = os.path.dirname(path)
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-")
    try:
        text = {} if "b" in mode else {"newline": "", "encoding": "utf-8"}
        with os.fdopen(fd, mode, **text) as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _part_pictures(out: str, rep: str, part: dict) -> list:
    """Copy a part's pictures into the report; returns their links (HTML).

    The part's folder is OUT/parts/<the last component of its out_dir> whatever the database
    says (out_dir is relative to OUT; rows of older sweeps hold a longer path), and only if that
    name is a plain one; the copies are named from a digest of the part's key.
    """
    name = os.path.basename(str(part["out_dir"] or "").rstrip("/"))
    if not _SAFE_NAME.fullmatch(name):
        return []
    folder = os.path.join(out, "parts", name)
    key = hashlib.sha256(f"{part['sha256']}|{part['params_hash']}".encode(
        "utf-8", "backslashreplace")).hexdigest()[:16]
    links = []
    for src_name, label in _PICTURES:
        src = os.path.join(folder, src_name)
        if not (os.path.isfile(src) and _inside(src, out)):
            continue
        dst = f"img/{key}-{src_name}"
        with open(src, "rb") as f:
            data = f.read()
        _write_file(os.path.join(rep, dst), lambda g, data=data: g.write(data), "wb")
        links.append(f'<a href="{dst}"><img class="thumb" src="{dst}" alt="{label}"></a>')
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
    written lies in OUT/report under a name made here.
    """
    db = os.path.join(out, "results.sqlite")
    store = Store(db, create=False)
    # text that is not UTF-8 (an edited file) is shown with its bytes escaped, not refused
    store.conn.text_factory = lambda b: b.decode("utf-8", "backslashreplace")
    try:
        parts = store.parts()
        rep = _report_dir(out)
        cols = [c for c in PART_COLUMNS if c != "summary_json"]

        def write_parts(f):
            w = csv.writer(f)
            w.writerow(cols)
            for p in parts:
                w.writerow([p[c] for c in cols])

        _write_file(os.path.join(rep, "parts.csv"), write_parts)
        counted = []

        def write_combinations(f):
            cur = store.conn.execute(
                "SELECT * FROM combinations ORDER BY part_sha256, params_hash, idx")
            w = csv.writer(f)
            w.writerow([d[0] for d in cur.description])
            for r in cur:
                w.writerow(r)
                counted.append(1)

        _write_file(os.path.join(rep, "combinations.csv"), write_combinations)
        best = [best_grasps(store.conn, p["sha256"], p["params_hash"]) for p in parts]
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
    _write_file(os.path.join(rep, "index.html"), lambda f: f.write(doc))
    return {"parts": len(parts), "done": n_done, "combinations": n_comb,
            "index": os.path.join(rep, "index.html"), "params": json.dumps(None)}
