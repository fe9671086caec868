"""How a report writes its numbers: values with their spread over trials, failed and unvalidated
values marked, Markdown tables (a column of :class:`~harness.report.quantities.Ratio` cells
splits into its plain and its unvalidated values) and the README's wrapped lines."""
from __future__ import annotations

import math

import numpy as np

from harness.report.quantities import (STATE_MARK, Ratio, as_float, is_missing, is_number, spread_of,
                                       validation_state)


def fmt_value(v) -> str:
    if is_missing(v):
        return "–"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, str):
        return v
    if isinstance(v, (int, np.integer)):
        return f"{int(v):,}"
    f = as_float(v)
    if math.isnan(f):
        return str(v)
    if math.isinf(f):
        return "∞" if f > 0 else "-∞"
    if f.is_integer() and abs(f) >= 1000:
        return f"{int(f):,}"
    if abs(f) >= 100:
        return f"{f:,.0f}"
    if abs(f) >= 10:
        return f"{f:.1f}"
    if abs(f) >= 1 or f == 0:
        return f"{f:.2f}"
    return f"{f:.3g}"


def fmt_range(lo: float, hi: float, unit: str = "") -> str:
    def f(x):
        return fmt_value(int(x)) if is_number(x) and float(x).is_integer() and abs(x) >= 1 else fmt_value(x)
    a, b = f(lo), f(hi)
    return f"{a}{unit}" if a == b else f"{a}–{b}{unit}"


def fmt_spread(row, col) -> str:
    """The value; with several trials, the min–max of the per-trial values after it."""
    s = fmt_value(row.get(col))
    sp = spread_of(row, col)
    return f"{s} ({fmt_range(*sp)})" if sp else s


def fmt_measured(row, col) -> str:
    """A measured value (with its spread over trials); a failed row's in parentheses with a
    cross, a row without validation's with a question mark."""
    s = fmt_spread(row, col)
    st = validation_state(row)
    return s if st == "ok" or is_missing(row.get(col)) else f"({s}) {STATE_MARK[st]}"


def count_text(n) -> str:
    n = int(as_float(n)) if not math.isnan(as_float(n)) else 0
    return f"{n >> 20}M" if n and n % (1 << 20) == 0 else f"{n >> 10}K" if n and n % 1024 == 0 else fmt_value(n)


def _expand_ratios(headers: list, rows: list[list]) -> tuple[list, list[list], bool]:
    """Every column holding Ratio cells shows their plain value; where some cell of it is
    flagged, a column ``<header>, unvalidated`` beside it holds the flagged values."""
    ncol = len(headers)
    has = [any(j < len(r) and isinstance(r[j], Ratio) for r in rows) for j in range(ncol)]
    if not any(has):
        return headers, rows, False
    flagged = [has[j] and any(j < len(r) and isinstance(r[j], Ratio) and r[j].flagged() for r in rows)
               for j in range(ncol)]
    new_h = []
    for j, h in enumerate(headers):
        new_h.append(h)
        if flagged[j]:
            new_h.append(f"{h}, unvalidated")
    new_rows = []
    for r in rows:
        out = []
        for j in range(ncol):
            x = r[j] if j < len(r) else ""
            out.append(x.plain() if isinstance(x, Ratio) else x)
            if flagged[j]:
                out.append(x.flagged() if isinstance(x, Ratio) else "")
        new_rows.append(out)
    return new_h, new_rows, any(flagged)


def md_table(headers: list, rows: list[list]) -> list[str]:
    headers, rows, flagged = _expand_ratios(list(headers), [list(r) for r in rows])

    def cell(x):
        s = x if isinstance(x, str) else fmt_value(x)
        return s.replace("|", "\\|").replace("\n", " ")
    out = ["| " + " | ".join(cell(h) for h in headers) + " |",
           "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(cell(x) for x in r) + " |" for r in rows]
    if flagged:
        out += ["", "*…, unvalidated: a ratio where a side failed validation (✗) or was not validated (?); "
                "given for reference only, not a result.*"]
    return out + [""]


def wrap(text: str, first: str = "- ", rest: str = "  ") -> list[str]:
    import textwrap
    return textwrap.wrap(text, width=100, initial_indent=first, subsequent_indent=rest,
                         break_long_words=False, break_on_hyphens=False)
