"""The numbers of a report and the one rule for comparing them: validation, quantities, ratios, noise.

* Validation. A row is *validated* when its ``validated`` is true and it carries the evidence
  of a check (a ``*mismatches``, ``ties``, ``misses_vs_reference`` or ``validation*``
  column); ``validated`` false is *failed* (shown ``(value) ✗``); ``validated`` true without
  any evidence, on a kind that should be checked (rays, mitsuba-rays, photons, build), is *not
  validated* (``(value) ?``): the measure compared nothing. Kernel rows have nothing to check.
* Ratios (:func:`ratio`, the one place they are made): a ratio is printed as a plain number
  only between validated rows (the paper's numbers count as given). Otherwise it goes into a
  separate column headed ``..., unvalidated``, as ``(0.96) ✗ warp-bvh failed validation``.
* Noise (:func:`within_noise`, the one overlap test): with ``trials = N`` every configuration
  shows the median over its trials and the min–max of the per-trial medians, e.g.
  ``1,433 (1,410–1,450)``; a ratio between two configurations whose ranges overlap is
  printed ``≈ 0.96 (within noise)``: it is not a difference. Old tables without ``trial`` are
  one trial, whose spread is unknown (the report says so).

CSV cells arrive as numbers, strings, NaN or numpy scalars: :func:`is_missing`,
:func:`as_float`, :func:`same_value` and :func:`truthy` read them alike after a round trip.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


# Kinds whose rows must carry the evidence of a check to count as validated.
CHECKED_KINDS = ("rays", "mitsuba-rays", "photons", "build")
VALIDATION_NAMED = ("ties", "misses_vs_reference")
HIGHER_IS_BETTER = ("fps", "mrays_per_s")


def is_missing(v) -> bool:
    if v is None:
        return True
    try:
        return bool(isinstance(v, float) and math.isnan(v)) or (hasattr(v, "dtype") and bool(np.isnan(v)))
    except (TypeError, ValueError):
        return False


def as_float(v) -> float:
    if is_missing(v) or isinstance(v, (bool, np.bool_)):
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def same_value(a, b) -> bool:
    """Equality across CSV round trips: numbers as numbers, the rest as strings."""
    if is_missing(a) or is_missing(b):
        return is_missing(a) and is_missing(b)
    if isinstance(a, (bool, np.bool_)) or isinstance(b, (bool, np.bool_)):
        return str(a).lower() == str(b).lower()
    fa, fb = as_float(a), as_float(b)
    if not (math.isnan(fa) or math.isnan(fb)):
        return fa == fb
    return str(a) == str(b)


def truthy(v) -> bool:
    """A CSV cell read as a boolean (True, "true", 1, "yes"); missing is False."""
    return not is_missing(v) and str(v).strip().lower() in ("true", "1", "1.0", "yes")


def spread_of(row, col):
    sp = (row.get("_spread") or {}).get(col)
    return sp if sp and not is_missing(row.get(col)) else None


def validation_columns(columns) -> list[str]:
    """The columns that say what a validation compared and found: every ``*mismatches``,
    ``ties``, ``misses_vs_reference`` and every ``validation*`` column, in table order."""
    return [c for c in columns if isinstance(c, str)
            and (c.endswith("mismatches") or c in VALIDATION_NAMED or c.startswith("validation"))]


def validation_state(row) -> str:
    """``"ok"`` (validated, or nothing to validate), ``"failed"`` (``validated`` false) or
    ``"unchecked"`` (a kind that must be checked, but the row carries no evidence of a check)."""
    v = row.get("validated")
    if not is_missing(v) and str(v).strip().lower() in ("false", "0", "no", "0.0"):
        return "failed"
    if row.get("kind") not in CHECKED_KINDS:
        return "ok"
    ev = row.get("_evidence")
    if ev is None:
        ev = not is_missing(v) and any(not is_missing(row.get(c)) for c in validation_columns(row))
    return "ok" if ev else "unchecked"


def is_valid(row) -> bool:
    return validation_state(row) == "ok"


STATE_MARK = {"ok": "", "failed": "✗", "unchecked": "?"}
STATE_WORDS = {"failed": "failed validation", "unchecked": "not validated"}


@dataclass(frozen=True)
class Q:
    """A number to compare: its value (a median over trials), the min–max of its per-trial
    values (NaN: not known), its validation state and what to call it in a label."""
    value: float
    lo: float = math.nan
    hi: float = math.nan
    state: str = "ok"
    name: str = "row"

    @property
    def has_spread(self) -> bool:
        return not (math.isnan(self.lo) or math.isnan(self.hi))


def q_of(row, col: str, name: str = "row") -> Q:
    """A row's value of ``col`` as a :class:`Q` (spread and validation from the row)."""
    sp = spread_of(row, col) or (math.nan, math.nan)
    return Q(as_float(row.get(col)), float(sp[0]), float(sp[1]), validation_state(row), name)


def q_paper(value, name: str = "paper") -> Q:
    """A published number: taken as given (no validation, no spread)."""
    return Q(as_float(value), state="ok", name=name)


def q_inverse(q: Q, scale: float = 1.0, name: str | None = None) -> Q:
    """scale / q (e.g. FPS from a frame time), with the spread carried over."""
    inv = (lambda x: scale / x if x and not math.isnan(x) else math.nan)
    return Q(inv(q.value), inv(q.hi), inv(q.lo), q.state, q.name if name is None else name)


def within_noise(a: Q, b: Q) -> bool | None:
    """The overlap test: True when the min–max ranges of two measured quantities overlap (their
    ratio is not a difference), False when they are apart, None when either range is unknown."""
    if not (a.has_spread and b.has_spread):
        return None
    return a.lo <= b.hi and b.lo <= a.hi


@dataclass(frozen=True)
class Ratio:
    """num / den under the report's rules: ``plain()`` is the number only where both sides are
    validated (``≈ x (within noise)`` where their ranges overlap); ``flagged()`` is the number
    with the reason where a side is not, for a separate, labelled column."""
    value: float
    problem: str = ""          # "" or e.g. "warp-bvh failed validation"
    noise: bool | None = None  # within_noise of the two sides

    @property
    def ok(self) -> bool:
        return not self.problem

    def number(self) -> str:
        if math.isnan(self.value):
            return "–"
        s = f"{self.value:.2f}"
        return f"≈ {s} (within noise)" if self.noise else s

    def plain(self) -> str:
        return self.number() if self.ok else "–"

    def flagged(self) -> str:
        if self.ok or math.isnan(self.value):
            return ""
        mark = "✗" if "failed" in self.problem else "?"
        return f"({self.number()}) {mark} {self.problem}"

    def text(self) -> str:
        """For prose: the plain ratio, or the flagged one with its reason."""
        return self.plain() if self.ok else (self.flagged() or "–")

    def times(self) -> str:
        """For prose as a factor: "1.05x", "≈ 1.05x, within noise" or "(1.05x) ✗ <why>"."""
        if math.isnan(self.value):
            return "–"
        s = f"≈ {self.value:.2f}x, within noise" if self.noise else f"{self.value:.2f}x"
        return s if self.ok else f"({s}) {'✗' if 'failed' in self.problem else '?'} {self.problem}"


def ratio(num: Q, den: Q) -> Ratio:
    """The one place a ratio between two numbers of a report is made (see the module doc)."""
    a, b = num.value, den.value
    v = a / b if not (math.isnan(a) or math.isnan(b)) and b != 0 else math.nan
    problems = [f"{q.name} {STATE_WORDS[q.state]}" for q in (num, den) if q.state != "ok"]
    return Ratio(v, "; ".join(problems), within_noise(num, den))
