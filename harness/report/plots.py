"""What every plot of a report shares: a figure without a display (matplotlib's Figure, no
pyplot), PNGs written atomically, and the hatching of rows that failed or lack validation."""
from __future__ import annotations

import io
from pathlib import Path

from engine.imageio import write_atomic_bytes


def savefig(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return write_atomic_bytes(path, buf.getvalue())


def figure(w, h):
    from matplotlib.figure import Figure
    return Figure(figsize=(w, h), layout="constrained")


def invalid_legend(states) -> list:
    """Legend entries for the hatching of rows that failed or lack validation."""
    from matplotlib.patches import Patch
    out = []
    if "failed" in states:
        out.append(Patch(facecolor="0.9", edgecolor="0.2", hatch="xxx", label="✗ failed validation"))
    if "unchecked" in states:
        out.append(Patch(facecolor="0.9", edgecolor="0.2", hatch="...", label="? not validated"))
    return out


HATCH = {"failed": "xxx", "unchecked": "...", "ok": None}
