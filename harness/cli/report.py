"""``photonbench report``: an experiment's README.md and plots (harness.report.make_report), or
with ``--readme`` the results section of the top-level README.md (harness.report.readme).

The studies' lines of that section are made by harness.studies.readme (the studies sit above
the report, so the report cannot import them); this verb, above both, hands them to
:func:`harness.report.readme.readme_results`.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from engine.errors import PhotonbenchError
from harness.bench import load_experiment
from harness.report.make import make_report
from harness.report.readme import README
from harness.studies.readme import readme_results, update_readme  # noqa: F401  (the whole section)


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``report [EXPERIMENT] [--results CSV] [--tiny] [--out-dir DIR] [--strict] [--readme]``."""
    p = subparsers.add_parser(
        "report", help="tables (README.md) and plots of an experiment's results beside the paper's",
        description="Write reports/<name>/README.md and PNG plots from the experiment's results.csv; "
                    "--readme rewrites the results section of the top-level README.md from reports/.")
    p.add_argument("experiment", metavar="EXPERIMENT", nargs="?", help="a name in experiments/ or a .toml path")
    p.add_argument("--results", metavar="CSV", default=None, help="results file (default reports/<name>/results.csv)")
    p.add_argument("--tiny", action="store_true", help="the --tiny run: reports/<name>/tiny/")
    p.add_argument("--out-dir", metavar="DIR", default=None, help="where README.md and plots go (default reports/<name>/)")
    p.add_argument("--strict", action="store_true",
                   help="refuse results whose commit's measured code (engine/, harness/bench/, ...) differs "
                        "from the working tree (default: mark them stale)")
    p.add_argument("--readme", action="store_true",
                   help="rewrite README.md between <!-- results:begin --> and <!-- results:end --> from reports/")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    if not args.experiment and not args.readme:
        raise PhotonbenchError("report: name an EXPERIMENT, or pass --readme")
    if args.experiment:
        exp = load_experiment(args.experiment)
        out = make_report(exp, args.results, args.out_dir, tiny=args.tiny, strict=args.strict)
        if out["stale"]:
            print(f"warning: {exp.name}: stale results, the measured code differs from the rows' commit ({out['stale']}); "
                  f"the README says so", file=sys.stderr)
        print(f"{exp.name}: {out['readme']}" + (f" + {len(out['plots'])} plot(s)" if out["plots"] else ""))
    if args.readme:
        changed = update_readme()
        print(f"{README}: results section {'rewritten' if changed else 'already up to date'}")
    return 0
