"""Photon mapping (engine/photon/) on the CPU, at 24x24.

Against Mitsuba's `path` integrator (same max_depth, reference rendered here with 2048 spp):
photon mapping is biased by the gather radius (edges and grazing surfaces darken within r),
so the radius is small (0.02 in a 2 m box) and the thresholds are: mean radiance within 2%,
relMSE under 0.01 at full resolution and under 0.005 on the 2x2-downsampled image (measured:
mean ratio 0.995 / 1.006, relMSE 0.002 / 0.003, downsampled 0.0015 / 0.0012 for cornell-box /
cornell-box-point; the reference's own relMSE is ~0.0005). At 24x24 the area light is one pixel
row, so the eye needs 64 spp there (its coverage noise alone moves the mean by ~1%).
"""
import argparse
import copy

import numpy as np
import pytest

from engine.errors import PhotonbenchError, UnknownNameError
from engine.photon import (PhotonParams, add_photon_args, min_memory_budget, params_from_args, parse_count,
                              render_photonmap)
from engine.photon import PHOTON_BYTES, PHOTON_FIELDS, WORK_BYTES, PhotonBlock
from engine.scene import load_scene
from engine.tracer import Tracer
from harness.report.metrics import mean_ratio, relmse
from reference.mitsuba import load_mitsuba, render

RES = 24
DEPTH = 8


def down(img):
    h, w, _ = img.shape
    return img.reshape(h // 2, 2, w // 2, 2, 3).mean((1, 3))


@pytest.fixture(scope="module")
def tracers():
    return {name: Tracer(load_scene(name, RES, RES), "local-stack", "cpu") for name in ("cornell-box", "cornell-box-point")}


@pytest.fixture(scope="module")
def references():
    out = {}
    for name in ("cornell-box", "cornell-box-point"):
        ms = load_mitsuba(name, width=RES, height=RES, integrator={"type": "path", "max_depth": DEPTH})
        out[name], _ = render(ms, spp=2048, seed=11)
    return out


def pm(tracer, progress=False, **kw):
    kw.setdefault("max_depth", DEPTH)
    return render_photonmap(tracer, PhotonParams.from_params(kw), progress=progress)


@pytest.mark.parametrize("name", ["cornell-box", "cornell-box-point"])
def test_matches_mitsuba_path(name, tracers, references):
    img, st = pm(tracers[name], photons="1M", radius=0.02, spp=64, seed=1)  # spp: the light is one pixel row
    ref = references[name]
    assert img.shape == ref.shape and img.dtype == np.float32
    mr, e, ed = mean_ratio(img, ref), relmse(img, ref), relmse(down(img), down(ref))
    print(f"{name}: mean ratio {mr:.4f}, relMSE {e:.4f}, downsampled relMSE {ed:.4f}")
    assert abs(mr - 1) < 0.02
    assert e < 0.01
    assert ed < 0.005
    assert st["photons_emitted"] == 1_000_000
    assert st["photons_stored"] > st["photons_emitted"]  # several diffuse bounces
    for stage in ("emit_s", "trace_s", "index_s", "gather_s"):
        assert st[stage] > 0


def test_max_depth_means_what_mitsuba_means(tracers):
    """max_depth 3 (camera segment + two photon segments at most): Mitsuba's depth-2 and
    depth-4 images differ from depth 3 by -30% and +17% on this scene, so an off-by-one in
    the depth rule fails the 2% check."""
    ms = load_mitsuba("cornell-box-point", width=RES, height=RES, integrator={"type": "path", "max_depth": 3})
    ref, _ = render(ms, spp=2048, seed=12)
    # 4M photons in 4 passes: with 1M the mean moves by +-2.5% from seed to seed (measured)
    img, st = pm(tracers["cornell-box-point"], photons="4M", passes=4, radius=0.015, spp=16, max_depth=3, seed=3)
    mr, ed = mean_ratio(img, ref), relmse(down(img), down(ref))
    print(f"max_depth 3: mean ratio {mr:.4f}, downsampled relMSE {ed:.4f}")
    assert st["max_depth"] == 3 and st["generations"] == 2 * 4  # photons traced up to 2 segments, 4 passes
    assert abs(mr - 1) < 0.02
    assert ed < 0.005


def test_progressive_relmse_falls(tracers, references):
    """Same photons per pass, more passes: the radius shrinks, bias and noise fall together."""
    t, ref = tracers["cornell-box-point"], references["cornell-box-point"]
    errs = []
    for passes in (1, 4, 16):
        img, st = pm(t, photons=40_000 * passes, passes=passes, progressive=True, radius=0.1, spp=4)
        errs.append(relmse(img, ref))
        r = st["radius"]
        assert r[0] == 0.1 and all(b < a for a, b in zip(r, r[1:]))
        assert r[-1] ** 2 == pytest.approx(0.01 * np.prod([(i + 2 / 3) / (i + 1) for i in range(1, passes)]))
    print("progressive relMSE for 1, 4, 16 passes:", errs)
    assert errs[0] > errs[1] > errs[2]


def test_same_seed_bit_identical(tracers):
    t = tracers["cornell-box"]
    a, _ = pm(t, photons=30_000, passes=2, seed=5)
    b, _ = pm(t, photons=30_000, passes=2, seed=5)
    c, _ = pm(t, photons=30_000, passes=2, seed=6)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("name", ["cornell-box", "cornell-box-point"])
def test_coherent_and_independent_converge(name, tracers):
    """Groups of 32 sharing a light sample and a shifted direction sample converge to the
    same image as independent photons (same seed: the same eye samples)."""
    t = tracers[name]
    coh, _ = pm(t, photons="2M", radius=0.03, max_depth=3, photon_groups="coherent", seed=2)
    ind, _ = pm(t, photons="2M", radius=0.03, max_depth=3, photon_groups="independent", seed=2)
    mr, e = mean_ratio(coh, ind), relmse(down(coh), down(ind))
    print(f"{name} coherent / independent: mean ratio {mr:.4f}, downsampled relMSE {e:.4f}")
    assert abs(mr - 1) < 0.02
    assert e < 0.005


@pytest.mark.parametrize("radius, cell_factor, cut_factor", [(0.05, 1.0, 0.0), (0.004, 1.0, 0.0), (0.05, 2.0, 0.0),
                                                             (0.02, 1.0, 8.0), (0.05, 0.5, 64.0)])
def test_kd_cells_equals_hashgrid(tracers, radius, cell_factor, cut_factor):
    """The same photons through both indexes: the same image up to float summation order.
    At r = 0.004 the cell budget (MAX_CELLS) makes the cells larger than the radius; a cut
    factor merges subtrees into grid leaves (at 64, the whole box is one grid)."""
    for name, t in tracers.items():
        a, sa = pm(t, photons=60_000, radius=radius, photon_index="kd-cells", seed=4, cell_factor=cell_factor,
                   cut_factor=cut_factor)
        b, sb = pm(t, photons=60_000, radius=radius, photon_index="hashgrid", seed=4)
        assert sa["photons_stored"] == sb["photons_stored"]
        assert (sa["index"]["cell_size"] > radius * cell_factor) == (radius < 0.01)
        if cut_factor:
            assert sa["index"]["grid_leaves"] < sa["index"]["leaves"]
        assert a.max() > 0
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)


def test_blocks_equal_one_block(tracers):
    """A budget of a few hundred photons forces many blocks: same image as one block."""
    t = tracers["cornell-box"]
    one, s1 = pm(t, photons=20_000, passes=2, seed=7)
    budget = 320 * WORK_BYTES
    many, s2 = pm(t, photons=20_000, passes=2, seed=7, memory_budget=budget)
    assert s1["blocks"] == 2 and s2["block_photons"] == 320 and s2["blocks"] == 2 * 32
    assert s1["photons_stored"] == s2["photons_stored"]
    np.testing.assert_allclose(many, one, rtol=1e-4, atol=1e-6)


def test_threaded_devices_equal_single(tracers, monkeypatch):
    """The several-GPU path (a host thread per device, passes round robin, host sum in pass
    order), forced on two CPU tracers: the single-device image, bit for bit."""
    import engine.photon.mapper as pmod
    monkeypatch.setattr(pmod, "_one_thread_per_device", lambda devices: True)
    scene = tracers["cornell-box"].scene
    single, _ = pm(tracers["cornell-box"], photons=15_000, passes=4, seed=9)
    pair, st = pm([Tracer(scene, "local-stack", "cpu"), Tracer(scene, "local-stack", "cpu")], photons=15_000,
                  passes=4, seed=9)
    assert st["devices"] == ["cpu", "cpu"]
    assert np.array_equal(single, pair)


def test_multi_device_list_equals_single(tracers):
    """Passes dealt round robin over several tracers, summed on the host in pass order."""
    scene = tracers["cornell-box"].scene
    single, _ = pm(tracers["cornell-box"], photons=15_000, passes=3, seed=8)
    pair, st = pm([tracers["cornell-box"], Tracer(scene, "local-stack", "cpu")], photons=15_000, passes=3, seed=8)
    assert st["devices"] == ["cpu", "cpu"]
    assert np.array_equal(single, pair)


def test_max_depth_one_is_emission_only(tracers):
    img, st = pm(tracers["cornell-box"], photons=1000, max_depth=1, spp=16)
    assert st["photons_emitted"] == 0
    lit = img.max(2) > 0
    assert 0 < lit.sum() < 0.05 * lit.size  # only the light itself is seen
    dark, _ = pm(tracers["cornell-box-point"], photons=1000, max_depth=1)
    assert not dark.any()  # a point light is invisible


def test_emitted_power_is_the_lights_power(tracers):
    """Photon powers sum to the lights' total power (4 pi I, pi A L), coherent or not."""
    import warp as wp

    from engine.photon.bsdf import upload_surfaces
    from engine.photon.emission import emit_photons, light_powers, upload_lights
    for name, t in tracers.items():
        scene = t.scene
        _, power = light_powers(scene)
        n = 4096
        for coherent in (0, 1):
            blk = PhotonBlock(n, "cpu")
            wp.launch(emit_photons, n, device="cpu", inputs=[
                upload_lights(scene, "cpu"), t.accel, upload_surfaces(scene, "cpu"), 0, 1, wp.uint32(0), 2, coherent,
                0.05, 1.0 / n, blk.pos, blk.dir, blk.power, blk.prim, blk.flags, blk.id])
            rec = blk.numpy(n)
            np.testing.assert_allclose(rec["power"].astype(np.float64).sum(0), power.sum(0), rtol=1e-4)
            d = rec["dir"]
            np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1, atol=1e-5)
            if name == "cornell-box":
                assert (d[:, 1] < 0).all()  # the ceiling light emits downwards (its front side)
                # cosine-weighted: E[cos] = 2/3
                assert abs(-d[:, 1].mean() - 2 / 3) < 0.03
                if not coherent:
                    # the photons' direction samples are points of the render's R3 sequence:
                    # u1 = sin^2 theta puts 58 to 70 of them in each of 64 bins (independent
                    # photons: Poisson(64), all 64 bins in that range with probability 1e-15)
                    per_bin = np.bincount(np.minimum((1 - d[:, 1].astype(np.float64) ** 2) * 64, 63).astype(int),
                                          minlength=64)
                    assert per_bin.min() >= 58 and per_bin.max() <= 70, (per_bin.min(), per_bin.max())
            else:
                assert np.abs(d.mean(0)).max() < 0.05  # uniform sphere


def test_photon_record_size():
    """The record is the paper's 56 bytes: the sum of the SoA fields' sizes."""
    import warp as wp
    assert PHOTON_BYTES == sum(wp.types.type_size_in_bytes(t) for _, t in PHOTON_FIELDS) == 56
    assert WORK_BYTES == PHOTON_BYTES + 48


def test_parse_count():
    assert parse_count("260K") == 260_000
    assert parse_count("1M") == 1_000_000
    assert parse_count("70M") == 70_000_000
    assert parse_count("2.5M") == 2_500_000
    assert parse_count(12345) == 12345
    assert parse_count("1e6") == 1_000_000
    for bad in ("lots", "1.5", "", "M"):
        with pytest.raises(PhotonbenchError):
            parse_count(bad)


def test_seventy_million_blocks():
    """70M photons on a 1 GiB budget: blocks of whole groups, the block count stated."""
    p = PhotonParams.from_params(dict(photons="70M", passes=35, memory_budget="1G"))
    assert p.pass_photons() == [2_000_000] * 35
    b = p.block_photons()
    assert b % 32 == 0 and b * WORK_BYTES <= 2 ** 30


def test_bad_input_errors(tracers):
    t = tracers["cornell-box"]
    cases = [dict(photons=0), dict(photons=-5), dict(radius=0.0), dict(radius=-1.0), dict(passes=0),
             dict(alpha=1.5), dict(spp=0), dict(max_depth=0), dict(memory_budget=min_memory_budget() - 1),
             dict(bogus=1)]
    for kw in cases:
        with pytest.raises(PhotonbenchError) as e:
            PhotonParams.from_params(kw)
        assert "\n" not in str(e.value)
    with pytest.raises(PhotonbenchError, match=f"at least {min_memory_budget()} bytes"):
        PhotonParams.from_params(dict(memory_budget=100))
    with pytest.raises(UnknownNameError, match="kd-cells"):
        PhotonParams.from_params(dict(photon_index="octree"))
    with pytest.raises(UnknownNameError, match="coherent"):
        PhotonParams.from_params(dict(photon_groups="bundled"))
    dark = copy.copy(t.scene)
    dark.tri_emission = np.zeros_like(dark.tri_emission)
    dark.point_pos = np.zeros((0, 3), np.float32)
    dark.point_intensity = np.zeros((0, 3), np.float32)
    t_dark = copy.copy(t)
    t_dark.scene = dark
    with pytest.raises(PhotonbenchError, match="no lights"):
        render_photonmap(t_dark, PhotonParams(photons=1000), progress=False)


def test_cli_helpers():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0)  # flags the CLI already has are kept
    add_photon_args(ap)
    args = ap.parse_args(["--photons", "260K", "--passes", "4", "--radius", "0.01", "--max-depth", "3",
                          "--progressive", "--alpha", "0.5", "--photon-index", "hashgrid",
                          "--photon-groups", "independent", "--seed", "9", "--device", "cpu"])
    p = params_from_args(args)
    assert (p.photons, p.passes, p.radius, p.max_depth, p.progressive, p.alpha) == (260_000, 4, 0.01, 3, True, 0.5)
    assert (p.photon_index, p.photon_groups, p.seed) == ("hashgrid", "independent", 9)
    d = params_from_args(ap.parse_args([]))
    assert d.photons == PhotonParams().photons and d.seed == 0


def test_tile_order_covers_every_pixel_once():
    """Eye samples run through 8x4 tiles; at a size that is no multiple of the tile, every
    pixel gets exactly one slot and the padding slots none."""
    import warp as wp
    from engine.photon.eye import pixel_slot, tile_pixel, tiled_pixels

    @wp.kernel
    def slots(width: int, height: int, out: wp.array(dtype=wp.int32)):
        j = wp.tid()
        xy = tile_pixel(j, width)
        out[j] = -1
        if xy[0] < width and xy[1] < height:
            out[j] = xy[1] * width + xy[0]
            if pixel_slot(xy[0], xy[1], width) != j:
                out[j] = -2

    w, h = 13, 7
    n = tiled_pixels(w, h)
    out = wp.zeros(n, dtype=wp.int32, device="cpu")
    wp.launch(slots, n, inputs=[w, h, out], device="cpu")
    o = out.numpy()
    assert n == 16 * 8 and not (o == -2).any()
    assert sorted(o[o >= 0]) == list(range(w * h))


def test_odd_resolution_renders_every_pixel():
    scene = load_scene("cornell-box", 13, 7)
    img, _ = pm(Tracer(scene, "local-stack", "cpu"), photons=20_000, radius=0.1, spp=4, seed=1)
    assert img.shape == (7, 13, 3) and (img.sum(-1) > 0).mean() > 0.9


def test_every_grid_leaf_is_cut_into_cells():
    """Leaves without triangles get a full grid too: photons on a split plane descend to the
    side above it, which may be such a leaf (a single cell there once held a whole face)."""
    from engine.photon.index.kd_cells import cell_layout, index_leaves
    t = Tracer(load_scene("cornell-chair", 16, 16), "local-stack", "cpu")
    tree = t.tree
    assert (np.diff(tree.leaf_begin) == 0).any()  # the chair's tree has empty leaves
    info, lo, hi = index_leaves(tree, 0.0)
    assert len(lo) == len(tree.leaf_bounds)
    dims, base, total, cell = cell_layout(lo, hi, 0.02)
    want = np.clip(np.ceil((hi.astype(np.float64) - lo) / cell), 1, None)
    assert (dims == want).all() and total == int(want.prod(1).sum())
    _, st = pm(t, photons=50_000, radius=0.02, max_depth=3, seed=2, cut_factor=0.0)
    runner = next(iter(t.__dict__["_photon_runners"].values()))
    counts = runner.index.cells.cell_count.numpy()[:runner.index.cells.num_cells]
    assert counts.max() < 0.01 * counts.sum()  # no cell holds a face's photons


@pytest.mark.parametrize("algo, layout", [("local-stack", "split"), ("local-stack", "multipass"),
                                          ("kd-restart", "split"), ("short-stack", "multipass"),
                                          ("ropes", "wavefront"), ("warp-bvh", "wavefront")])
def test_every_layout_renders_the_same_image(algo, layout):
    """Photon and eye rays traced by the split, multipass and wavefront layouts (rays handed to the
    layout's kernels between set-up and hit kernels): the same image as the uber kernels,
    bit for bit, on a scene with glass (specular eye chains and photons in flight)."""
    scene = load_scene("cornell-glass", 16, 16)
    p = dict(photons=20_000, passes=2, seed=6, spp=4, radius=0.08, max_depth=6)
    ref, sr = pm(Tracer(scene, algo, "cpu"), **p)
    img, st = pm(Tracer(scene, algo, "cpu"), layout=layout, **p)
    assert ref.max() > 0
    np.testing.assert_array_equal(img, ref)
    assert st["rays"] == sr["rays"] and st["photons_stored"] == sr["photons_stored"]


def test_warp_bvh_photons_only_in_uber():
    scene = load_scene("cornell-box", 8, 8)
    with pytest.raises(PhotonbenchError, match="does not run in the split layout"):
        pm(Tracer(scene, "warp-bvh", "cpu"), photons=1000, layout="split")


def test_one_sample_passes_cover_the_pixel_evenly():
    """spp = 1: pass k's sample of a pixel is point k of the pixel's shifted R2 sequence, the same
    shift in every pass: N passes put about N/64 samples in each of 64 cells (independent points
    leave cells empty: 64 points miss about a third of 64 cells), every point lies in the pixel,
    and pixels are shifted apart."""
    import warp as wp
    from engine.photon.eye import pass_sample

    @wp.kernel
    def place(n: int, seq_seed: int, out: wp.array(dtype=wp.vec2)):
        i = wp.tid()
        out[i] = pass_sample(i % n, seq_seed, i // n)

    n, pixels = 256, 3
    out = wp.empty(n * pixels, dtype=wp.vec2, device="cpu")
    wp.launch(place, n * pixels, inputs=[n, 12345, out], device="cpu")
    xy = out.numpy().reshape(pixels, n, 2)
    assert ((xy >= 0) & (xy < 1)).all()
    for p in range(pixels):
        for k in (64, 256):
            cells = np.floor(xy[p, :k] * 8).astype(int)
            per_cell = np.bincount(cells[:, 0] * 8 + cells[:, 1], minlength=64)
            assert per_cell.min() >= k // 64 - 2 and per_cell.max() <= k // 64 + 2, per_cell
    assert len({tuple(np.round(xy[p, 0], 6)) for p in range(pixels)}) == pixels
    again = wp.empty(n * pixels, dtype=wp.vec2, device="cpu")
    wp.launch(place, n * pixels, inputs=[n, 12345, again], device="cpu")
    np.testing.assert_array_equal(again.numpy(), out.numpy())


def test_light_sample_sequence_covers_the_cube_evenly():
    """nee's light samples (engine/photon/qmc.py, r3_sample): 4096 points of a pixel's shifted R3
    sequence put 3 to 13 in each of 512 cells (independent points: Poisson(8), some cell outside
    that range with probability 1 - 1e-11), all in [0, 1)^3, the same again for the same seed."""
    import warp as wp
    from engine.photon.qmc import r3_sample

    @wp.kernel
    def place(seq_seed: int, pix: int, out: wp.array(dtype=wp.vec3)):
        k = wp.tid()
        out[k] = r3_sample(k, seq_seed, pix)

    for pix in (0, 7):
        out = wp.empty(4096, dtype=wp.vec3, device="cpu")
        wp.launch(place, 4096, inputs=[99, pix, out], device="cpu")
        u = out.numpy()
        assert ((u >= 0) & (u < 1)).all()
        c = np.floor(u * 8).astype(int)
        per_cell = np.bincount(c[:, 0] * 64 + c[:, 1] * 8 + c[:, 2], minlength=512)
        assert per_cell.min() >= 3 and per_cell.max() <= 13, (per_cell.min(), per_cell.max())
        again = wp.empty(4096, dtype=wp.vec3, device="cpu")
        wp.launch(place, 4096, inputs=[99, pix, again], device="cpu")
        np.testing.assert_array_equal(again.numpy(), u)


def test_gather_sequence_fills_the_square_and_is_independent_of_the_eye_sequence():
    """final-gather's directions (engine/photon/qmc.py, r4_pair): 4096 points of a pixel's shifted
    sequence put 61 to 67 in each of 64 cells (independent points: all 64 cells in that range
    with probability 7e-31); joined with the eye's R2 points of the same index k, the 4-D points
    leave none of 256 cells empty (independent points leave one empty with probability 3e-5; an
    R2 sequence there, differing from the eye's by a constant shift, leaves half of them empty:
    the joint sequence would be degenerate)."""
    import warp as wp
    from engine.photon.eye import pass_sample
    from engine.photon.qmc import r4_pair

    @wp.kernel
    def place(eye_seed: int, seq_seed: int, pix: int, out: wp.array(dtype=wp.vec4)):
        k = wp.tid()
        a = pass_sample(k, eye_seed, pix)
        b = r4_pair(k, seq_seed, pix)
        out[k] = wp.vec4(a[0], a[1], b[0], b[1])

    for pix in (0, 7, 1000):
        out = wp.empty(4096, dtype=wp.vec4, device="cpu")
        wp.launch(place, 4096, inputs=[5, 77, pix, out], device="cpu")
        u = out.numpy()
        assert ((u >= 0) & (u < 1)).all()
        c = np.floor(u[:, 2:] * 8).astype(int)
        per_cell = np.bincount(c[:, 0] * 8 + c[:, 1], minlength=64)
        assert per_cell.min() >= 61 and per_cell.max() <= 67, (per_cell.min(), per_cell.max())
        c = np.floor(u * 4).astype(int)
        joint = np.bincount(((c[:, 0] * 4 + c[:, 1]) * 4 + c[:, 2]) * 4 + c[:, 3], minlength=256)
        assert joint.min() > 0, joint.min()


@pytest.mark.parametrize("estimator, groups", [("direct-vis", "coherent"), ("direct-vis", "independent"),
                                               ("nee", "coherent"), ("final-gather", "coherent")])
def test_a_reused_pass_runner_takes_each_renders_seed(estimator, groups):
    """The tracer keeps its pass runner across renders (buffers, uploads): a render's streams
    over the whole render (the eye, light and gather sequences' shifts, the emission sequence
    and its stride) come from that render's parameters, not the first render's. Seed 5 after a
    render of seed 4 (10 photons a pass fewer: the same runner) is the image of seed 5 on a
    fresh tracer."""
    scene = load_scene("cornell-glass", 12, 12)
    p = dict(photons=6000, passes=3, spp=2, radius=0.06, progressive=True, estimator=estimator,
             photon_groups=groups, estimator_params={"gather_rays": 2} if estimator == "final-gather" else None)
    reused = Tracer(scene, "local-stack", "cpu")
    pm(reused, **dict(p, seed=4, photons=5970))
    again, _ = pm(reused, **dict(p, seed=5))
    assert len(reused.__dict__["_photon_runners"]) == 1  # both renders ran on one runner
    fresh, _ = pm(Tracer(scene, "local-stack", "cpu"), **dict(p, seed=5))
    assert fresh.max() > 0
    np.testing.assert_array_equal(again, fresh)


@pytest.mark.parametrize("index", ["kd-cells", "hashgrid"])
def test_tally_reads_each_builds_own_counts(index, monkeypatch):
    """tally() (the generation's host round trip) reads its build's (stored, alive) from the
    copy the build queued, not from the offsets when asked: the same numbers as the offsets
    read then, generation after generation, and every generation that bounces asks."""
    from engine.photon.index.base import PhotonIndex
    seen = []

    def checked(self):
        got = original(self)
        tail = self.offsets.numpy()[self.num_keys:]
        assert got == (int(tail[0]), int(tail[1]))
        seen.append(got)
        return got

    original = PhotonIndex.tally
    monkeypatch.setattr(PhotonIndex, "tally", checked)
    t = Tracer(load_scene("cornell-glass", 12, 12), "local-stack", "cpu")
    pm(t, photons=4000, passes=2, radius=0.06, photon_index=index, seed=3)
    assert len(seen) >= 2 * 4 and all(0 < alive <= 4000 for _, alive in seen)
    assert len({alive for _, alive in seen}) > 2  # survivors shrink generation after generation
