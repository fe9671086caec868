"""Packages for the GPU machine in parts that fit one call each (harness/gpu_host/device_pack.sh).

The GPU machine has Python 3.12, numpy, pandas, matplotlib and torch but no warp-lang, pydantic,
mitsuba, drjit or ray, and no network. Each call to it carries the work tree plus at most 64 MiB, so the
packages go over in parts, each no bigger than PART = 64 MiB - the tree - 1 MiB.

Bundles (one per package set, each a .tar.xz): `warp` and `mitsuba` are wheels unpacked flat
(extracted straight into the site folder), `scenes` the external meshes (Conference, chair, Sponza, Cornell box; into $HOME/scenes, where
the GPU scripts look), `py` (pydantic, which every bench run needs: it is packed whatever BUNDLES
says) and `ray` hold one folder per distribution (pydantic or ray and every dependency) so that
setup installs only those the machine lacks or has in a version that does not satisfy what the
bundled wheels require. The bundles are laid one after another and cut into
parts p0, p1, ... (a part may hold the end of one bundle and the start of the next), so a run that
needs only warp carries only the parts warp lies in. manifest.json (in every part) names each
bundle's chunks with their sizes and sha256, and each whole bundle's sha256.

Stdlib only: the part folders carry a copy of this file, which setup.sh runs there.
  pack side:   bundles | wheels | dists-bundle | split     (harness/gpu_host/device_pack.sh drives them)
  device side: setup                             (setup.sh in the last part)
"""
from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

MANIFEST = "manifest.json"
SCRIPTS = ("device_pack.py", "setup.sh", "stash.sh")
MANIFEST_ROOM = 64 * 1024  # a part's scripts and manifest count towards its size
# warp first, then py (every bench run needs both); mitsuba (every scene loads through it) and the
# estimator study's metrics last
ORDER = ("warp", "py", "ray", "scenes", "mitsuba", "metrics")
ALWAYS = ("py",)   # packed whatever BUNDLES says: the bench reads every experiment through pydantic
TARGET = {"python_version": "3.12", "python_full_version": "3.12.0", "implementation_name": "cpython",
          "platform_python_implementation": "CPython", "sys_platform": "linux", "platform_system": "Linux",
          "os_name": "posix", "platform_machine": "x86_64"}


class PackError(Exception):
    pass


def sha256(path, chunk=1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while b := f.read(chunk):
            h.update(b)
    return h.hexdigest()


def canonical(name: str) -> str:
    return name.lower().replace("_", "-").replace(".", "-")


def _packaging(extra_path=None):
    """packaging's requirements and versions: the machine's, else a bundled wheel's copy."""
    try:
        from packaging.requirements import Requirement
        from packaging.version import Version
    except ImportError:
        if extra_path is None:
            raise
        sys.path.insert(0, str(extra_path))
        from packaging.requirements import Requirement
        from packaging.version import Version
    return Requirement, Version


def _metadata_text(whl_or_dir: Path) -> str:
    if whl_or_dir.is_dir():
        meta = next(whl_or_dir.glob("*.dist-info/METADATA"))
        return meta.read_text(errors="replace")
    with zipfile.ZipFile(whl_or_dir) as z:
        name = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
        return z.read(name).decode(errors="replace")


def _meta(text: str) -> tuple[str, str, list[str]]:
    """(name, version, Requires-Dist lines) of a METADATA text."""
    name = version = ""
    reqs = []
    for line in text.splitlines():
        if not line.strip():
            break  # the headers end at the first empty line
        k, _, v = line.partition(":")
        if k == "Name":
            name = v.strip()
        elif k == "Version":
            version = v.strip()
        elif k == "Requires-Dist":
            reqs.append(v.strip())
    return name, version, reqs


# -- pack side --------------------------------------------------------------------------------
def selected_bundles(names: list[str]) -> list[str]:
    """device_pack.sh's BUNDLES: the named bundles (none named: all of ORDER) and ALWAYS, in ORDER."""
    unknown = [n for n in names if n not in ORDER]
    if unknown:
        raise PackError(f"unknown bundle '{unknown[0]}' ({' '.join(ORDER)})")
    chosen = set(names or ORDER) | set(ALWAYS)
    return [n for n in ORDER if n in chosen]


def requirements_for(reqs: list[str], extras: set[str], Requirement) -> list:
    """The requirements that apply on the GPU machine (Python 3.12, Linux x86-64)."""
    out = []
    for line in reqs:
        r = Requirement(line)
        if r.marker is None or any(r.marker.evaluate({**TARGET, "extra": e}) for e in (extras or {""})):
            out.append(r)
    return out


def resolve_wheels(root: str, dest: Path, pins: dict[str, str], download) -> dict:
    """Download `root` (e.g. 'ray[client]==2.40.0') and its dependencies for the GPU machine into
    dest, each at the version `pins` gives (the local .venv's) where it gives one.
    Returns {"requires": {dist: [specifier, ...]}, "wheels": {dist: file}, "primary": [dist]}."""
    dest.mkdir(parents=True, exist_ok=True)
    have: dict[str, Path] = {}

    def wheel_of(name: str, spec: str) -> Path:
        key = canonical(name)
        if key not in have:
            download(f"{name}{spec}", dest)
            found = [w for w in dest.glob("*.whl") if canonical(w.name.split("-")[0]) == key]
            if not found:
                raise PackError(f"no wheel for {name}{spec} in {dest}")
            have[key] = max(found, key=lambda w: w.stat().st_mtime)
        return have[key]

    pk = wheel_of("packaging", f"=={pins['packaging']}" if "packaging" in pins else "")
    Requirement, _ = _packaging(pk)
    top = Requirement(root)
    requires: dict[str, list[str]] = {}
    todo = [(top.name, str(top.specifier), set(top.extras))]
    seen = set()
    while todo:
        name, spec, extras = todo.pop()
        key = canonical(name)
        if (key, tuple(sorted(extras))) in seen:
            continue
        seen.add((key, tuple(sorted(extras))))
        w = wheel_of(name, f"=={pins[key]}" if key in pins and key != canonical(top.name) else spec)
        for r in requirements_for(_meta(_metadata_text(w))[2], extras, Requirement):
            requires.setdefault(canonical(r.name), []).append(str(r.specifier))
            todo.append((r.name, "", set(r.extras)))
    return {"requires": {k: sorted(set(v) - {""}) for k, v in requires.items()},
            "wheels": {k: w.name for k, w in sorted(have.items()) if k in requires or k == canonical(top.name)},
            "primary": [canonical(top.name)]}


def dists_bundle(wheel_dir: Path, wheels: dict[str, str], out: Path, exclude: tuple[str, ...] = ()):
    """A .tar.xz of one folder per distribution, each holding its unpacked wheel (`exclude`:
    path prefixes inside a wheel to leave out, e.g. ray/jars)."""
    tmp = out.with_suffix(".tmp")
    with tarfile.open(tmp, "w:xz", preset=9) as tar:
        for dist, whl in sorted(wheels.items()):
            with zipfile.ZipFile(wheel_dir / whl) as z:
                for info in z.infolist():
                    if info.is_dir() or any(info.filename.startswith(e) for e in exclude):
                        continue
                    data = z.read(info)
                    ti = tarfile.TarInfo(f"{dist}/{info.filename}")
                    ti.size = len(data)
                    ti.mode = 0o755 if (info.external_attr >> 16) & 0o111 else 0o644
                    tar.addfile(ti, io.BytesIO(data))
    tmp.replace(out)


def split(bundles: list[dict], out_dir: Path, part_size: int, scripts: dict[str, Path]) -> dict:
    """Cut the bundles, laid end to end in ORDER, into part folders out_dir/p0, p1, ... of at most
    part_size bytes each (chunks + scripts + manifest); writes manifest.json into each.
    bundles: [{"name", "path", "layout": "flat"|"dists", "requires", "primary"}]."""
    room = part_size - sum(p.stat().st_size for p in scripts.values()) - MANIFEST_ROOM
    if room <= 0:
        raise PackError(f"part size {part_size} leaves no room for the bundles")
    if out_dir.exists():
        shutil.rmtree(out_dir)
    order = sorted(bundles, key=lambda b: ORDER.index(b["name"]) if b["name"] in ORDER else len(ORDER))
    manifest = {"part_size": part_size, "parts": [], "bundles": {}}
    part, used = 0, 0
    for b in order:
        src = Path(b["path"])
        size = src.stat().st_size
        entry = {"sha256": sha256(src), "size": size, "layout": b.get("layout", "flat"), "into": b.get("into"),
                 "requires": b.get("requires", {}), "primary": b.get("primary", []), "chunks": []}
        with open(src, "rb") as f:
            left, i = size, 0
            while left > 0:
                if used >= room:
                    part, used = part + 1, 0
                n = min(left, room - used)
                name = f"{b['name']}.{i:03d}"
                d = out_dir / f"p{part}"
                d.mkdir(parents=True, exist_ok=True)
                h = hashlib.sha256()
                with open(d / name, "wb") as g:
                    todo = n
                    while todo:
                        buf = f.read(min(todo, 1 << 20))
                        h.update(buf)
                        g.write(buf)
                        todo -= len(buf)
                entry["chunks"].append({"part": f"p{part}", "file": name, "size": n, "sha256": h.hexdigest()})
                used += n
                left -= n
                i += 1
        manifest["bundles"][b["name"]] = entry
    manifest["parts"] = [f"p{k}" for k in range(part + 1)]
    text = json.dumps(manifest, indent=1, sort_keys=True)
    for p in manifest["parts"]:
        d = out_dir / p
        d.mkdir(parents=True, exist_ok=True)
        (d / MANIFEST).write_text(text)
        for name, path in scripts.items():
            shutil.copy2(path, d / name)
    return manifest


# -- device side ------------------------------------------------------------------------------
def _find_chunk(c: dict, here: Path, cache: Path) -> Path | None:
    for d in (here, cache):
        if (d / c["file"]).is_file():
            return d / c["file"]
    return None


def complete(manifest: dict, here: Path, cache: Path) -> list[str]:
    """Bundles whose chunks are all here or stashed."""
    return [n for n, b in manifest["bundles"].items() if all(_find_chunk(c, here, cache) for c in b["chunks"])]


def assemble(manifest: dict, name: str, here: Path, cache: Path, out: Path) -> Path:
    """One bundle from its chunks (here or stashed in cache), every chunk and the whole checked."""
    b = manifest["bundles"][name]
    missing = [c for c in b["chunks"] if _find_chunk(c, here, cache) is None]
    if missing:
        parts = sorted({c["part"] for c in missing})
        raise PackError(f"{name}: chunk(s) {', '.join(c['file'] for c in missing)} missing: run "
                        + "; ".join(f"bash .device-parts/{p}/stash.sh (carrying .device-parts/{p})" for p in parts)
                        + " first")
    h = hashlib.sha256()
    with open(out, "wb") as g:
        for c in b["chunks"]:
            path = _find_chunk(c, here, cache)
            data = path.read_bytes()
            if len(data) != c["size"] or hashlib.sha256(data).hexdigest() != c["sha256"]:
                raise PackError(f"{name}: {c['file']} (part {c['part']}, at {path}) is corrupt or from another "
                                "packing: run harness/gpu_host/device_pack.sh again and carry the new parts")
            h.update(data)
            g.write(data)
    if h.hexdigest() != b["sha256"]:
        raise PackError(f"{name}: the assembled bundle's sha256 differs from the manifest's: pack again")
    return out


def _installed_version(dist: str, site: Path) -> str | None:
    """The version the machine itself has (site excluded: a re-install decides afresh)."""
    import importlib.metadata as md
    paths = [p for p in sys.path if p and Path(p).resolve() != site.resolve()]
    for d in md.distributions(path=paths):
        if canonical(d.metadata["Name"] or "") == dist:
            return d.version
    return None


def _satisfied(dist: str, version: str | None, specs: list[str], pkg_path) -> bool:
    if version is None:
        return False
    if not specs:
        return True
    Requirement, Version = _packaging(pkg_path)
    return all(Requirement(f"{dist}{s}").specifier.contains(Version(version), prereleases=True) for s in specs)


def install(manifest: dict, name: str, bundle: Path, site: Path, log=print) -> list[str]:
    """Extract a bundle into site; for a 'dists' bundle only the distributions the machine lacks
    (or has in a version that fails a bundled requirement), and always the primary ones."""
    b = manifest["bundles"][name]
    site.mkdir(parents=True, exist_ok=True)
    if b["layout"] == "flat":
        into = site.parent / b["into"] if b.get("into") else site  # "into": a folder of $HOME (scenes)
        into.mkdir(parents=True, exist_ok=True)
        with tarfile.open(bundle) as tar:
            tar.extractall(into, filter="fully_trusted") if sys.version_info >= (3, 12) else tar.extractall(into)
        done = [name]
    else:
        tmp = bundle.parent / f"{name}.x"
        shutil.rmtree(tmp, ignore_errors=True)
        with tarfile.open(bundle) as tar:
            tar.extractall(tmp, filter="fully_trusted") if sys.version_info >= (3, 12) else tar.extractall(tmp)
        pkg = tmp / "packaging" if (tmp / "packaging").is_dir() else None
        done, kept = [], []
        for d in sorted(p for p in tmp.iterdir() if p.is_dir()):
            dist = d.name
            have = _installed_version(dist, site)
            if dist not in b["primary"] and _satisfied(dist, have, b["requires"].get(dist, []), pkg):
                kept.append(f"{dist} {have}")
                continue
            for item in d.iterdir():
                target = site / item.name
                if target.is_dir() and not target.is_symlink():
                    shutil.rmtree(target)
                elif target.exists():
                    target.unlink()
                shutil.move(str(item), target)
            done.append(dist)
        shutil.rmtree(tmp, ignore_errors=True)
        if kept:
            log(f"setup: {name}: the machine's own {', '.join(kept)} kept")
    (site / f".{name}-ok").write_text(b["sha256"])
    return done


def setup(here: Path, site: Path, cache: Path, names: list[str], log=print) -> list[str]:
    """Install the named bundles (none: every bundle whose chunks are all present) into site."""
    manifest = json.loads((here / MANIFEST).read_text())
    unknown = [n for n in names if n not in manifest["bundles"]]
    if unknown:
        raise PackError(f"unknown bundle(s) {', '.join(unknown)} (known: {', '.join(manifest['bundles'])})")
    todo = names or complete(manifest, here, cache)
    if not todo:
        raise PackError("no bundle is complete here: stash the other parts first (README, 'GPU machine set-up')")
    out = []
    cache.mkdir(parents=True, exist_ok=True)
    for n in todo:
        ok = site / f".{n}-ok"
        if ok.is_file() and ok.read_text() == manifest["bundles"][n]["sha256"]:
            out.append(n)
            continue
        bundle = assemble(manifest, n, here, cache, cache / f"{n}.tar.xz")
        installed = install(manifest, n, bundle, site, log)
        bundle.unlink()
        where = site.parent / manifest["bundles"][n]["into"] if manifest["bundles"][n].get("into") else site
        log(f"setup: {n} installed into {where} ({', '.join(installed)})")
        out.append(n)
    return out


def _pip_download(spec: str, dest: Path):
    plat = [a for p in ("manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64")
            for a in ("--platform", p)]
    subprocess.run([sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:",
                    "--python-version", "3.12", "--implementation", "cp", *plat, "-d", str(dest), spec], check=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="device_pack.py", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="verb", required=True)
    p = sub.add_parser("bundles", help="the bundles to pack for BUNDLES (checked, ALWAYS added), in pack order")
    p.add_argument("names", nargs="*")
    p = sub.add_parser("wheels", help="download ROOT and its dependencies; write their requirements as JSON")
    p.add_argument("root")
    p.add_argument("--dest", required=True, type=Path)
    p.add_argument("--pins", type=Path, help="pip freeze output: versions to download")
    p.add_argument("--json", required=True, type=Path)
    p = sub.add_parser("dists-bundle", help="one .tar.xz of a folder per distribution")
    p.add_argument("--wheels-json", required=True, type=Path)
    p.add_argument("--dest", required=True, type=Path)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--exclude", action="append", default=[])
    p = sub.add_parser("split", help="bundles -> part folders with manifest.json")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--part-size", required=True, type=int)
    p.add_argument("--scripts", type=Path, default=Path(__file__).resolve().parent / "device",
                   help="folder with setup.sh and stash.sh (default: harness/device)")
    p.add_argument("bundle", nargs="+", help="NAME=PATH (flat, into the site), NAME=PATH@DIR (flat, into $HOME/DIR) "
                                           "or NAME=PATH:JSON (dists, JSON from `wheels`)")
    p = sub.add_parser("setup", help="(on the GPU machine) assemble, check and install bundles")
    p.add_argument("--here", required=True, type=Path)
    p.add_argument("--site", required=True, type=Path)
    p.add_argument("--cache", required=True, type=Path)
    p.add_argument("names", nargs="*")
    a = ap.parse_args(argv)
    if a.verb == "bundles":
        try:
            print(" ".join(selected_bundles(a.names)))
        except PackError as e:
            print(f"device_pack.sh: {e}", file=sys.stderr)
            return 2
        return 0
    try:
        if a.verb == "wheels":
            pins = {}
            if a.pins:
                for line in a.pins.read_text().splitlines():
                    if "==" in line:
                        k, v = line.split("==", 1)
                        pins[canonical(k.strip())] = v.strip()
            a.json.write_text(json.dumps({**resolve_wheels(a.root, a.dest, pins, _pip_download),
                                          "dest": str(a.dest)}, indent=1))
        elif a.verb == "dists-bundle":
            info = json.loads(a.wheels_json.read_text())
            dists_bundle(a.dest, info["wheels"], a.out, tuple(a.exclude))
        elif a.verb == "split":
            bundles = []
            for spec in a.bundle:
                name, _, rest = spec.partition("=")
                path, _, js = rest.partition(":")
                path, _, into = path.partition("@")
                b = {"name": name, "path": path, "layout": "flat", "into": into or None}
                if js:
                    info = json.loads(Path(js).read_text())
                    b.update(layout="dists", requires=info["requires"], primary=info["primary"])
                bundles.append(b)
            scripts = {"device_pack.py": Path(__file__).resolve(), "setup.sh": a.scripts / "setup.sh",
                       "stash.sh": a.scripts / "stash.sh"}
            m = split(bundles, a.out, a.part_size, scripts)
            for p in m["parts"]:
                held = [c["file"] for b in m["bundles"].values() for c in b["chunks"] if c["part"] == p]
                size = sum(f.stat().st_size for f in (a.out / p).iterdir())
                print(f"{a.out / p}: {size:,} bytes ({', '.join(held)})")
            for n, b in m["bundles"].items():
                print(f"  {n}: {b['size']:,} bytes in {', '.join(sorted({c['part'] for c in b['chunks']}))}")
        elif a.verb == "setup":
            setup(a.here, a.site, a.cache, a.names)
    except PackError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
