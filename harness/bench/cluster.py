"""Photon passes and experiment grids on a Ray cluster (`render ... --cluster`, `bench ... --cluster`).

ADDRESS is `local` (start a Ray instance on this host, stopped at the end), `auto` (the cluster
this host belongs to) or a running cluster's address (`ray://host:port` through Ray Client, or
the head's `host:port`). Before anything runs the cluster is checked: reachable, a GPU where
one was asked for (`--device cuda...`), and on every node the same warp-lang, mitsuba and
photonbench as the driver; each failure is one line (PhotonbenchError: `error: ...`, exit 2).

Photon passes: one actor per GPU (one CPU where the cluster has none) keeps its scene, kd-tree,
buffers and compiled kernels between passes (engine.photon.mapper's pass runner); passes are handed
to whichever actor is free, and the images come back to the driver, which sums them in pass
order in float64 like `--device all` does, so the image is bit-identical to one device with the
same seeds whatever the number of workers. An actor that dies mid-pass is restarted (another
node where its own is gone) and its pass is run again (max_restarts / max_task_retries): same
seeds, same image.

Grid points: Ray tasks, one GPU each (one CPU where there is none); each returns its measured
dict and the worker's own environment (device, versions, commit), which its rows carry.
"""
from __future__ import annotations

import contextlib
import logging
import os
import socket
import sys
import time
from urllib.parse import urlsplit

from engine.errors import PhotonbenchError

log = logging.getLogger("photonbench")

CHECKED_PACKAGES = ("warp-lang", "mitsuba", "photonbench")
RETRIES = 3  # restarts of a dead pass actor, retries of a task whose worker died
CONNECT_TIMEOUT_S = 5.0
# Test hook: "K:PATH" makes the first attempt of pass K kill its worker process (os._exit) after
# creating PATH; the restarted actor finds PATH and renders the pass (tests/test_cluster.py).
KILL_ENV = "PHOTONBENCH_TEST_KILL_PASS"


def _versions() -> dict[str, str]:
    from harness.provenance import version
    return {dist: version(dist) for dist in CHECKED_PACKAGES}


def driver_versions() -> dict[str, str]:
    """What every worker must match (a function, so a test can make the driver differ)."""
    return _versions()


def _node_report() -> dict:
    """Run on each node: its host name and package versions."""
    return {"host": socket.gethostname(), "versions": _versions()}


def _check_reachable(address: str):
    """A TCP connect first: Ray itself waits for minutes on an address where nothing listens."""
    if address in ("local", "auto"):
        return
    u = urlsplit(address if "://" in address else f"gcs://{address}")
    if not u.hostname or not u.port:
        raise PhotonbenchError(f"--cluster {address}: expected local, auto, ray://HOST:PORT or HOST:PORT")
    try:
        with socket.create_connection((u.hostname, u.port), timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as e:
        raise PhotonbenchError(f"--cluster {address}: cannot reach a Ray cluster there ({e.strerror or e})") from None


@contextlib.contextmanager
def connect(address: str, need_gpu: bool = False, device: str | None = None):
    """Ray, connected and checked, for the body; disconnected (a `local` one stopped) after.
    Where the process is already connected (library use, tests) that connection is used as is."""
    import ray
    own = not ray.is_initialized()
    if own:
        _check_reachable(address)
        kw = dict(logging_level=logging.WARNING, log_to_driver=False, include_dashboard=False)
        try:
            if address == "local":  # a new instance, even where this host has joined a cluster
                ray.init(address="local", **kw)
            else:
                kw.pop("include_dashboard")
                ray.init(address=address, **kw)
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise PhotonbenchError(f"--cluster {address}: cannot connect to Ray "
                                   f"({' '.join(str(e).split())[:200]})") from None
    try:
        check_cluster(address, need_gpu, device)
        yield
    finally:
        if own:
            ray.shutdown()


def check_cluster(address: str, need_gpu: bool, device: str | None):
    import ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
    gpus = ray.cluster_resources().get("GPU", 0)
    if need_gpu and gpus < 1:
        raise PhotonbenchError(f"--cluster {address}: the cluster has no GPU (asked for --device {device})")
    report = ray.remote(num_cpus=0)(_node_report)
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    reports = ray.get([report.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False))
                       .remote() for n in nodes])
    want = driver_versions()
    for r in reports:
        diff = [f"{d} {r['versions'].get(d)} (driver: {want[d]})" for d in want if r["versions"].get(d) != want[d]]
        if diff:
            raise PhotonbenchError(f"--cluster {address}: worker {r['host']} has other package versions than the "
                                   f"driver: {', '.join(diff)}")


def _uses_gpu(device: str | None) -> bool:
    """A worker asks for a GPU unless it was told to run on the CPU, where the cluster has one."""
    import ray
    return str(device) != "cpu" and ray.cluster_resources().get("GPU", 0) >= 1


def _resources(device: str | None) -> dict:
    """One GPU per worker (see _uses_gpu), else one CPU."""
    return {"num_gpus": 1, "num_cpus": 0} if _uses_gpu(device) else {"num_cpus": 1}


def _worker_slots(device: str | None) -> int:
    import ray
    res = ray.cluster_resources()
    return max(1, int(res.get("GPU", 0)) if _uses_gpu(device) else int(res.get("CPU", 1)))


def _local_device(device: str | None) -> str | None:
    """Ray gives a GPU worker its GPU as CUDA_VISIBLE_DEVICES: any cuda:N is cuda:0 there."""
    return "cuda:0" if str(device).startswith("cuda") else device


def _one_line(e: BaseException) -> str:
    """A Ray error as one line: the worker's own exception where there is one, not its traceback."""
    cause = getattr(e, "cause", None)
    if isinstance(cause, BaseException) and not isinstance(cause, type(e)):
        e = cause
    return " ".join(str(e).split())[:300] or type(e).__name__


# -- photon passes ----------------------------------------------------------------------------
class PassWorker:
    """One device's tracer and pass runner, kept between passes (a Ray actor)."""

    def __init__(self, scene, strategy: str, device: str, strategy_params: dict | None, kd_params=None):
        from engine.tracer import Tracer
        self.tracer = Tracer(scene, strategy, _local_device(device), strategy_params, kd_params=kd_params)
        self.where = f"{socket.gethostname()}/{self.tracer.device}"
        self.compiled: set = set()

    def run_pass(self, params, k: int, n: int, radius: float, r0: float, depth_eff: int, block_photons: int,
                 kill: str | None = None) -> dict:
        from engine.photon.mapper import STAGES, runner_for
        r = runner_for(self.tracer, params, depth_eff, block_photons)  # counters restart: this pass's own
        key = id(r)
        compile_s = 0.0
        if key not in self.compiled:
            compile_s = r.compile()
            self.compiled.add(key)
        if kill:
            kk, path = kill.split(":", 1)
            if int(kk) == k and not os.path.exists(path):
                open(path, "w").close()
                os._exit(1)  # the worker dies mid-pass (test hook)
        img = r.run_pass(k, n, radius, r0).numpy().copy()  # on the CPU numpy() is a view of a reused buffer
        times = r.times()
        return {"k": k, "img": img, "where": self.where, "compile_s": compile_s,
                "times": {s: times[s] for s in STAGES}, "counts": dict(r.counts),
                "stored": int(r.stored.numpy()[0]), "rays": int(r.side.rays.numpy()[0]), "index": r.index.stats()}


def render(scene, strategy: str, device: str, strategy_params: dict | None, params, progress: bool = True,
           kd_params=None):
    """engine.photon.render_photonmap with its passes on the connected cluster: (img, stats).
    kd_params: engine.accel.KdParams of the workers' kd-trees (None: the defaults)."""
    from engine.photon import render_photonmap

    def run_passes(p, counts, radii, r0, depth, depth_eff, block_photons, show, t_start):
        return _run_passes(scene, strategy, device, strategy_params, p, counts, radii, r0, depth, depth_eff,
                           block_photons, show, t_start, kd_params)

    class _SceneOnly:  # render_photonmap plans the passes from the scene; no local tracer is built
        pass
    holder = _SceneOnly()
    holder.scene = scene
    return render_photonmap(holder, params, progress=progress, run_passes=run_passes)


def _run_passes(scene, strategy, device, strategy_params, p, counts, radii, r0, depth, depth_eff, block_photons,
                show, t_start, kd_params=None):
    import ray
    from engine.photon import frame_stats, sum_in_pass_order
    cam = scene.camera
    shape = (cam.height, cam.width, 3)
    n_workers = min(p.passes, _worker_slots(device))
    actor_cls = ray.remote(max_restarts=RETRIES, max_task_retries=RETRIES, **_resources(device))(PassWorker)
    scene_ref = ray.put(scene)
    actors = [actor_cls.remote(scene_ref, strategy, device, strategy_params, kd_params) for _ in range(n_workers)]
    kill = os.environ.get(KILL_ENV) or None
    bar = None
    if show:
        from tqdm import tqdm
        bar = tqdm(total=p.passes, desc="photon passes", unit="pass", file=sys.stderr)
    results: dict[int, dict] = {}
    pending: dict = {}
    todo = list(range(p.passes))
    try:
        def submit(a):
            k = todo.pop(0)
            pending[a.run_pass.remote(p, k, counts[k], radii[k], r0, depth_eff, block_photons, kill)] = a

        for a in actors[:len(todo)]:
            submit(a)
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            a = pending.pop(done[0])
            try:
                res = ray.get(done[0])
            except ray.exceptions.RayError as e:
                raise PhotonbenchError(f"cluster: a photon pass failed: {_one_line(e)}") from None
            results[res["k"]] = res
            if bar is not None:
                bar.update(1)
            if todo:
                submit(a)
    finally:
        if bar is not None:
            bar.close()
        for a in actors:
            ray.kill(a)

    img = sum_in_pass_order({k: r["img"] for k, r in results.items()}, p.passes, shape)
    frame_s = time.perf_counter() - t_start
    per = [results[k] for k in range(p.passes)]
    stats = frame_stats(p, counts, radii, depth, block_photons, [r["times"] for r in per], [r["counts"] for r in per],
                        sum(r["stored"] for r in per), sum(r["rays"] for r in per), per[0]["index"],
                        sorted({r["where"] for r in per}), sum(r["compile_s"] for r in per), frame_s, 0.0, t_start)
    stats["workers"] = n_workers
    return img, stats


# -- grid points ------------------------------------------------------------------------------
def _run_point(kind: str, params: dict, measures: dict | None) -> dict:
    """Run on a worker: one grid point, with the worker's own environment."""
    from harness.provenance import one_line, run_environment
    if measures is None:
        from harness.bench.measures import MEASURES as measures
    env, error, measured = None, None, None
    t0 = time.perf_counter()
    if "device" in params:
        params = {**params, "device": _local_device(params["device"])}
    try:
        env = run_environment()
        measured = measures[kind](**params)
    except Exception as e:  # recorded in the row, as the local runner does
        error = one_line(e)
    return {"measured": measured, "error": error, "env": env, "wall_s": time.perf_counter() - t0}


def run_points(jobs: list, measures: dict | None, bar=None):
    """jobs: [(tag, kind, params)]; yields (tag, result) as they finish (any order)."""
    import ray
    task = ray.remote(_run_point)
    pending = {task.options(max_retries=RETRIES, **_resources(params.get("device"))).remote(kind, params, measures): tag
               for tag, kind, params in jobs}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        tag = pending.pop(done[0])
        try:
            res = ray.get(done[0])
        except ray.exceptions.RayError as e:
            res = {"measured": None, "error": f"RayError: {_one_line(e)}", "env": None, "wall_s": 0.0}
        if bar is not None:
            bar.update(1)
        yield tag, res
