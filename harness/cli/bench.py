"""``photonbench bench``: run one experiment (a TOML file in ``experiments/``, harness.bench.schema
says what it may hold) over its grid -> reports/<name>/results.csv (harness.bench.runner).

``--baseline OLD.csv`` (harness.report.baseline) then compares the run's configurations with those
of an older results file and exits 1 when any got slower beyond the noise band or stopped
validating; ``--baseline OLD.csv --against NEW.csv`` compares two files and runs nothing. A
baseline that cannot be used is refused (exit 2) before anything is measured.

``--define NAME=VALUE`` (``-D``, repeatable, as Mitsuba's ``-D``): the value of ``$NAME`` in
every scene of the experiment, which must then be Mitsuba XML files (a built-in or .py scene
with a define is refused, as ``load_scene`` refuses it); our scene and Mitsuba's (peer rows,
photon validation) load with them, every row records them in its ``defines`` column (JSON,
empty without) and they are part of the points' keys (``--resume`` matches on them). A scene
parameter left without a value, or a define a scene has no parameter for, stops the run in one
line (exit 2) before anything is measured or written.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from engine.errors import PhotonbenchError
from harness.bench import default_results_path, list_experiments, load_experiment, run_experiment
from harness.cli.args import add_define_arg, defines

__all__ = ["add_parser", "run", "main"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``bench EXPERIMENT [--tiny] [--resume] [--overwrite] [--out CSV] [--device D]
    [--repeats N] [--define NAME=VALUE] [--list] [--baseline OLD.csv]`` and ``bench --baseline OLD.csv --against NEW.csv``."""
    p = subparsers.add_parser(
        "bench", help="run an experiment (experiments/<name>.toml) over its grid -> results.csv",
        description="Run an experiment's grid of measurements. Rows go to reports/<name>/results.csv "
                    "(rewritten atomically after every row); see `report` for the tables and plots.")
    p.add_argument("experiment", metavar="EXPERIMENT", nargs="?",
                   help=f"a name in experiments/ ({', '.join(list_experiments()) or 'none yet'}) or a .toml path")
    p.add_argument("--tiny", action="store_true",
                   help="use the experiment's [tiny] overrides (small scenes, CPU, 1 repeat); "
                        "default output reports/<name>/tiny/results.csv")
    p.add_argument("--resume", action="store_true", help="keep the rows already in the results file, run the rest")
    p.add_argument("--overwrite", action="store_true", help="start again even if the results file exists")
    p.add_argument("--out", metavar="CSV", default=None, help="results file (default reports/<name>/results.csv)")
    p.add_argument("--device", default=None, help="override the device of every row (cpu, cuda:0, best)")
    p.add_argument("--repeats", type=int, default=None, help="override the timed repetitions of every row")
    p.add_argument("--trials", type=int, default=None,
                   help="override the experiment's trials (every point measured N times, interleaved)")
    p.add_argument("--kd-builder", default=None, metavar="cpu|gpu",
                   help="who builds the kd-trees of every point that traces (kinds rays, photons, kernels): cpu "
                        "(numpy), gpu (Warp kernels on the point's device) or auto (gpu on CUDA, else cpu); "
                        "sets kd_params.builder, so it is part of the points' keys")
    add_define_arg(p)
    p.add_argument("--list", action="store_true", help="print the grid points and exit (nothing is measured)")
    p.add_argument("--cluster", metavar="ADDRESS", default=None,
                   help="run the points as Ray tasks: local (a Ray instance on this host), auto, ray://HOST:PORT "
                        "or HOST:PORT (see README, 'Running on a Ray cluster')")
    p.add_argument("--baseline", metavar="OLD.csv", default=None,
                   help="after the run, compare every configuration with OLD.csv (a results file): exit 1 when "
                        "one got slower beyond the noise band (min-max over trials, or p10-p90 of one trial) or "
                        "validated there and fails now; checked before anything is measured")
    p.add_argument("--against", metavar="NEW.csv", default=None,
                   help="with --baseline and no EXPERIMENT: compare NEW.csv with OLD.csv, run nothing")
    p.set_defaults(func=run)
    return p


def _baseline_first(args: argparse.Namespace):
    """--baseline / --against checked and the baseline read before anything runs (None without one)."""
    baseline, against = getattr(args, "baseline", None), getattr(args, "against", None)
    if baseline is None and against is None:
        return None
    if baseline is None:
        raise PhotonbenchError("--against NEW.csv needs --baseline OLD.csv, the file to compare it with")
    if against is not None and args.experiment:
        raise PhotonbenchError("--against compares two existing files: give no EXPERIMENT (or leave out --against "
                               "to run the experiment and compare its results)")
    if against is None and not args.experiment:
        raise PhotonbenchError("--baseline needs an EXPERIMENT to run, or --against NEW.csv to compare with")
    from harness.report.baseline import read_table
    return read_table(baseline, "--baseline")


def _baseline_verdict(args: argparse.Namespace, old, new, new_name: str) -> int:
    from harness.report.baseline import compare_tables, print_report
    verdicts, info = compare_tables(old, new)
    return print_report(verdicts, info, old_name=str(args.baseline), new_name=new_name)


def run(args: argparse.Namespace) -> int:
    old = _baseline_first(args)
    if old is not None and args.against is not None:
        from harness.report.baseline import read_table
        return _baseline_verdict(args, old, read_table(args.against, "--against", required=False), str(args.against))
    if not args.experiment:
        for name in list_experiments():
            print(name)
        return 0
    if args.resume and args.overwrite:
        raise PhotonbenchError("--resume and --overwrite exclude each other")
    d = defines(args)  # a malformed NAME=VALUE: one line, before the experiment is read
    exp = load_experiment(args.experiment)
    if args.list:
        n = args.trials if args.trials is not None else exp.trials(args.tiny)
        for p in exp.points(tiny=args.tiny, device=args.device, repeats=args.repeats, kd_builder=args.kd_builder,
                            defines=d):
            print(p.label() + (f" x {n} trials" if n > 1 else ""))
        return 0
    table = run_experiment(exp, tiny=args.tiny, out=args.out, resume=args.resume, overwrite=args.overwrite,
                           device=args.device, repeats=args.repeats, trials=args.trials,
                           log=lambda s: print(s, file=sys.stderr), cluster=args.cluster,
                           kd_builder=args.kd_builder, defines=d)
    out = Path(args.out) if args.out else default_results_path(exp, args.tiny)
    errors = int(table["error"].notna().sum()) if "error" in table.columns else 0
    print(f"{exp.name}: {len(table)} rows ({errors} with errors) -> {out}")
    if old is not None:
        return _baseline_verdict(args, old, table, str(out))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Standalone entry point (``python -m harness.cli.bench``): the verb, with the CLI's error handling."""
    from harness.cli import main as cli_main
    return cli_main(["bench", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
