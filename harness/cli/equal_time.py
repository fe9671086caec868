"""`photonbench equal-time`: relMSE against GPU time, Mitsuba's path tracer against the photon
mapper (the study: harness.studies.equal_time)."""
from __future__ import annotations

from pathlib import Path

from harness.cli.args import add_define_arg, defines
from harness.studies.equal_time import RADIUS_SCALE, ROOT, plot, run_study, write_readme


def add_parser(subparsers):
    p = subparsers.add_parser("equal-time", help="relMSE against GPU time: Mitsuba path tracer vs the photon mapper")
    p.add_argument("scene", nargs="+", help="scene names (e.g. cornell-box cornell-glass)")
    p.add_argument("--device", default="best")
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--height", type=int, default=256)
    p.add_argument("--ref-spp", type=int, default=8192, help="spp of the Mitsuba reference")
    p.add_argument("--out-dir", default=None, help="default reports/equal-time")
    p.add_argument("--estimators", default="direct-vis",
                   help="comma-separated radiance estimators, one curve each, or 'all' (default direct-vis: the "
                        "fixed-radius and progressive photon map)")
    p.add_argument("--tiny", action="store_true", help="tiny sizes (CPU smoke run)")
    p.add_argument("--report-only", action="store_true",
                   help="rewrite README.md and the plots from the CSVs already there (SCENE is ignored)")
    add_define_arg(p)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    if args.report_only:  # the plots and README.md again, from the CSVs already there
        import pandas as pd
        out = Path(args.out_dir or ROOT / "reports" / "equal-time")
        for csv in sorted(out.glob("*.csv")):
            plot(pd.read_csv(csv, dtype={"git_commit": str}), csv.with_suffix(".png"))
        write_readme(out)
        return 0
    from engine.photon.estimators import names as estimator_names
    ests = estimator_names() if args.estimators.strip() == "all" else [e.strip() for e in args.estimators.split(",") if e.strip()]
    d = defines(args)  # an XML scene's $name values, for Mitsuba's reference and the photon mapper alike
    for sc in args.scene:
        if args.tiny:
            run_study(sc, args.device, 16, 16, ref_spp=64, spps=(1, 4), photons=(4096, 16384), progressive=((4096, (1, 2)),),
                      out_dir=args.out_dir, estimators=ests, eye_series=((1024, 4, (1, 2), RADIUS_SCALE),
                                                                          (1024, 4, (1, 2), 1.0)),
                      bidirectional_series=((1024, 1, (1, 2), 1.0), (1024, 4, (1, 2), 1.0)), defines=d)
        else:
            run_study(sc, args.device, args.width, args.height, args.ref_spp, out_dir=args.out_dir, estimators=ests,
                      defines=d)
    return 0
