"""The results section of the top-level README.md (between ``<!-- results:begin -->`` and
``<!-- results:end -->``), from every ``reports/*/results.csv`` and the image comparisons in
``reports/*/images/``; each line with its stale clause against HEAD.

The studies' lines (equal-time, estimators, cluster) are handed in by the caller
(``studies``): the studies sit above the report (they use its quantities and provenance), so
the report cannot import them; ``harness.cli.report``, above both, passes them.
"""
from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path

from engine.errors import PhotonbenchError
from engine.imageio import write_atomic_text
from harness.bench import REPORTS_DIR, ROOT, list_experiments, load_experiment, read_results
from harness.report.fmt import fmt_value, wrap
from harness.report.headlines import headline
from harness.report.rows import commit_of, prepare_rows
from harness.report.staleness import measured_code_text, provenance, stale_clause


RESULTS_BEGIN = "<!-- results:begin -->"
RESULTS_END = "<!-- results:end -->"
README = ROOT / "README.md"
HEADLINE_ORDER = ("table1", "traversal", "traversal-goal", "traversal-scenes", "stages", "split-vs-multipass",
                  "stack-depth", "registers", "scaling", "build", "photons", "photon-cells")


def _h_reference(reports_dir: Path) -> list[str]:
    """Image comparisons against committed Mitsuba references (``*_vs_reference.json`` of a
    report's images and the reference's JSON sidecar)."""
    out = []
    for js in sorted(reports_dir.glob("*/images/*_vs_reference.json")):
        try:
            m = json.loads(js.read_text())
        except (OSError, ValueError):
            continue
        name = js.parent.parent.name
        stem = js.name.removesuffix("_vs_reference.json")
        caption, ref = "", None
        try:  # the comparison image <stem>_vs_<reference settings>.png names the reference
            exp = load_experiment(name)
            for im in exp.report.get("images", []):
                f = Path(im["file"]).name
                if f.startswith(stem + "_vs_"):
                    caption = im.get("caption", "")
                    settings = f.removeprefix(stem + "_vs_").rsplit(".", 1)[0]
                    sidecar = ROOT / "reference" / stem.split("-")[0] / f"{settings}.json"
                    ref = json.loads(sidecar.read_text()) if sidecar.is_file() else None
        except (PhotonbenchError, OSError, ValueError):
            pass
        rtxt = ""
        if ref:
            host = ref.get("host", {}).get("gpu") or ref.get("host", {}).get("cpu", "")
            rtxt = (f"The {ref.get('scene')} {ref.get('width')}x{ref.get('height')} Mitsuba reference "
                    f"({ref.get('integrator')}, max_depth {ref.get('max_depth')}, {fmt_value(ref.get('spp'))} spp, "
                    f"{ref.get('variant')}, {ref.get('render_seconds', 0):.0f} s on {host}, commit "
                    f"{ref.get('git_commit', 'not recorded')}) is committed in `reference/{ref.get('scene')}/`. ")
        what = caption.split(":")[0] if caption else stem
        out += wrap(f"**reference** (`reports/{name}/images`): {rtxt}{what}: mean-radiance ratio "
                    f"{fmt_value(m.get('mean_ratio'))}, relMSE {fmt_value(m.get('relMSE'))}, HDR-FLIP {fmt_value(m.get('FLIP'))}, "
                    f"SSIM {fmt_value(m.get('SSIM'))}.")
    return out


def readme_stale(raw: list[dict], root, cache: dict | None) -> str:
    """The stale clause of one README line: its rows' commits against HEAD (what is committed,
    so the section does not follow uncommitted edits)."""
    return stale_clause(provenance(raw, root, "HEAD", cache))


def warned(lines: list[str], clause: str) -> list[str]:
    """A README bullet with the stale clause before it (the same paragraph in Markdown)."""
    if not clause or not lines:
        return lines
    return wrap(clause) + ["  " + lines[0].removeprefix("- "), *lines[1:]]


def _readme_csvs(reports_dir: Path) -> list[Path]:
    """Every CSV the results section reads."""
    out = [reports_dir / n / "results.csv" for n in list_experiments()]
    out += sorted((reports_dir / "equal-time").glob("*.csv"))
    out += [reports_dir / "estimators" / "results.csv", reports_dir / "cluster" / "results.csv"]
    return [p for p in out if p.is_file()]


def results_commits(reports_dir: str | os.PathLike | None = None) -> list[str]:
    """The commits recorded by the rows behind the results section ("unknown": none recorded)."""
    import pandas as pd
    reports_dir = Path(reports_dir) if reports_dir is not None else REPORTS_DIR
    commits: dict[str, None] = {}
    for csv in _readme_csvs(reports_dir):
        df = pd.read_csv(csv, dtype={"git_commit": str}, usecols=lambda c: c == "git_commit")
        for c in (df["git_commit"] if "git_commit" in df else ["unknown"]):
            commits[commit_of({"git_commit": c})] = None
    return list(commits)


def readme_results(reports_dir: str | os.PathLike | None = None, root: str | os.PathLike | None = None,
                   studies: Sequence[Callable[..., list[str]]] = ()) -> str:
    """The results section of the top-level README, from the committed results: headline
    numbers only from validated rows, ratios and noise under the report's rules, the device and
    commit of every experiment, and a stale warning on every line whose rows' commit differs
    from HEAD of ``root`` (default the project) in MEASURED_CODE. The files and git's HEAD decide
    it (not the working tree). ``studies``: the studies' lines, each a function (reports_dir, root,
    cache) -> lines with their stale clause, after the experiments' and before the image
    comparisons (harness.studies.readme.STUDY_LINES)."""
    reports_dir = Path(reports_dir) if reports_dir is not None else REPORTS_DIR
    L = [*wrap("Generated by `python -m harness report --readme` from `reports/*/results.csv`, "
         "`reports/equal-time/*.csv`, `reports/cluster/results.csv` and the image metrics in `reports/*/images/`, "
         "and git (a test checks that it matches them at HEAD). Numbers come only from rows that passed a "
         "validation that can fail; a ratio is a plain number only between validated rows; with several trials "
         "a ratio whose ranges overlap is marked ≈ (within noise). A line starts with ⚠ stale where the code "
         f"that produced its rows ({measured_code_text()}) changed between the rows' commit and HEAD, naming "
         "the files, and with ⚠ staleness unknown where git cannot tell (e.g. a shallow clone that lacks the "
         "commit): re-run that experiment before trusting its numbers. Each `reports/<experiment>/README.md` has "
         "the full tables beside the paper's numbers, the rows that failed or lack validation, the plots, the "
         "raw `results.csv` (device, versions, commit and date in every row) and the same warning at the top "
         "against the working tree.", first="", rest=""), ""]
    cache: dict = {}
    names = [n for n in HEADLINE_ORDER if n in list_experiments()] + \
        [n for n in list_experiments() if n not in HEADLINE_ORDER]
    loaded = {}
    for name in names:
        csv = reports_dir / name / "results.csv"
        if csv.is_file():
            loaded[name] = prepare_rows(read_results(csv))
    # The Mitsuba peer measured on the same rays in several experiments: each headline judges the
    # targets against its fastest validated run of the same commit (the conservative choice).
    mitsuba = {n: [{**r, "_experiment": n} for r in v[2] if r.get("kind") == "mitsuba-rays"] for n, v in loaded.items()}
    for name, (raw, _, ok) in loaded.items():
        if not ok:
            continue
        others = [r for n, rows in mitsuba.items() if n != name for r in rows]
        L += warned(headline(name, load_experiment(name), raw, ok, others), readme_stale(raw, root, cache))
    for lines_of in studies:
        L += lines_of(reports_dir, root, cache)
    L += _h_reference(reports_dir)
    return "\n".join(L).rstrip() + "\n"


def update_readme(readme: str | os.PathLike | None = None, reports_dir: str | os.PathLike | None = None,
                  root: str | os.PathLike | None = None, studies: Sequence[Callable[..., list[str]]] = ()) -> bool:
    """Rewrite the text between the results markers of the README; True if it changed."""
    readme = Path(readme) if readme is not None else README
    text = readme.read_text(encoding="utf-8")
    if text.count(RESULTS_BEGIN) != 1 or text.count(RESULTS_END) != 1 or text.index(RESULTS_BEGIN) > text.index(RESULTS_END):
        raise PhotonbenchError(f"{readme}: needs one {RESULTS_BEGIN} line before one {RESULTS_END} line")
    head, rest = text.split(RESULTS_BEGIN, 1)
    _, tail = rest.split(RESULTS_END, 1)
    new = f"{head}{RESULTS_BEGIN}\n{readme_results(reports_dir, root, studies)}{RESULTS_END}{tail}"
    if new == text:
        return False
    write_atomic_text(readme, new)
    return True


def readme_section(readme: str | os.PathLike | None = None) -> str:
    """The text between the markers (for the test that it matches :func:`readme_results`)."""
    text = Path(readme or README).read_text(encoding="utf-8")
    return text.split(RESULTS_BEGIN, 1)[1].split(RESULTS_END, 1)[0].lstrip("\n")
