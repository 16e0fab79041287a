"""``report OUT``: a static HTML page and CSVs from a sweep's results.sqlite. Touches files."""

from __future__ import annotations

import csv
import html
import json
import os
import shutil
import sqlite3

from wiregrasp_batch.sweep.store import PART_COLUMNS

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


def best_grasps(conn, sha256: str, params_hash: str, n: int = 3) -> list:
    """A part's ``n`` top-ranked combinations: dicts of idx, indices, successes, trials,
    success_probability, p_lower, p_upper (empty when it was not ranked)."""
    cols = ("idx", "indices", "successes", "trials", "success_probability", "p_lower", "p_upper")
    cur = conn.execute(f"SELECT {', '.join(cols)} FROM combinations WHERE part_sha256=? AND "
                       f"params_hash=? AND rank IS NOT NULL ORDER BY rank LIMIT ?",
                       (sha256, params_hash, n))
    return [dict(zip(cols, r, strict=True)) for r in cur]


def _best_cell(best) -> str:
    """The report's cell of a part's best grasps: one line each."""
    return "<br>".join(
        f"#{b['idx']}: {b['successes']}/{b['trials']}, p {b['success_probability']:.2f} "
        f"({b['p_lower']:.2f}-{b['p_upper']:.2f})" for b in best)


def write_report(out: str) -> dict:
    """Write OUT/report/index.html, parts.csv and combinations.csv; returns counts."""
    db = os.path.join(out, "results.sqlite")
    if not os.path.exists(db):
        raise FileNotFoundError(db)
    rep = os.path.join(out, "report")
    img_dir = os.path.join(rep, "img")
    os.makedirs(img_dir, exist_ok=True)
    conn = sqlite3.connect(db)
    parts = [dict(zip(PART_COLUMNS, r, strict=True)) for r in conn.execute(
        f"SELECT {', '.join(PART_COLUMNS)} FROM parts ORDER BY path")]
    with open(os.path.join(rep, "parts.csv"), "w", newline="") as f:
        w = csv.writer(f)
        cols = [c for c in PART_COLUMNS if c != "summary_json"]
        w.writerow(cols)
        for p in parts:
            w.writerow([p[c] for c in cols])
    cur = conn.execute("SELECT * FROM combinations ORDER BY part_sha256, params_hash, idx")
    names = [d[0] for d in cur.description]
    n_comb = 0
    with open(os.path.join(rep, "combinations.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        for r in cur:
            w.writerow(r)
            n_comb += 1
    best = {(p["sha256"], p["params_hash"]): best_grasps(conn, p["sha256"], p["params_hash"])
            for p in parts}
    conn.close()

    rows = []
    for p in parts:
        key = f"{p['sha256'][:10]}-{p['params_hash'][:6]}"
        links = []
        for src, label in (("candidates.png", "Fig. 4"), ("best_grasp.png", "best grasp")):
            path = os.path.join(p["out_dir"] or "", src)
            if p["out_dir"] and os.path.exists(path):
                dst = f"img/{key}-{src}"
                shutil.copyfile(path, os.path.join(rep, dst))
                links.append(f'<a href="{dst}"><img class="thumb" src="{dst}" alt="{label}"></a>')
        modes = ""
        if p["status"] == "done":
            modes = f"fall {p['n_fall']}, tilt {p['n_tilt']}, unstable {p['n_unstable']}"
        rate = "" if p["success_rate"] is None else f"{100 * p['success_rate']:.1f} %"
        cls = ' class="error"' if p["status"] == "error" else ""
        name = os.path.basename(p["path"]) + (f" {p['body']}" if p.get("body") else "")
        note = p["error"] or (f"no grasp: {p['no_grasp_reason']}" if p.get("no_grasp_reason")
                              else "")
        cells = [(html.escape(name), "l"),
                 (p["status"], "l"), (p["n_candidates"] if p["n_candidates"] is not None else "",
                                      ""),
                 (p["n_combinations"] if p["n_combinations"] is not None else "", ""),
                 (rate, ""), (modes, "l"),
                 (_best_cell(best[(p["sha256"], p["params_hash"])]), "l"),
                 ("" if p["wall_s"] is None else f"{p['wall_s']:.1f}", ""),
                 (html.escape(note), "l"), (" ".join(links), "l")]
        tds = "".join(f'<td class="{c}">{v}</td>' if c else f"<td>{v}</td>" for v, c in cells)
        rows.append(f'<tr{cls} data-part="{html.escape(os.path.basename(p["path"]))}">{tds}</tr>')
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
    with open(os.path.join(rep, "index.html"), "w") as f:
        f.write(doc)
    return {"parts": len(parts), "done": n_done, "combinations": n_comb,
            "index": os.path.join(rep, "index.html"), "params": json.dumps(None)}
