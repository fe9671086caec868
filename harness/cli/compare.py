"""`photonbench compare`: metrics between a test EXR and a reference EXR (harness.report.compare)::

    photonbench compare TEST.exr REF.exr [--out DIR] [--json]
                        [--max NAME=VALUE ...] [--min NAME=VALUE ...]

prints one ``name value`` line per metric (6 significant digits), or one JSON
object with ``--json``.  ``--max relMSE=0.01 --max flip=0.05`` (repeatable,
names as printed, any case) turns it into a check for a CI: after the metrics
it prints one ``compare: NAME VALUE > LIMIT (limit): failed`` line per limit
exceeded (a NaN value exceeds every limit) and exits 1, or one line saying
the limits held and exits 0.  SSIM, where higher is better, takes ``--min``
instead; ``mean_ratio`` (1 = unbiased) takes both, for a band around 1.  A
bad limit (unknown name, wrong direction, a value that is not a finite
number) is refused before any image is read.  With ``--json`` the verdict
is the object's ``"limits"`` list (``metric``, ``value``, ``limit``,
``kind``, ``ok``) and the lines go to stderr, so stdout stays one JSON
object.  With ``--out`` it also writes the panel
``DIR/<test stem>_vs_<ref stem>.png`` (test | reference | relative error |
FLIP) and reports its path on stderr.  Errors propagate as ValueError
subclasses with one-line messages; harness.cli.main turns them into
``error: ...`` and exit code 2.
"""
from __future__ import annotations

import argparse
import json
import math
import sys

from harness.report.compare import (HIGHER_IS_BETTER, TWO_SIDED, check_limits, compare_files, format_metrics,
                                    json_value, panel_path, parse_limits)
from harness.report.metrics import METRICS


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``compare TEST.exr REF.exr [--out DIR] [--json] [--max NAME=VALUE] [--min NAME=VALUE]``
    on an argparse subparsers object."""
    p = subparsers.add_parser(
        "compare",
        help="error metrics between a test EXR and a reference EXR",
        description=(
            "Compute relMSE, RMSE, SMAPE, SSIM, HDR-FLIP, CIEDE2000 (mean, p95) and "
            "mean_ratio between a test render and a reference, both EXR."
        ),
    )
    p.add_argument("test", metavar="TEST.exr", help="image under test")
    p.add_argument("ref", metavar="REF.exr", help="reference (ground truth) image")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="also write <test stem>_vs_<ref stem>.png (side-by-side panel) here")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of lines")
    lower = [m for m in METRICS if m not in HIGHER_IS_BETTER]
    p.add_argument("--max", action="append", default=[], metavar="NAME=VALUE",
                   help=f"fail (exit 1) when metric NAME exceeds VALUE, e.g. relMSE=0.01 (repeatable; NAME, any "
                        f"case: {', '.join(lower)})")
    p.add_argument("--min", action="append", default=[], metavar="NAME=VALUE",
                   help=f"fail (exit 1) when metric NAME is below VALUE, e.g. SSIM=0.95 (repeatable; NAME: "
                        f"{', '.join(HIGHER_IS_BETTER + TWO_SIDED)})")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Execute the ``compare`` verb; returns the exit code: 0, or 1 when a ``--max`` / ``--min``
    limit is not met. Errors (bad limits first, before any image is read) propagate as
    ValueError subclasses."""
    limits = parse_limits(getattr(args, "max", None), getattr(args, "min", None))
    metrics = compare_files(args.test, args.ref, args.out)
    verdicts = check_limits(metrics, limits)
    if args.json and limits:
        obj = {k: json_value(v) for k, v in metrics.items()}
        obj["limits"] = [{**v, "value": json_value(v["value"])} for v in verdicts]
        print(json.dumps(obj, allow_nan=False))
    else:
        print(format_metrics(metrics, as_json=args.json))
    if args.out is not None:
        print(f"wrote {panel_path(args.test, args.ref, args.out)}", file=sys.stderr)
    if not limits:
        return 0
    for line in _verdict_lines(verdicts):
        print(line, file=sys.stderr if args.json else sys.stdout)
    return 0 if all(v["ok"] for v in verdicts) else 1


def _verdict_lines(verdicts: list[dict]) -> list[str]:
    def shown(value, limit):  # enough digits that a value just past its limit does not print equal to it
        a, b = f"{value:.6g}", f"{limit:.10g}"
        return (f"{value:.10g}" if a == b else a), b

    failed = [v for v in verdicts if not v["ok"]]
    lines = []
    for v in failed:
        op, ok_op = (">", "<=") if v["kind"] == "max" else ("<", ">=")
        val, lim = shown(v["value"], v["limit"])
        if math.isnan(v["value"]):
            lines.append(f"compare: {v['metric']} nan, not {ok_op} {lim} (limit): failed")
        else:
            lines.append(f"compare: {v['metric']} {val} {op} {lim} (limit): failed")
    if not failed:
        held = ", ".join(f"{v['metric']} {'<=' if v['kind'] == 'max' else '>='} {v['limit']:.10g}" for v in verdicts)
        lines.append(f"compare: all {len(verdicts)} limit(s) held ({held})")
    return lines
