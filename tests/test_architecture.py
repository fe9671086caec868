"""The house as the README's Architecture section draws it (issue 31): no source file over
MAX_LINES, no module importing another module's private name, the layering of pyproject.toml's
import-linter contracts kept, and every committed report regenerating byte for byte."""
import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("harness", "engine", "reference")
MAX_LINES = 800


def _sources():
    for pkg in PACKAGES:
        yield from sorted((ROOT / pkg).rglob("*.py"))


def test_no_source_file_over_the_limit():
    long = {str(p.relative_to(ROOT)): n for p in _sources() if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"over {MAX_LINES} lines: {long}"


def _module_of(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def test_no_module_imports_another_modules_private_name():
    """`from pkg.mod import _name` of a project module other than the importer itself."""
    bad = []
    for p in _sources():
        me = _module_of(p)
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 \
                    and node.module.split(".")[0] in PACKAGES and node.module != me:
                bad += [f"{p.relative_to(ROOT)}: from {node.module} import {a.name}" for a in node.names
                        if a.name.startswith("_") and not a.name.startswith("__")]
    assert not bad, "\n".join(bad)


def test_mutation_a_private_import_is_found(tmp_path, monkeypatch):
    """The check above can fail: a module importing a private name is reported."""
    (tmp_path / "harness").mkdir()
    (tmp_path / "harness" / "x.py").write_text("from harness.bench import _secret\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    monkeypatch.setattr(sys.modules[__name__], "PACKAGES", ("harness",))
    with pytest.raises(AssertionError, match="_secret"):
        test_no_module_imports_another_modules_private_name()


def test_import_contracts_hold():
    exe = shutil.which("lint-imports") or str(Path(sys.executable).with_name("lint-imports"))
    if not Path(exe).exists():
        pytest.skip("import-linter is not installed (pip install -e '.[test]')")
    r = subprocess.run([exe], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]


def _experiments_with_reports():
    from harness.bench import list_experiments
    return [e for e in list_experiments() if (ROOT / "reports" / e / "results.csv").is_file()]


@pytest.mark.parametrize("name", _experiments_with_reports())
def test_committed_report_regenerates_byte_for_byte(name, tmp_path):
    """reports/<experiment>/README.md is what `report` writes from the committed results.csv
    (its stale warning too: skipped where git cannot check the rows' commit, a shallow clone)."""
    from harness import report
    from harness.bench import load_experiment, read_results
    commits = {str(c) for c in read_results(ROOT / "reports" / name / "results.csv").get("git_commit", [])}
    for c in commits:
        files, why = report.measured_code_changes(c, ROOT)
        if files is None and report.git_cannot_tell(why):
            pytest.skip(f"the rows' commit {c} cannot be checked by git here ({why})")
    out = tmp_path / name
    shutil.copytree(ROOT / "reports" / name, out)   # images and CSV beside it, as committed
    (out / "README.md").unlink()
    report.make_report(load_experiment(name), out / "results.csv", out)
    assert (out / "README.md").read_text() == (ROOT / "reports" / name / "README.md").read_text()
