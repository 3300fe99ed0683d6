"""HTML for evaluation reports (TPV, FPV, compare): the page skeleton, escaping, tables as real
``<table>`` elements, bar charts as inline SVG with axes, tick values and the value written on
each bar, and image embedding. Text is escaped unless it is :class:`Markup`."""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

from select2plan.eval.runfolder import write_atomic

BASE_CSS = """body{font-family:sans-serif;margin:1.5em;color:#222}
table{border-collapse:collapse;margin:.6em 0}th,td{border:1px solid #ccc;padding:3px 9px;
text-align:left;font-size:13px}th{background:#f2f2f2}td.num{text-align:right}
.warn{background:#fde2e1;border:1px solid #d33;padding:.6em 1em;font-weight:bold}
svg.chart{display:block;margin:.6em 0}svg.chart text{font:11px sans-serif}"""

PALETTE = ("#3a7", "#37a", "#c73", "#a3a", "#777")


class Markup(str):
    """HTML that is already safe (built by this module, or escaped): inserted as it is."""


def esc(value: object) -> Markup:
    """``value`` as escaped HTML text (Markup passes through unchanged)."""
    if isinstance(value, Markup):
        return value
    return Markup(html.escape("" if value is None else str(value)))


def _cell(value: object, tag: str) -> str:
    num = isinstance(value, (int, float)) and not isinstance(value, bool)
    text = f"{value:.3f}" if isinstance(value, float) else value
    return f'<{tag} class="num">{esc(text)}</{tag}>' if num else f"<{tag}>{esc(text)}</{tag}>"


def table(headers: Sequence[object], rows: Iterable[Sequence[object]], *,
          caption: str | None = None, css_class: str | None = None) -> Markup:
    """A ``<table>`` with a header row; floats are written with 3 decimals, numbers right-
    aligned, Markup cells kept as HTML."""
    cls = f' class="{esc(css_class)}"' if css_class else ""
    cap = f"<caption>{esc(caption)}</caption>" if caption else ""
    head = "".join(f"<th>{esc(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(_cell(v, "td") for v in r) + "</tr>\n" for r in rows)
    return Markup(f"<table{cls}>{cap}<thead><tr>{head}</tr></thead>\n<tbody>\n{body}"
                  "</tbody></table>")


def nice_ticks(top: float, count: int = 5) -> list[float]:
    """Tick values from 0 to at least ``top`` with a round step (1, 2, 2.5 or 5 x 10^n)."""
    if not (math.isfinite(top) and top > 0):
        return [0.0, 1.0]
    raw = top / max(1, count)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw - 1e-12)
    n = math.ceil(top / step - 1e-9)
    return [round(i * step, 10) for i in range(n + 1)]


def _fmt_tick(v: float) -> str:
    return f"{v:g}" if abs(v) >= 1e-4 or v == 0 else f"{v:.1e}"


def bar_chart(labels: Sequence[str], series: Mapping[str, Sequence[float]], *, title: str,
              y_label: str, y_max: float | None = None,
              errors: Mapping[str, Sequence[float]] | None = None, value_format: str = "{:.2f}",
              height: int = 280) -> Markup:
    """Grouped vertical bars as inline SVG: one group per label, one bar per series, a y axis
    from 0 with tick values and grid lines, the value written above each bar, optional
    error bars (+- ``errors``), and a legend when there are several series."""
    names = list(series)
    for name in names:
        if len(series[name]) != len(labels):
            raise ValueError(f"series {name!r}: {len(series[name])} values for "
                             f"{len(labels)} labels")
    errs = errors or {}
    values = [float(v) for n in names for v in series[n]]
    tops = [float(v) + float(e) for n in names
            for v, e in zip(series[n], errs.get(n, [0.0] * len(labels)), strict=True)]
    top = y_max if y_max is not None else max([*tops, *values, 0.0])
    ticks = nice_ticks(top if top > 0 else 1.0)
    y_top = ticks[-1]
    bar_w, gap = 34, 18
    group_w = bar_w * max(1, len(names)) + gap
    left, right, top_pad, bottom = 64, 20, 34, 70
    plot_h = height - top_pad - bottom
    width = max(left + right + max(1, len(labels)) * group_w + gap,
                left + int(6.5 * len(title)) + right, left + 120 * len(names))

    def y_of(v: float) -> float:
        return top_pad + plot_h * (1 - max(0.0, min(v, y_top)) / y_top)

    parts = [f'<svg class="chart" xmlns="http://www.w3.org/2000/svg" width="{width}" '
             f'height="{height}" role="img" aria-label="{esc(title)}">',
             f'<text x="{left}" y="16" font-weight="bold">{esc(title)}</text>']
    for t in ticks:  # grid, tick marks and tick values
        y = y_of(t)
        parts.append(f'<line x1="{left}" y1="{y:.1f}" x2="{width - right}" y2="{y:.1f}" '
                     'stroke="#e4e4e4"/>')
        parts.append(f'<line x1="{left - 5}" y1="{y:.1f}" x2="{left}" y2="{y:.1f}" '
                     'stroke="#333"/>')
        parts.append(f'<text class="tick" x="{left - 8}" y="{y + 4:.1f}" '
                     f'text-anchor="end">{esc(_fmt_tick(t))}</text>')
    base = top_pad + plot_h
    parts.append(f'<line class="axis" x1="{left}" y1="{top_pad}" x2="{left}" y2="{base}" '
                 'stroke="#333"/>')
    parts.append(f'<line class="axis" x1="{left}" y1="{base}" x2="{width - right}" '
                 f'y2="{base}" stroke="#333"/>')
    cy = top_pad + plot_h / 2
    parts.append(f'<text x="14" y="{cy:.1f}" text-anchor="middle" '
                 f'transform="rotate(-90 14 {cy:.1f})">{esc(y_label)}</text>')
    for i, label in enumerate(labels):
        gx = left + gap + i * group_w
        for j, name in enumerate(names):
            v = float(series[name][i])
            x = gx + j * bar_w
            y = y_of(v)
            color = PALETTE[j % len(PALETTE)]
            parts.append(f'<rect class="bar" x="{x + 2}" y="{y:.1f}" width="{bar_w - 4}" '
                         f'height="{base - y:.1f}" fill="{color}"><title>{esc(label)} '
                         f'{esc(name)}: {esc(value_format.format(v))}</title></rect>')
            e = float(errs[name][i]) if name in errs else 0.0
            if e > 0:
                xm = x + bar_w / 2
                parts.append(f'<line x1="{xm}" y1="{y_of(v + e):.1f}" x2="{xm}" '
                             f'y2="{y_of(v - e):.1f}" stroke="#111"/>')
            label_y = min(y, y_of(v + e)) - 4
            parts.append(f'<text class="value" x="{x + bar_w / 2}" y="{label_y:.1f}" '
                         f'text-anchor="middle">{esc(value_format.format(v))}</text>')
        cx = gx + group_w / 2 - gap / 2
        short = label if len(label) <= 24 else label[:23] + "\u2026"
        parts.append(f'<text x="{cx:.1f}" y="{base + 16}" text-anchor="middle">'
                     f'<title>{esc(label)}</title>{esc(short)}</text>')
    if len(names) > 1:
        for j, name in enumerate(names):
            lx = left + 10 + j * 110
            parts.append(f'<rect x="{lx}" y="{height - 18}" width="10" height="10" '
                         f'fill="{PALETTE[j % len(PALETTE)]}"/><text x="{lx + 14}" '
                         f'y="{height - 9}">{esc(name)}</text>')
    parts.append("</svg>")
    return Markup("\n".join(parts))


def image(src: str, alt: str = "", *, width: int | None = None) -> Markup:
    """An ``<img>`` of a file next to the report (``src`` relative to the page)."""
    w = f' width="{int(width)}"' if width else ""
    return Markup(f'<img src="{esc(src)}" alt="{esc(alt)}"{w}>')


def image_data(data: bytes, mime: str = "image/png", alt: str = "", *,
               width: int | None = None) -> Markup:
    """An ``<img>`` carrying its bytes (a data URI), for a page that must stand alone."""
    w = f' width="{int(width)}"' if width else ""
    b64 = base64.b64encode(data).decode()
    return Markup(f'<img src="data:{esc(mime)};base64,{b64}" alt="{esc(alt)}"{w}>')


def warning(text: str) -> Markup:
    """A highlighted paragraph (e.g. every row of an evaluation failed)."""
    return Markup(f'<p class="warn">{esc(text)}</p>')


def page(title: str, body: Iterable[str] | str, *, css: str = "") -> str:
    """A whole HTML document: ``body`` parts (Markup, or text that is escaped) in order."""
    parts = [body] if isinstance(body, str) else list(body)
    inner = "\n".join(esc(p) for p in parts)
    return (f'<!doctype html>\n<html><head><meta charset="utf-8"><title>{esc(title)}</title>\n'
            f"<style>{BASE_CSS}\n{css}</style></head><body>\n{inner}\n</body></html>\n")


def write_page(path: str | Path, title: str, body: Iterable[str] | str, *,
               css: str = "") -> Path:
    """Write :func:`page` atomically to ``path``."""
    target = Path(path)
    write_atomic(target, page(title, body, css=css))
    return target


__all__ = ["Markup", "bar_chart", "esc", "image", "image_data", "nice_ticks", "page", "table",
           "warning", "write_page"]
