"""The report as one static HTML page (``bench report --html DIR``): ``DIR/index.html`` with its
few lines of CSS and JavaScript inline (sortable tables; per-AOI figure grids in collapsible
``<details>``), every section's tables and notes, and PNG figures beside it in
``DIR/figures/`` (lazy-loaded, each captioned with what it shows and which run), the tables as
CSV in ``DIR/tables/`` and, when given, the records frame as ``DIR/records.csv``. It needs no
server and no network: open it from ``file://``.
"""
from __future__ import annotations

import html
from pathlib import Path

from bench.report.document import Report
from bench.report.items import Figure, FigureGrids
from bench.report.tables import Table

PANEL_WIDTH = 220  # CSS pixels of one figure panel

CSS = """
body{font:14px/1.45 system-ui,sans-serif;margin:0 auto;padding:0 1.5em 3em;max-width:110em;
color:#222}
header{border-bottom:1px solid #ccc;margin-bottom:1em}
nav a{margin-right:.9em;white-space:nowrap}
.scroll{overflow-x:auto}
table{border-collapse:collapse;margin:.4em 0 .2em;font-variant-numeric:tabular-nums}
th,td{padding:.2em .55em;border-bottom:1px solid #e3e3e3;text-align:right;white-space:nowrap}
td:first-child,th:first-child{text-align:left}
tbody td:first-child{position:sticky;left:0;background:#fff}
thead th{background:#f3f3f3;position:sticky;top:0}
table.sortable thead tr:last-child th{cursor:pointer}
th[aria-sort=ascending]::after{content:" \\25B2"}
th[aria-sort=descending]::after{content:" \\25BC"}
.delta{color:#555;font-size:90%}.delta.bad{color:#c00}
.note{color:#555;font-style:italic;margin:.2em 0}
.csv{font-size:85%;margin:0 0 1em}
details{border:1px solid #ddd;border-radius:4px;margin:.6em 0;padding:.3em .8em}
summary{font-weight:600;cursor:pointer;font-size:110%}
.row h4{margin:.8em 0 .3em;font-weight:600}
.bar{vertical-align:middle;margin:0 .4em;border:1px solid #999}
.grid{display:flex;flex-wrap:wrap;gap:.8em}
figure{margin:0;width:PANEL_WIDTHpx}
figure img{width:100%;height:auto;image-rendering:pixelated;border:1px solid #ccc;
background:#fafafa}
figcaption{font-size:80%;color:#444;overflow-wrap:anywhere}
""".replace("PANEL_WIDTH", str(PANEL_WIDTH))

JS = """
document.querySelectorAll("table.sortable").forEach(function (table) {
  var head = table.tHead.rows[table.tHead.rows.length - 1];
  Array.prototype.forEach.call(head.cells, function (th, col) {
    th.title = "sort by this column";
    th.addEventListener("click", function () {
      var body = table.tBodies[0], rows = Array.prototype.slice.call(body.rows);
      var asc = th.getAttribute("aria-sort") !== "ascending";
      Array.prototype.forEach.call(head.cells, function (h) { h.removeAttribute("aria-sort"); });
      th.setAttribute("aria-sort", asc ? "ascending" : "descending");
      function key(r) {
        var t = r.cells[col].textContent.trim(), v = parseFloat(t);
        return isNaN(v) ? t : v;
      }
      rows.sort(function (a, b) {
        var x = key(a), y = key(b), nx = typeof x === "number", ny = typeof y === "number";
        if (nx && ny) return asc ? x - y : y - x;
        if (nx !== ny) return nx ? -1 : 1;  // numbers first, then text and "–"
        return asc ? x.localeCompare(y) : y.localeCompare(x);
      });
      rows.forEach(function (r) { body.appendChild(r); });
    });
  });
});
"""


def _esc(text) -> str:
    return html.escape(str(text))


def _img(src: str, width: int, height: int, alt: str, cls: str = "") -> str:
    c = f' class="{cls}"' if cls else ""
    return (f'<img loading="lazy" src="{_esc(src)}" width="{width}" height="{height}" '
            f'alt="{_esc(alt)}"{c}>')


def _figure(src: str, size: tuple[int, int], caption: str) -> str:
    w = PANEL_WIDTH
    h = max(1, round(PANEL_WIDTH * size[1] / max(size[0], 1)))
    return (f"<figure>{_img(src, w, h, caption)}<figcaption>{_esc(caption)}</figcaption>"
            "</figure>")


class _Page:
    def __init__(self, out_dir: Path):
        self.dir = out_dir
        self.written: list[Path] = []
        self.labels: set[str] = set()

    def rel(self, path: Path) -> str:
        return path.relative_to(self.dir).as_posix()

    def table(self, t: Table) -> str:
        from metrics.raster_io import atomic_write_text

        label, k = t.label, 1
        while label in self.labels:
            k += 1
            label = f"{t.label}_{k}"
        self.labels.add(label)
        path = atomic_write_text(self.dir / "tables" / f"{label}.csv", t.to_csv())
        self.written.append(path)
        return (f'<div class="scroll">{t.to_html()}</div>'
                f'<p class="csv"><a href="{_esc(self.rel(path))}">{_esc(path.name)}</a></p>')

    def figure(self, f: Figure) -> str:
        from PIL import Image

        path = self.dir / "figures" / f"{f.name}.png"
        f.draw(path)
        self.written.append(path)
        with Image.open(path) as im:
            size = im.size
        w = min(size[0], 900)
        img = _img(self.rel(path), w, round(w * size[1] / size[0]), f.caption)
        return (f'<figure style="width:{w}px">{img}'
                f"<figcaption>{_esc(f.caption)}</figcaption></figure>")

    def grids(self, item: FigureGrids) -> str:
        """One ``<details>`` per AOI (the first open); the AOIs are drawn on a thread pool
        (raster reads and PNG encoding release the GIL)."""
        import os
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1))) as pool:
            blocks = list(pool.map(lambda a: self._grid(item, a), item.aois))
        out = []
        for k, (aoi, (body, files)) in enumerate(zip(item.aois, blocks)):
            self.written += files
            opened = " open" if k == 0 else ""
            out.append(f'<details id="aoi-{_esc(aoi)}"{opened}><summary>{_esc(aoi)}</summary>'
                       + body + "</details>")
        return "\n".join(out)

    def _grid(self, item: FigureGrids, aoi: str) -> tuple[str, list[Path]]:
        from bench.report.panels import aoi_panels, write_panel_pngs

        panels = aoi_panels(item.sel, aoi, item.cache, item.rois)
        body = [f'<p class="note">{_esc(n)}</p>' for n in panels.notes]
        written = []
        for row, files, bar in write_panel_pngs(panels, self.dir / "figures"):
            written += [f.path for f in files] + ([bar] if bar else [])
            head = _esc(row.title)
            if bar is not None:
                head += (f" {_esc(f'{row.lo:.3g}')}"
                         f"{_img(self.rel(bar), 128, 8, row.label + ' colour bar', 'bar')}"
                         f"{_esc(f'{row.hi:.3g}')} {_esc(row.label)}"
                         f' <span class="note">(one range for the row: '
                         f"{_esc(row.range_note)})</span>")
            figs = "".join(_figure(self.rel(f.path), f.size, f.panel.caption) for f in files)
            body.append(f'<div class="row"><h4>{head}</h4><div class="grid">{figs}</div></div>')
        return "\n".join(body), written


def write_html(report: Report, out_dir, records=None) -> list[Path]:
    """Write the page into ``out_dir``; ``records``: the records frame
    (:func:`bench.results.load`) to put beside it as ``records.csv``. Returns the files."""
    from metrics.raster_io import atomic_write_text

    out_dir = Path(out_dir)
    page = _Page(out_dir)
    if records is not None:
        path = atomic_write_text(out_dir / "records.csv", records.to_csv(index=False))
        page.written.append(path)
    body = []
    for sec, items in report.parts:
        parts = [f'<section id="s-{_esc(sec.key)}"><h2>{_esc(sec.title)}</h2>']
        for it in items:
            if isinstance(it, Table):
                parts.append(page.table(it))
            elif isinstance(it, Figure):
                parts.append(page.figure(it))
            elif isinstance(it, FigureGrids):
                parts.append(page.grids(it))
            else:
                parts.append(f'<p class="note">{_esc(it)}</p>')
        body.append("\n".join(parts) + "</section>")
    nav = " ".join(f'<a href="#s-{_esc(s.key)}">{_esc(s.title)}</a>' for s, _ in report.parts)
    notes = "".join(f'<li class="note">{_esc(n)}</li>' for n in report.notes)
    data = ('<p>The records as a table: <a href="records.csv">records.csv</a> (one row per run '
            "record; <code>bench.results.load</code> in Python).</p>" if records is not None
            else "")
    text = (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">'
            f'<title>HLC-Bench report</title><link rel="icon" href="data:,">'
            f"<style>{CSS}</style></head>\n<body><header><h1>HLC-Bench report</h1>"
            f"<p>{_esc(report.head)}</p><ul>{notes}</ul>{data}<nav>{nav}</nav></header>\n<main>\n"
            + "\n".join(body) + f"\n</main>\n<script>{JS}</script>\n</body></html>\n")
    page.written.append(atomic_write_text(out_dir / "index.html", text))
    return page.written
