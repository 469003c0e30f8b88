"""Shared pieces of closerange's self-contained HTML pages (private).

The adjustment report (:mod:`closerange.report.html`) and the design and Monte
Carlo reports (:mod:`closerange.report.analysis`) are built from these: plain
CSS in a ``<style>`` block, the figures as inline base64 PNG data URIs, one
small inline script that records on ``<body>`` how many figures loaded
(``data-figures-loaded``, beside the number rendered, ``data-figures``), the
number formats (a value with its standard deviation to two significant
digits) and the table markup. No network resource is ever referenced; user
strings go through :func:`_e`.
"""
from __future__ import annotations

import base64
import html
import math

import numpy as np

from ..exceptions import InputError
from . import plots

_COMPACT_ROWS = 200  # tables longer than this use the compact style

_CSS = """
body { font-family: "DejaVu Sans", Arial, sans-serif; font-size: 14px; color: #111; margin: 1.5em auto;
       max-width: 1200px; padding: 0 1em; line-height: 1.35; }
h1 { font-size: 1.6em; margin-bottom: 0.1em; } h2 { font-size: 1.25em; border-bottom: 1px solid #999;
     margin-top: 1.6em; } h3 { font-size: 1.05em; }
.sub { color: #555; margin-top: 0; }
nav a { margin-right: 1em; color: #1f4e99; }
table { border-collapse: collapse; margin: 0.5em 0; }
th, td { border: 1px solid #bbb; padding: 0.15em 0.5em; vertical-align: top; }
th { background: #eee; text-align: left; }
td.n { text-align: right; white-space: nowrap; font-variant-numeric: tabular-nums; }
table.kv th { width: 14em; }
table.compact { font-size: 11px; } table.compact td, table.compact th { padding: 0 0.3em; }
tfoot td { font-weight: bold; }
.wide { overflow-x: auto; }
.fixed { color: #666; font-style: italic; }
.alert { border: 2px solid #b00; background: #fde8e8; padding: 0.3em 0.8em; margin: 0.8em 0; }
.alert h3 { color: #b00; margin: 0.3em 0; }
.warn { border-left: 4px solid #d80; background: #fff4e0; padding: 0.2em 0.8em 0.2em 1.8em; }
.bad { color: #b00; font-weight: bold; }
figure { margin: 1em 0; } img { max-width: 100%; height: auto; }
figcaption { font-size: 0.9em; color: #333; max-width: 700px; }
@media print {
  body { font-size: 9pt; max-width: none; margin: 0; }
  nav { display: none; }
  .wide { overflow: visible; }
  h2, h3 { break-after: avoid; }
  tr, figure, .alert { break-inside: avoid; }
  .alert, .warn, th { print-color-adjust: exact; -webkit-print-color-adjust: exact; }
}
"""

# counts, once the page has loaded, the figures that really decoded (checked by the headless-browser test)
_SCRIPT = """
window.addEventListener("load", function () {
  var loaded = 0;
  document.querySelectorAll("img").forEach(function (img) {
    if (img.complete && img.naturalWidth > 0) { loaded += 1; }
  });
  document.body.setAttribute("data-figures-loaded", String(loaded));
});
"""


# --------------------------------------------------------------------------
# numbers
# --------------------------------------------------------------------------
def _e(text):
    """HTML-escaped text (quotes too)."""
    return html.escape(str(text), quote=True)


def _floats(rows, key, width):
    """(len(rows), width) float array of ``row[key]``; a null list or null entry becomes NaN."""
    return np.array([[np.nan] * width if row.get(key) is None else row[key] for row in rows], dtype=float
                    ).reshape(len(rows), width)


def _decimals(std):
    """Decimals that show ``std`` to two significant digits (negative above 99); NaN where std is not > 0."""
    std = np.asarray(std, dtype=float)
    valid = np.isfinite(std) & (std > 0)
    s = np.where(valid, std, 1.0)
    d = 1 - np.floor(np.log10(s))
    d -= np.round(s * 10.0**d) >= 100  # 0.0996 rounds to 0.10: one decimal fewer
    return np.where(valid, d, np.nan)


def _fixed(x, d):
    """``x`` rounded to ``d`` decimals (to tens, hundreds... for negative d); never '-0'."""
    if x is None or not math.isfinite(x):
        return "n/a"
    d = int(d)
    return f"{round(x, d) + 0.0:.{max(d, 0)}f}"


def _plain(x):
    """A value without a precision: as given, to 10 significant digits."""
    return f"{x + 0.0:.10g}" if x is not None and math.isfinite(x) else "n/a"


def _pm(value, std, d):
    """'value ± std' (d: see :func:`_decimals`), or 'value fixed' where the std is null."""
    if not math.isfinite(value):
        return "n/a"
    if not math.isfinite(d):
        return f'{_plain(value)} <span class="fixed">fixed</span>'
    if d > 6 and max(abs(value), std) < 1e-2:
        e = math.floor(math.log10(max(abs(value), std)))
        return f"({_fixed(value / 10.0**e, d + e)} ± {_fixed(std / 10.0**e, d + e)})e{e}"
    return f"{_fixed(value, d)} ± {_fixed(std, d)}"


def _pm_columns(values, stds):
    """Cells 'value ± std' of (n, k) arrays, column by column: list of n lists of k strings."""
    values, stds = np.asarray(values, float), np.asarray(stds, float)
    d = _decimals(stds)
    return [[_pm(v, s, dd) for v, s, dd in zip(*row)] for row in zip(values.tolist(), stds.tolist(), d.tolist())]


def _scale_decimals(scales):
    """Decimals showing the smallest positive of ``scales`` to two significant digits (4 if none is)."""
    d = _decimals(scales)
    return int(np.nanmax(d)) if np.isfinite(d).any() else 4


# --------------------------------------------------------------------------
# markup
# --------------------------------------------------------------------------
def _table(headers, rows, numeric, foot=None):
    """A table; ``numeric[j]`` right-aligns column j. Cells are markup (escape user text before)."""
    cls = "compact" if len(rows) > _COMPACT_ROWS else ""
    head = "".join(f"<th>{h}</th>" for h in headers)
    cells = ['<td class="n">' if n else "<td>" for n in numeric]

    def row(values):
        return "<tr>" + "".join(f"{c}{v}</td>" for c, v in zip(cells, values)) + "</tr>"

    body = "\n".join(row(r) for r in rows)
    foot = f"<tfoot>{row(foot)}</tfoot>" if foot is not None else ""
    return (f'<div class="wide"><table class="{cls}"><thead><tr>{head}</tr></thead>{foot}'
            f"<tbody>\n{body}\n</tbody></table></div>")


def _keyvalue(pairs):
    return '<table class="kv">' + "".join(f"<tr><th>{k}</th><td>{v}</td></tr>" for k, v in pairs) + "</table>"


def _figure(fig, number, alt, caption):
    png = plots.png_bytes(fig)
    width, height = (fig.get_size_inches() * fig.dpi).round().astype(int)
    data = base64.b64encode(png).decode("ascii")
    return (f'<figure><img src="data:image/png;base64,{data}" width="{width}" height="{height}" alt="{_e(alt)}">'
            f"<figcaption><b>Figure {number}.</b> {caption}</figcaption></figure>")


def _section(anchor, title, content):
    return f'<section id="{anchor}"><h2>{title}</h2>\n{content}\n</section>'


# --------------------------------------------------------------------------
# sections


def _check_keys(d, required, name="result", schema="the result.json schema"):
    """Raise InputError naming every key of ``required`` (``{None: top-level keys, part: keys of d[part]}``)
    that the dict ``d`` lacks."""
    if not isinstance(d, dict):
        raise InputError(f"{name} must be a dict ({schema}), not {type(d).__name__}")
    missing = [key for key in required[None] if key not in d]
    missing += [f"{part}.{key}" for part, keys in required.items() if part in d
                for key in keys if not isinstance(d[part], dict) or key not in d[part]]
    if missing:
        raise InputError(f"{name} lacks the key(s) {', '.join(missing)} of {schema}")


def _document(title, subtitle, sections, figures):
    """The whole page: ``title`` (markup, also the heading), ``subtitle`` (markup), ``sections`` a list of
    (anchor, title, content markup) with a navigation bar to them, ``figures`` the number of figures."""
    nav = "<nav>" + "".join(f'<a href="#{a}">{t}</a>' for a, t, _ in sections) + "</nav>"
    body = "\n".join(_section(a, t, c) for a, t, c in sections)
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<title>{title}</title><style>{_CSS}</style></head>\n"
            f'<body data-figures="{figures}">\n<h1>{title}</h1>'
            f'<p class="sub">{subtitle}</p>\n'
            f"{nav}\n{body}\n<script>{_SCRIPT}</script>\n</body></html>\n")
