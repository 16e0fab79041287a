"""``report OUT``: a static HTML page and CSVs from a sweep's results.sqlite (and the rate of its
last run, OUT/sweep.json). Touches files."""

from __future__ import annotations

import csv
import hashlib
import html
import os
import re

from wiregrasp_batch.errors import InputError
from wiregrasp_batch.files import copy_atomic, inside, make_dir, write_atomic
from wiregrasp_batch.sweep.rate import RATE_NAME, read_rate, sentence
from wiregrasp_batch.sweep.store import PART_COLUMNS, Store

# The table fits the window (fixed layout over its whole width: columns of set shares, every
# cell's text wrapping, thumbnails scaled to their column), whatever the parts' names and notes.
_CSS = """body{font-family:sans-serif;margin:1em 1.5em;font-size:14px}
table{border-collapse:collapse;width:100%;table-layout:fixed}
td,th{border:1px solid #bbb;padding:3px 5px;text-align:right;vertical-align:top;
overflow-wrap:anywhere;word-break:break-word}td.l,th.l{text-align:left}
th{cursor:pointer;background:#eee;font-size:13px}th[aria-sort]{background:#dde}
tr.error{background:#fdd}tr.nogrip{background:#fec}tr.weak{background:#fff3c8}
td .flag{font-weight:bold;color:#b00}td a.file{display:block}
img.thumb{width:100%;max-width:220px;height:auto;display:block;margin-bottom:4px;
border:1px solid #ccc}svg#chart{max-width:100%;height:auto}
.legend span{display:inline-block;padding:1px 6px;margin-right:6px;border:1px solid #bbb}"""

# Sorts the table by a column: click its header (again: the other way), or open the page as
# index.html#sort=COLUMN (#sort=-COLUMN: descending). Cells sort by their data-v (numbers
# where the column is numeric, empty last), then by text; the sorted column is set as the
# table's data-sorted, for a headless browser to check.
_SORT = """<script>
(function(){var t=document.getElementById('parts');if(!t)return;
var heads=t.tHead.rows[0].cells;
function val(tr,i){var c=tr.cells[i];var v=c.getAttribute('data-v');
 return v===null?c.textContent:v;}
function sort(name,desc){var i=-1;for(var k=0;k<heads.length;k++)
 if(heads[k].getAttribute('data-col')===name)i=k;if(i<0)return;
 var num=heads[i].getAttribute('data-type')==='num';
 var rows=Array.prototype.slice.call(t.tBodies[0].rows);
 rows.sort(function(a,b){var x=val(a,i),y=val(b,i);
  if(num){var fx=x===''?NaN:parseFloat(x),fy=y===''?NaN:parseFloat(y);
   if(isNaN(fx)&&isNaN(fy))return 0;if(isNaN(fx))return 1;if(isNaN(fy))return -1;
   return desc?fy-fx:fx-fy;}
  return desc?y.localeCompare(x):x.localeCompare(y);});
 for(var r=0;r<rows.length;r++)t.tBodies[0].appendChild(rows[r]);
 for(var k=0;k<heads.length;k++)heads[k].removeAttribute('aria-sort');
 heads[i].setAttribute('aria-sort',desc?'descending':'ascending');
 t.setAttribute('data-sorted',(desc?'-':'')+name);}
for(var k=0;k<heads.length;k++)(function(h){h.addEventListener('click',function(){
 sort(h.getAttribute('data-col'),h.getAttribute('aria-sort')==='ascending');});})(heads[k]);
var m=/sort=(-?)([A-Za-z_]+)/.exec(location.hash);if(m)sort(m[2],m[1]==='-');})();
</script>"""

# Counts images that loaded or failed, and measures whether the page fits the window's width
# (``data-fits``: window width, page width, table's right edge, px), so that a headless browser
# can check both from the DOM.
_SCRIPT = """<script>
(function(){var imgs=document.images,ok=0,bad=0,n=imgs.length;
function fits(){var t=document.getElementById('parts');
 var right=t?Math.ceil(t.getBoundingClientRect().right):0;
 document.body.setAttribute('data-fits',window.innerWidth+' '+
  document.documentElement.scrollWidth+' '+right);}
function done(){document.body.setAttribute('data-images',ok+'/'+n+' loaded, '+bad+' failed');
 fits();}
if(!n){done();return;}
for(var i=0;i<n;i++){var im=imgs[i];
 if(im.complete){if(im.naturalWidth>0)ok++;else bad++;}
 else{im.addEventListener('load',function(){ok++;done();});
      im.addEventListener('error',function(){bad++;done();});}}
done();})();
</script>"""


_PICTURES = (("candidates.png", "Fig. 4"), ("best_grasp.png", "best grasp"),
             ("failures.png", "failure modes"))
# A part's files the report links to (where they exist), and its videos (any of these
# extensions).
_FILES = ("results.json", "scene.xml", "best_grasp.json", "combinations.csv")
_VIDEOS = (".mp4", ".gif", ".webm")
_SAFE_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]*")


def _report_dir(out: str) -> str:
    """OUT/report and OUT/report/img (made), refused if a link or anything but a plain folder
    stands where they go (``files.make_dir``: so nothing leads them out of OUT)."""
    rep = os.path.join(out, "report")
    make_dir(os.path.join(rep, "img"), out)
    return rep


def _plain_file(path: str, out: str) -> bool:
    """Whether ``path`` is a plain file (not a link) that lies in OUT, its folders' links
    resolved."""
    return os.path.isfile(path) and not os.path.islink(path) and inside(path, out)


def _part_name(part: dict) -> str | None:
    """The name of a part's folder in OUT/parts: the last component of its out_dir whatever
    the database says (out_dir is relative to OUT; rows of older sweeps hold a longer path),
    and only if that name is a plain one (else None)."""
    name = os.path.basename(str(part["out_dir"] or "").rstrip("/"))
    return name if _SAFE_NAME.fullmatch(name) else None


def _part_links(out: str, part: dict) -> list:
    """Links (HTML) to a part's files in its folder (:data:`_FILES` and its videos), relative
    to the report, so that they work wherever OUT is; only plain files inside OUT."""
    name = _part_name(part)
    if name is None:
        return []
    folder = os.path.join(out, "parts", name)
    try:
        videos = sorted(f for f in os.listdir(folder)
                        if f.lower().endswith(_VIDEOS) and _SAFE_NAME.fullmatch(f))
    except OSError:
        return []
    links = []
    for f in (*_FILES, *videos):
        path = os.path.join(folder, f)
        if _plain_file(path, out):
            links.append(f'<a class="file" href="../parts/{name}/{f}">{f}</a>')
    return links


def _part_pictures(out: str, rep: str, part: dict) -> list:
    """Copy a part's pictures into the report; returns their links (HTML), and a note (escaped
    text) for each picture a finished part should have and has not.

    The part's folder is OUT/parts/:func:`_part_name`; the copies are named from a digest of
    the part's key.
    """
    done = part["status"] == "done"
    name = _part_name(part)
    if name is None:
        return ["(no part folder: the store names none a sweep makes)"] if done else []
    folder = os.path.join(out, "parts", name)
    if done and not os.path.isdir(folder):
        return [_esc(f"(no pictures: the part folder parts/{name} is missing, moved or "
                     f"deleted)")]
    key = hashlib.sha256(f"{part['sha256']}|{part['params_hash']}".encode(
        "utf-8", "backslashreplace")).hexdigest()[:16]
    links, missing = [], []
    grasps = isinstance(part["n_combinations"], int) and part["n_combinations"] > 0
    found = {n for n, _ in _PICTURES if _plain_file(os.path.join(folder, n), out)}
    if done and "candidates.png" not in found:
        missing.append("candidates.png")
    if done and grasps and not found & {"best_grasp.png", "failures.png"}:
        # the answer's picture: the best grasp, or the failure modes of a part without one
        missing.append("best_grasp.png" if part.get("best_grasp") is not None
                       else "failures.png")
    for src_name, label in _PICTURES:
        src = os.path.join(folder, src_name)
        if src_name not in found:
            continue
        dst = f"img/{key}-{src_name}"
        try:
            copy_atomic(src, os.path.join(rep, dst))  # never through a link put there since
        except OSError:
            missing.append(src_name)  # gone or replaced while the report was written
            continue
        links.append(f'<a href="{dst}" target="_blank" title="{label}: click to enlarge">'
                     f'<img class="thumb" src="{dst}" alt="{label}"></a>')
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


def best_grasps(conn, sha256: str, params_hash: str, n: int = 3, numbered: bool = True) -> list:
    """A part's ``n`` top-ranked combinations: dicts of grasp (its number; the row index in
    stores without numbers, or an older layout read as it is: not ``numbered``), indices,
    successes, trials, success_probability, p_lower, p_upper (empty when it was not
    ranked)."""
    cols = ("grasp", "indices", "successes", "trials", "success_probability", "p_lower",
            "p_upper")
    number = "COALESCE(grasp, idx)" if numbered else "idx"
    cur = conn.execute(f"SELECT {number}, indices, successes, trials, "
                       "success_probability, p_lower, p_upper FROM combinations WHERE "
                       "part_sha256=? AND params_hash=? AND rank IS NOT NULL ORDER BY rank "
                       "LIMIT ?", (sha256, params_hash, n))
    return [dict(zip(cols, r, strict=True)) for r in cur]


def _best_cell(best) -> str:
    """The report's cell of a part's best grasps: one line each (every value escaped)."""
    return "<br>".join(
        f"#{_esc(b['grasp'])}: {_esc(b['successes'])}/{_esc(b['trials'])}, p "
        f"{_num(b['success_probability'], '.2f')} ({_num(b['p_lower'], '.2f')}-"
        f"{_num(b['p_upper'], '.2f')})" for b in best)


def _count(value) -> int:
    """A stored count as a number of grasps: anything but a non-negative number counts 0."""
    if isinstance(value, (int, float)) and not isinstance(value, bool) and value >= 0:
        return int(min(value, 1 << 40))
    return 0


def _no_success(part: dict) -> bool:
    """A done part with no grasp to send: no valid quadruple, or no nominal success."""
    return part["status"] == "done" and _count(part.get("n_success")) == 0


def _data(value) -> str:
    """A cell's sort value (``data-v``): a number as text, anything else empty."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return repr(float(value))
    return ""


def _robust_text(part: dict) -> str:
    r = part.get("robust")
    if not isinstance(r, int) or part.get("best_grasp") is None:
        return ""
    return "yes" if r == 1 else '<span class="flag">no</span>' if r == 0 else ""


def _not_robust(part: dict) -> bool:
    """A done part whose grasp to send did not reach the robust level (``run`` exits 4)."""
    return part["status"] == "done" and part.get("best_grasp") is not None \
        and part.get("robust") == 0


def _size(part: dict):
    """The part's extents on the bed as text ('a x b x c', mm) and its largest (the cell's
    sort value), or ('', None) where unknown."""
    dims = [part.get(f"size_{a}_mm") for a in "xyz"]
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in dims):
        return "", None
    return " x ".join(f"{v:.1f}" for v in dims), max(dims)


# The report's columns: (data-col name, header, numeric, left-aligned, share of the width %).
_COLUMNS = (("part", "part", False, True, 9), ("status", "status", False, True, 3.5),
            ("units", "units", False, True, 3.5),
            ("orientation", "orien&shy;tation", False, True, 4.5),
            ("bed", "bed", False, True, 3.5),
            ("size", "size on the bed, mm", True, False, 6),
            ("candidates", "candi&shy;dates", True, False, 4.5),
            ("combinations", "combi&shy;nations", True, False, 4.5),
            ("success_rate", "success rate", True, False, 4.5),
            ("modes", "failure modes", False, True, 6),
            ("best_grasp", "grasp to send", True, False, 4.5),
            ("p_lower", "p_lower", True, False, 4), ("robust", "robust", False, True, 4),
            ("best", "best grasps: trials succeeded, p (95 % interval)", False, True, 9),
            ("time", "time s", True, False, 3.5), ("note", "error or no grasp", False, True, 8),
            ("files", "files", False, True, 8),
            ("pictures", "pictures (click to enlarge)", False, True, 9.5))


def _row_html(part: dict, links: list, best=(), files=()) -> str:
    done = part["status"] == "done"
    modes = (f"fall {_esc(part['n_fall'])}, tilt {_esc(part['n_tilt'])}, unstable "
             f"{_esc(part['n_unstable'])}" if done else "")
    rate = "" if part["success_rate"] is None else _num(part["success_rate"], ".1f", 100) + " %"
    file_name = os.path.basename(str(part["path"]))
    name = file_name + (f" {part['body']}" if part.get("body") else "")
    nogrip = _no_success(part)
    note = _esc(part["error"] or (f"no grasp: {part['no_grasp_reason']}"
                                  if part.get("no_grasp_reason") else ""))
    if nogrip and not part.get("no_grasp_reason"):
        note = (f"no successful grasp: none of {_esc(part['n_combinations'])} succeeded "
                f"(fall {_esc(part['n_fall'])}, tilt {_esc(part['n_tilt'])}, unstable "
                f"{_esc(part['n_unstable'])})")
    weak = _not_robust(part)
    if weak and not note:
        note = (f"not robust: p_lower {_num(part.get('best_p_lower'), '.2f')} below the robust "
                f"level (run exits 4: more trials or another orientation)")
    send = ("none" if nogrip else "") if part.get("best_grasp") is None else _esc(
        part["best_grasp"])
    size, largest = _size(part)
    values = {"part": (_esc(name), None), "status": (_esc(part["status"]), None),
              "units": (_esc(part.get("units")), None),
              "orientation": (_esc(part.get("orientation")), None),
              "bed": (_esc(part.get("bed")), None),
              "size": (size, largest),
              "candidates": (_esc(part["n_candidates"]), part["n_candidates"]),
              "combinations": (_esc(part["n_combinations"]), part["n_combinations"]),
              "success_rate": (rate, part["success_rate"]), "modes": (modes, None),
              "best_grasp": (send, part.get("best_grasp")),
              "p_lower": (_num(part.get("best_p_lower"), ".2f"), part.get("best_p_lower")),
              "robust": (_robust_text(part), None), "best": (_best_cell(best), None),
              "time": (_num(part["wall_s"], ".1f"), part["wall_s"]),
              "note": (note, None),
              "files": (" ".join(files), None), "pictures": (" ".join(links), None)}
    tds = []
    for col, _, numeric, left, _ in _COLUMNS:
        text, v = values[col]
        attrs = (' class="l"' if left else "") + (f' data-v="{_data(v)}"' if numeric else "")
        tds.append(f"<td{attrs}>{text}</td>")
    cls = (' class="error"' if not done else ' class="nogrip"' if nogrip
           else ' class="weak"' if weak else "")
    return f'<tr{cls} data-part="{_esc(file_name)}">{"".join(tds)}</tr>'


def _header_html() -> str:
    """The table's column widths and its header row (titles are trusted text: ``&shy;``
    breaks a long word)."""
    cols = "".join(f'<col style="width:{share}%">' for *_, share in _COLUMNS)
    heads = "".join(f'<th data-col="{col}"' + (' data-type="num"' if numeric else "")
                    + (' class="l"' if left else "") + f">{title}</th>"
                    for col, title, numeric, left, _ in _COLUMNS)
    return f"<colgroup>{cols}</colgroup><thead><tr>{heads}</tr></thead>"


# Colours of the chart's verdicts (success, then the failure modes).
_CHART = (("success", "n_success", "#3a3"), ("fall", "n_fall", "#d33"),
          ("tilt", "n_tilt", "#e92"), ("unstable", "n_unstable", "#939"))


_CHART_CHARS = 96
"""Longest part name the chart shows whole; a longer one loses its middle (the full name is
its tooltip)."""


def _chart_svg(parts) -> str:
    """A static SVG: per done part (and for the whole sweep) a bar of its grasps' shares by
    verdict (success, fall, tilt, unstable); a part without combinations gets a grey bar.
    Every value is escaped; nothing is fetched."""
    done = [p for p in parts if p["status"] == "done"]
    total = {key: sum(_count(p.get(key)) for p in done) for _, key, _ in _CHART}
    rows = [("whole sweep", total)] + [
        (os.path.basename(str(p["path"])) + (f" {p['body']}" if p.get("body") else ""),
         {key: _count(p.get(key)) for _, key, _ in _CHART}) for p in done]
    # the labels' column as wide as the longest name (7 px a character at 12 px), the whole
    # chart scaled down to the page where it is wider (viewBox)
    label_w = 10 + 7 * min(max(len(name) for name, _ in rows), _CHART_CHARS)
    bar_w, h = 420, 18
    height = 30 + h * len(rows) + 30
    width = label_w + bar_w + 200
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" id="chart" data-chart="verdicts" '
           f'width="{width}" height="{height}" viewBox="0 0 {width} {height}" role="img" '
           f'aria-label="grasps by verdict, per part">']
    for i, (name, c) in enumerate(rows):
        y = 10 + i * h
        n = sum(c.values())
        shown = name if len(name) <= _CHART_CHARS else (
            name[:_CHART_CHARS // 2 - 1] + "\u2026" + name[-(_CHART_CHARS // 2):])
        out.append(f'<text x="{label_w - 6}" y="{y + 13}" text-anchor="end" '
                   f'font-size="12">{_esc(shown)}<title>{_esc(name)}</title></text>')
        rate = ("no combination" if n == 0 else
                f"{n} grasps, {100 * c['n_success'] / n:.0f} % success")
        out.append(f'<text x="{label_w + bar_w + 6}" y="{y + 13}" font-size="12">{rate}</text>')
        if n == 0:
            out.append(f'<rect x="{label_w}" y="{y + 2}" width="{bar_w}" height="{h - 4}" '
                       f'fill="#ccc"><title>no combination</title></rect>')
            continue
        x = float(label_w)
        for verdict, key, colour in _CHART:
            w = bar_w * c[key] / n
            if w > 0:
                out.append(f'<rect class="{verdict}" x="{x:.2f}" y="{y + 2}" width="{w:.2f}" '
                           f'height="{h - 4}" fill="{colour}"><title>{verdict}: {c[key]} of '
                           f'{n}</title></rect>')
            x += w
    y = 20 + h * len(rows)
    for k, (verdict, _, colour) in enumerate(_CHART):
        x = label_w + 100 * k
        out.append(f'<rect x="{x}" y="{y}" width="12" height="12" fill="{colour}"/>'
                   f'<text x="{x + 16}" y="{y + 11}" font-size="12">{verdict}</text>')
    out.append("</svg>")
    return "\n".join(out)


def write_report(out: str) -> dict:
    """Write OUT/report/index.html, parts.csv and combinations.csv; returns counts.

    Trusts nothing in results.sqlite: every value is escaped into the HTML, and every file
    written lies in OUT/report under a name made here. The store is opened for reading only:
    the report changes nothing in it (and a store it refuses gets no report folder beside it).
    The rate of the sweep's last run comes from OUT/sweep.json where that is a plain file of
    figures (``rate.read_rate``).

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
        numbered = "grasp" in store.columns.get("combinations", ())
        best = [best_grasps(store.conn, p["sha256"], p["params_hash"], numbered=numbered)
                if ranked else [] for p in parts]
    finally:
        store.close()
    n_comb = len(counted)
    rows = [_row_html(p, _part_pictures(out, rep, p), b, _part_links(out, p))
            for p, b in zip(parts, best, strict=True)]
    n_done = sum(p["status"] == "done" for p in parts)
    n_none = sum(_no_success(p) for p in parts)
    n_robust = sum(p.get("robust") == 1 for p in parts)
    n_weak = sum(_not_robust(p) for p in parts)
    said = sentence(read_rate(out) or {})
    rate = f"<p id=\"rate\">The sweep's last run ({RATE_NAME}): {_esc(said)}.</p>" if said else ""
    doc = f"""<!doctype html><html><head><meta charset="utf-8"><title>wiregrasp_batch report
</title><style>{_CSS}</style></head><body>
<h1>wiregrasp_batch sweep report</h1>
<p>{len(parts)} parts: {n_done} done, {len(parts) - n_done} failed; {n_comb} combinations;
{n_done - n_none} with a grasp to send ({n_robust} robust, {n_weak} not robust),
{n_none} without a successful grasp.
<a href="parts.csv">parts.csv</a>, <a href="combinations.csv">combinations.csv</a></p>
{rate}
<h2>Grasps by verdict</h2>
{_chart_svg(parts)}
<h2>Parts</h2>
<p>Click a column's header to sort by it (again: the other way). A thumbnail opens its picture
full size.</p>
<p class="legend"><span class="weak" style="background:#fff3c8">a grasp, not robust</span><span
style="background:#fec">no successful grasp</span><span style="background:#fdd">error</span></p>
<table id="parts">{_header_html()}<tbody>
{chr(10).join(rows)}
</tbody></table>
{_SCRIPT}
{_SORT}
</body></html>
"""
    write_atomic(os.path.join(rep, "index.html"), doc)
    return {"parts": len(parts), "done": n_done, "combinations": n_comb,
            "index": os.path.join(rep, "index.html")}
