"""harness/gpu_host/device_pack.py on small fake bundles (nothing downloaded): the parts stay under the
part size, a bundle is reassembled from stashed parts plus the last one, a corrupted chunk is
caught, and setup.sh installs into a temporary HOME (a 'dists' bundle skipping what the machine
already has in a version that satisfies the bundled requirements); the py bundle (pydantic) is
packed whatever BUNDLES says."""
import io
import json
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

from harness.gpu_host import device_pack as dp

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = {"device_pack.py": ROOT / "harness/gpu_host/device_pack.py", "setup.sh": ROOT / "harness/gpu_host/device/setup.sh",
           "stash.sh": ROOT / "harness/gpu_host/device/stash.sh"}
PART = 256 * 1024


def _tar(path: Path, files: dict[str, bytes]):
    with tarfile.open(path, "w:xz") as tar:
        for name, data in files.items():
            ti = tarfile.TarInfo(name)
            ti.size = len(data)
            tar.addfile(ti, io.BytesIO(data))


def _dist(name, version):
    return {f"{name}/{name}-{version}.dist-info/METADATA": f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n\n".encode()}


@pytest.fixture
def packed(tmp_path):
    rng = __import__("numpy").random.default_rng(0)
    noise = rng.integers(0, 256, 300 * 1024, dtype="uint8").tobytes()  # incompressible: > 1 part
    _tar(tmp_path / "warp.tar.xz", {"fakewarp/__init__.py": b"VERSION = 1\n", "fakewarp/blob.bin": noise})
    dists = {**_dist("fakeray", "2.0"), "fakeray/fakeray/__init__.py": b"",
             **_dist("fakedep", "1.0"), "fakedep/fakedep/__init__.py": b"",
             **_dist("pytest", "0.1"), "pytest/pytest_fake_marker.py": b""}
    _tar(tmp_path / "ray.tar.xz", dists)
    # py as device_pack.sh packs it: pydantic's folder and its dependencies' (the machine has typing-extensions)
    _tar(tmp_path / "py.tar.xz", {**_dist("fakepydantic", "2.0"), "fakepydantic/fakepydantic/__init__.py": b"",
                                  **_dist("typing-extensions", "0.1"), "typing-extensions/typing_extensions_fake.py": b""})
    bundles = [{"name": "ray", "path": tmp_path / "ray.tar.xz", "layout": "dists", "primary": ["fakeray"],
                "requires": {"fakedep": [">=1.0"], "pytest": [">=1.0"]}},
               {"name": "py", "path": tmp_path / "py.tar.xz", "layout": "dists", "primary": ["fakepydantic"],
                "requires": {"typing-extensions": [">=4.0"]}},
               {"name": "warp", "path": tmp_path / "warp.tar.xz", "layout": "flat"}]
    m = dp.split(bundles, tmp_path / "parts", PART, SCRIPTS)
    return tmp_path, m


def test_parts_fit_and_order(packed):
    tmp, m = packed
    assert len(m["parts"]) >= 2
    for p in m["parts"]:
        size = sum(f.stat().st_size for f in (tmp / "parts" / p).iterdir())
        assert size <= PART, (p, size)
        assert {"manifest.json", "setup.sh", "stash.sh", "device_pack.py"} <= {f.name for f in (tmp / "parts" / p).iterdir()}
    # warp is laid first: it starts in p0, py follows it, then ray
    assert m["bundles"]["warp"]["chunks"][0]["part"] == "p0"
    first = {n: m["parts"].index(b["chunks"][0]["part"]) for n, b in m["bundles"].items()}
    assert first["warp"] <= first["py"] <= first["ray"]
    assert m["bundles"]["ray"]["chunks"][-1]["part"] == m["parts"][-1]
    for n in ("warp", "py", "ray"):
        b = m["bundles"][n]
        assert sum(c["size"] for c in b["chunks"]) == b["size"] == (tmp / f"{n}.tar.xz").stat().st_size


def _run(cmd, home, cwd):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["HOME"] = str(home)
    bindir = home.parent / "bin"  # setup.sh's python3: this interpreter (which has pytest)
    bindir.mkdir(exist_ok=True)
    if not (bindir / "python3").exists():
        (bindir / "python3").symlink_to(sys.executable)
    env["PATH"] = f"{bindir}:{env['PATH']}"
    return subprocess.run(["bash", "-c", cmd], cwd=cwd, env=env, capture_output=True, text=True)


def test_stash_then_setup_installs(packed):
    tmp, m = packed
    home, proj = tmp / "home", tmp / "proj"
    home.mkdir()
    (proj / ".device-parts").mkdir(parents=True)
    *first, last = m["parts"]
    for p in first:  # one call each: the work tree holds only this part
        (proj / ".device-parts" / p).symlink_to(tmp / "parts" / p)
        r = _run(f"bash .device-parts/{p}/stash.sh", home, proj)
        assert r.returncode == 0, r.stderr
        (proj / ".device-parts" / p).unlink()
    (proj / ".device-parts" / last).symlink_to(tmp / "parts" / last)
    r = _run(f"source .device-parts/{last}/setup.sh warp py ray && python3 -c 'import fakewarp, fakeray, fakedep, fakepydantic; "
             f"print(fakewarp.VERSION)' && echo PP=$PYTHONPATH WC=$WARP_CACHE_PATH UB=$PYTHONUNBUFFERED", home, proj)
    assert r.returncode == 0, r.stderr + r.stdout
    site = home / "device-site"
    assert "1\n" in r.stdout and f"PP={site}:{proj}" in r.stdout and f"WC={home}/warp-cache" in r.stdout and "UB=1" in r.stdout
    # the machine's own pytest (>= 1.0) is kept, the bundled fake one not installed
    assert not (site / "pytest_fake_marker.py").exists() and (site / "fakedep").is_dir()
    assert "pytest" in r.stdout + r.stderr
    # and its typing-extensions (>= 4.0): pydantic's own folder installed, the bundled dependency not
    assert (site / "fakepydantic").is_dir() and not (site / "typing_extensions_fake.py").exists()
    # a later call: the site's own setup.sh only sets the environment
    r = _run("source $HOME/device-site/setup.sh && python3 -c 'import fakewarp, fakeray'", home, tmp / "parts" / last)
    assert r.returncode == 0, r.stderr


def test_requirement_not_met_installs_bundled(packed):
    tmp, m = packed
    m["bundles"]["ray"]["requires"]["pytest"] = [">=999"]
    (tmp / "parts" / m["parts"][-1] / "manifest.json").write_text(json.dumps(m))
    for p in m["parts"][:-1]:
        for c in (tmp / "parts" / p).glob("*.[0-9][0-9][0-9]"):
            (tmp / "cache").mkdir(exist_ok=True)
            (tmp / "cache" / c.name).write_bytes(c.read_bytes())
    dp.setup(tmp / "parts" / m["parts"][-1], tmp / "site", tmp / "cache", ["ray"], log=lambda s: None)
    assert (tmp / "site" / "pytest_fake_marker.py").exists()


def test_corrupt_chunk_caught(packed, capsys):
    tmp, m = packed
    here = tmp / "parts" / m["parts"][-1]
    cache = tmp / "cache"
    cache.mkdir()
    for p in m["parts"][:-1]:
        for c in (tmp / "parts" / p).glob("*.[0-9][0-9][0-9]"):
            data = bytearray(c.read_bytes())
            if c.name == "warp.000":
                data[100] ^= 1
            (cache / c.name).write_bytes(bytes(data))
    with pytest.raises(dp.PackError, match="warp.000.*corrupt"):
        dp.setup(here, tmp / "site", cache, ["warp"], log=lambda s: None)
    assert not (tmp / "site" / ".warp-ok").exists()
    # a missing part says which one to stash
    (cache / "warp.000").unlink()
    assert dp.main(["setup", "--here", str(here), "--site", str(tmp / "site"), "--cache", str(cache), "warp"]) == 2
    assert "stash.sh" in capsys.readouterr().err


def test_pack_script_refuses_unknown_bundle():
    """BUNDLES names only known bundles: anything else is one line and exit 2, before any download."""
    r = subprocess.run(["bash", str(ROOT / "harness/gpu_host/device_pack.sh")], cwd=ROOT, capture_output=True, text=True,
                       env={**os.environ, "BUNDLES": "warp rays"}, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip() == "device_pack.sh: unknown bundle 'rays' (warp py ray scenes mitsuba metrics)"
    assert r.stdout == ""


def test_py_bundle_is_always_packed(capsys):
    """Every bench run reads its experiment through pydantic: py is in the default BUNDLES and added to
    any choice, and the bundles are packed in ORDER (warp, then py) whatever order BUNDLES names them in."""
    assert dp.selected_bundles([]) == ["warp", "py", "ray", "scenes", "mitsuba", "metrics"] == list(dp.ORDER)
    assert dp.selected_bundles(["mitsuba", "scenes", "warp"]) == ["warp", "py", "scenes", "mitsuba"]
    assert dp.selected_bundles(["py", "warp"]) == ["warp", "py"]
    assert dp.main(["bundles", "warp", "scenes", "mitsuba"]) == 0
    assert capsys.readouterr().out == "warp py scenes mitsuba\n"
    with pytest.raises(dp.PackError, match="unknown bundle 'pydantic'"):
        dp.selected_bundles(["pydantic"])
