"""Provenance of the rows from git: is the code that produced them the code here?

A report lists the commit(s) of its rows; where the code that produced them
(:data:`MEASURED_CODE`) differs between a commit and the working tree (``git diff --name-only
COMMIT -- MEASURED_CODE``, plus untracked files there), or git does not know the commit, a
warning block at the top names the commit and the files, and the command prints a one-line
warning (``--strict``: refuses, exit 2). The top-level README's lines carry the same warning
against HEAD (:func:`stale_clause`).
"""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

from harness.bench import ROOT
from harness.report.quantities import is_missing
from harness.report.rows import NO_COMMIT, commit_of


# The code that produced a row: the engine, and the harness code that measures, checks and times
# it (the bench and the studies, the provenance a row records, the Mitsuba peer); a change to any
# of these can change a number. The report, the CLI and the docs cannot.
MEASURED_CODE = ("engine/", "harness/bench/", "harness/studies/", "harness/provenance.py", "reference/mitsuba.py")

# What git says when it cannot check a commit (as opposed to the rows recording none).
GIT_UNKNOWN = ("git is not available here", "not a git checkout", "commit unknown to git", "git diff failed")
STALE_FILES_SHOWN = 6   # the README's stale clause names this many files, then "and N more"


def _git(args: list[str], root: Path) -> subprocess.CompletedProcess | None:
    try:
        return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None


def measured_code_changes(commit: str, root: str | os.PathLike | None = None,
                          against: str | None = None) -> tuple[list[str] | None, str]:
    """(files of MEASURED_CODE that differ between ``commit`` and ``against`` in ``root``, ""),
    or (None, why it cannot be told: no commit recorded, git unavailable, commit unknown to git).
    ``against`` None: the working tree, untracked files there counting as changes (what a report
    made now stands beside); a revision such as "HEAD": that commit (what is committed)."""
    root = Path(root) if root is not None else ROOT
    if is_missing(commit) or str(commit).strip().lower() in NO_COMMIT:
        return None, "no commit recorded"
    commit = str(commit).strip()
    r = _git(["rev-parse", "--verify", "--quiet", f"{commit}^{{commit}}"], root)
    if r is None:
        return None, "git is not available here"
    if r.returncode != 0:
        top = _git(["rev-parse", "--show-toplevel"], root)
        if top is None or top.returncode != 0:
            return None, f"{root} is not a git checkout"
        return None, "commit unknown to git"
    d = _git(["diff", "--name-only", commit, *([against] if against else []), "--", *MEASURED_CODE], root)
    if d is None or d.returncode != 0:
        return None, "git diff failed"
    files = [f for f in d.stdout.splitlines() if f.strip()]
    if against is None:
        u = _git(["ls-files", "--others", "--exclude-standard", "--", *MEASURED_CODE], root)
        files += [f"{f} (untracked)" for f in (u.stdout.splitlines() if u and u.returncode == 0 else []) if f.strip()]
    return sorted(dict.fromkeys(files)), ""


def provenance(rows: list[dict], root: str | os.PathLike | None = None, against: str | None = None,
               cache: dict | None = None) -> list[dict]:
    """Per commit of the rows: {commit, rows, files (MEASURED_CODE changes) or None, problem,
    stale}; ``against`` as in :func:`measured_code_changes`; ``cache``: a dict to share git's
    answers between calls (one README asks about the same commit for every experiment)."""
    counts: dict[str, int] = {}
    for r in rows:
        counts[commit_of(r)] = counts.get(commit_of(r), 0) + 1
    cache = {} if cache is None else cache
    out = []
    for c, n in counts.items():
        if (c, against) not in cache:
            cache[(c, against)] = measured_code_changes(c, root, against)
        files, problem = cache[(c, against)]
        out.append({"commit": c, "rows": n, "files": files, "problem": problem,
                    "stale": bool(problem) or bool(files)})
    return out


def measured_code_text() -> str:
    return "engine/ and the measuring code: " + ", ".join(p for p in MEASURED_CODE if p != "engine/")


def provenance_lines(prov: list[dict], what: str = "these results") -> list[str]:
    """The warning block for the top of a README (empty when nothing is stale)."""
    stale = [p for p in prov if p["stale"]]
    if not stale:
        return []
    out = [f"> **⚠ Stale: {what} may not match the code.** The code that produced the rows "
           f"({measured_code_text()}) in the working tree differs from the commit the rows were measured at, "
           "or that commit cannot be checked; re-run the experiment to make them current.", ">"]
    for p in stale:
        if p["problem"]:
            out.append(f"> - commit {p['commit']} ({p['rows']} rows): {p['problem']}")
        else:
            out.append(f"> - commit {p['commit']} ({p['rows']} rows): {len(p['files'])} file(s) of the measured "
                       f"code changed since: {', '.join(p['files'])}")
    return out + [""]


def provenance_summary(prov: list[dict]) -> str:
    parts = []
    for p in prov:
        if p["stale"]:
            parts.append(f"{p['commit']}: {p['problem']}" if p["problem"]
                         else f"{p['commit']}: {len(p['files'])} file(s) of the measured code changed")
    return "; ".join(parts)


def git_cannot_tell(problem: str) -> bool:
    """True where a provenance problem is git's (no checkout, no git, a commit it lacks: a
    shallow clone), not the rows' (no commit recorded)."""
    return any(g in problem for g in GIT_UNKNOWN)


def stale_clause(prov: list[dict]) -> str:
    """One clause for a README line: "" when every commit of its rows matches, else e.g.
    ``⚠ stale (measured at cb6999e; since changed: engine/a.py, … and 33 more)`` or
    ``⚠ staleness unknown (measured at abc1234: commit unknown to git)``."""
    total = sum(p["rows"] for p in prov)
    several = len(prov) > 1
    stale, unknown = [], []
    for p in prov:
        at = "no commit recorded" if p["commit"] == "unknown" else f"measured at {p['commit']}"
        if several:
            at += f", {p['rows']} of {total} rows"
        if p["problem"]:
            why = "not a git checkout" if "not a git checkout" in p["problem"] else p["problem"]  # no local path
            unknown.append(at if p["commit"] == "unknown" else f"{at}: {why}")
        elif p["files"]:
            # the measuring code's few files first: engine/'s many would hide them
            shown = sorted(p["files"], key=lambda f: (f.startswith("engine/"), f))[:STALE_FILES_SHOWN]
            more = len(p["files"]) - len(shown)
            stale.append(f"{at}; since changed: {', '.join(shown)}" + (f" and {more} more" if more else ""))
    parts = ([f"stale ({'; '.join(stale)})"] if stale else []) + \
        ([f"staleness unknown ({'; '.join(unknown)})"] if unknown else [])
    return ("⚠ " + "; ".join(parts)) if parts else ""
