"""photonbench command line: `python -m harness VERB ...` (also installed as `photonbench`).

Every verb has --help. Bad input ends with one line `error: ...` on stderr and exit code 2;
outputs are written atomically, so a failed run leaves no partial file.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

# One module per verb (harness/cli/<verb>.py, each with add_parser(sub) registering its parser
# and run function), in the order `--help` lists them.
VERBS = ("scenes", "trace", "render", "strategies", "kernels", "compare", "equal_time", "estimator_study",
         "reference", "bench", "report")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="photonbench", description=__doc__.split("\n")[0])
    ap.add_argument("-v", "--verbose", action="store_true", help="more log output")
    sub = ap.add_subparsers(dest="verb", required=True, metavar="VERB")
    for verb in VERBS:
        importlib.import_module(f"harness.cli.{verb}").add_parser(sub)
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(name)s: %(message)s", stream=sys.stderr)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError, RuntimeError, MemoryError) as e:
        if os.environ.get("PHOTONBENCH_DEBUG"):
            raise
        msg = " ".join(str(e).split()) or type(e).__name__
        print(f"error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
