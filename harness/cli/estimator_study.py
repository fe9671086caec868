"""`photonbench estimator-study`: every estimator within a GPU-time budget against the committed
reference, issue 14's Conference goal (the study: harness.studies.estimator_study). `--define
NAME=VALUE` (repeatable): an XML scene's `$name` values, for the scene and the reference lookup
alike (the committed reference must have been rendered with the same; a built-in scene refuses
them, as load_scene does); results.csv records them."""
from __future__ import annotations

import math
from pathlib import Path

from harness.cli.args import add_define_arg, defines
from harness.studies.estimator_study import DEFAULT_OUT, PASS_SETTINGS, TINY, run_study, write_readme


def add_parser(subparsers):
    p = subparsers.add_parser("estimator-study",
                              help="every estimator within a GPU-time budget against the committed reference "
                                   "(issue 14's Conference goal)")
    p.add_argument("scene", help="a scene with a committed path reference in reference/ (e.g. conference, or a "
                                 "Mitsuba .xml file: reference/<its stem>/)")
    p.add_argument("--device", default="best", help="cpu, cuda:0, ... or best (--tiny: cpu unless given)")
    p.add_argument("--budget", type=float, default=None,
                   help=f"GPU seconds per estimator (default 1.0; --tiny {TINY['budget']})")
    p.add_argument("--estimators", default="all",
                   help=f"comma-separated variants ({', '.join(PASS_SETTINGS)}), or all (default)")
    p.add_argument("--strategy", default="local-stack", help="traversal algorithm of the photon and eye rays")
    p.add_argument("--crop", default=None, metavar="X0,Y0,X1,Y1",
                   help="the panel's zoomed crop as fractions of the image (default 0.30,0.58,0.62,0.90)")
    p.add_argument("--out-dir", default=None, help="default reports/estimators")
    p.add_argument("--tiny", action="store_true",
                   help=f"CPU smoke run: the scene's smallest committed reference, {TINY['photons_per_pass']} "
                        f"photons per pass, at most {TINY['max_passes']} passes")
    p.add_argument("--report-only", action="store_true", help="rewrite README.md from the results.csv there")
    add_define_arg(p)  # an XML scene's $name values: the committed reference must have been rendered with the same
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from engine.errors import PhotonbenchError
    if args.report_only:
        write_readme(Path(args.out_dir or DEFAULT_OUT))
        return 0
    ests = (list(PASS_SETTINGS) if args.estimators.strip() == "all"
            else [e.strip() for e in args.estimators.split(",") if e.strip()])
    budget = args.budget if args.budget is not None else (TINY["budget"] if args.tiny else 1.0)
    if not (budget > 0 and math.isfinite(budget)):
        raise PhotonbenchError(f"--budget must be > 0 seconds (got {budget:g})")
    crop = None
    if args.crop:
        try:
            crop = tuple(float(v) for v in args.crop.split(","))
            assert len(crop) == 4 and 0 <= crop[0] < crop[2] <= 1 and 0 <= crop[1] < crop[3] <= 1
        except (ValueError, AssertionError):
            raise PhotonbenchError(f"--crop {args.crop}: expected X0,Y0,X1,Y1, fractions with X0 < X1, Y0 < Y1") from None
    d = defines(args)
    device = "cpu" if args.tiny and args.device == "best" else args.device
    run_study(args.scene, device, budget, ests, args.out_dir, tiny=args.tiny, strategy=args.strategy, crop=crop,
              defines=d)
    return 0
