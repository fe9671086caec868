"""The MIS weights of the bidirectional estimators sum to one over every technique of a path.

A path of n segments, light y_0 (an area light), surface vertices y_1 .. y_{n-1}, then the
pinhole, is given by its geometry and densities only (random squared distances, cosines and
BSDF densities in both directions). The kernel below walks it with engine/photon/vcm/kernels.py's
own functions, the light subpath from y_0 and the camera subpath from the pinhole, and asks each
technique for its weight as the kernels do: the camera subpath finding the light (s = 0),
next-event estimation (s = 1), connections of light vertex y_{s-1} to camera vertex y_s, light
tracing (y_{n-1} to the camera) and merging at each y_s. The oracle writes every technique's
density out as products of area densities (Veach's p_s; merging: a connection times
P_L(y_s) pi r^2, with N_L light paths against a camera path's one; light tracing: N_L light paths
against spp camera paths a pixel) and gives the power or balance heuristic's weights. The
recursive weights must equal them, and they sum to one, for vcm, bdpt and bpm alike.
"""
import math

import numpy as np
import pytest
import warp as wp

from engine.photon.vcm.mis import (mis_arrive, mis_camera_start, mis_emit, mis_scatter, weight_camera, weight_connect,
                                   weight_hit, weight_merge, weight_nee)

N = 5  # segments: y_0 (light), y_1 .. y_4, the camera


@wp.kernel
def path_weights(D: wp.array(dtype=float), co: wp.array(dtype=float), ci: wp.array(dtype=float),
                 pf: wp.array(dtype=float), pr: wp.array(dtype=float), pA: float, d_cam: float, c_sc: float,
                 cpw: float, n_light: float, spp: int, use_vc: int, vm_weight: float, vc_weight: float,
                 hit_weight: float, power: int,
                 mL: wp.array(dtype=wp.vec3), mC: wp.array(dtype=wp.vec3), out: wp.array(dtype=float)):
    """out: [hit, nee, connect s = 2 .. n-1, light tracing, merge s = 1 .. n-1]."""
    n = N
    # the light subpath: y_0, then y_1 .. y_{n-1}
    m = mis_emit(pA, pA * co[0] / wp.pi, co[0], 1, 0, hit_weight, power)
    for i in range(1, n):
        m = mis_arrive(m, D[i - 1], ci[i], power)
        mL[i] = m
        m = mis_scatter(m, co[i], pf[i], pr[i], False, use_vc, vm_weight, vc_weight, power)
    # the camera subpath: y_{n-1} .. y_1, then y_0 on the light
    m = mis_camera_start(n_light, spp, cpw, power)
    m = mis_arrive(m, d_cam, c_sc, power)
    mC[n - 1] = m
    for i in range(n - 1, 0, -1):
        m = mis_scatter(m, ci[i], pr[i], pf[i], False, use_vc, vm_weight, vc_weight, power)
        m = mis_arrive(m, D[i - 1], co[i - 1], power)
        mC[i - 1] = m
    out[0] = weight_hit(mC[0], pA, pA * co[0] / wp.pi, use_vc, power)
    out[1] = weight_nee(mC[1], pr[1], pf[1], pA * D[0] / co[0], (co[0] / wp.pi) * ci[1] / D[0], vm_weight, power)
    for s in range(2, n):
        out[s] = weight_connect(mL[s - 1], mC[s], pr[s] * co[s - 1] / D[s - 1], pf[s - 1] * ci[s] / D[s - 1],
                                pr[s - 1], pf[s], vm_weight, power)
    out[n] = weight_camera(mL[n - 1], float(spp) * cpw * c_sc / d_cam / n_light, pr[n - 1], vm_weight, power)
    for s in range(1, n):
        out[n + s] = weight_merge(mL[s], mC[s], pr[s], pf[s], vc_weight, power)


def oracle(g, n_light, spp, radius, use_vc, use_vm, beta):
    """Every technique's weight from its density written out (same order as path_weights)."""
    D, co, ci, pf, pr = g["D"], g["co"], g["ci"], g["pf"], g["pr"]
    n = N
    PL = np.zeros(n)
    PL[0] = g["pA"]
    PL[1] = co[0] / math.pi * ci[1] / D[0]
    for i in range(2, n):
        PL[i] = pf[i - 1] * ci[i] / D[i - 1]
    PC = np.zeros(n)
    PC[n - 1] = g["cpw"] * g["c_sc"] / g["d_cam"]
    for i in range(n - 2, -1, -1):
        PC[i] = pr[i + 1] * co[i] / D[i]
    vc = [np.prod(PL[:s]) * np.prod(PC[s:]) for s in range(n)]  # s light vertices, camera the rest
    eta = math.pi * radius ** 2 * n_light
    terms = [vc[0]] + [v * use_vc for v in vc[1:]]                       # hit, nee, connections (one each)
    terms.append(np.prod(PL) * n_light / spp * use_vc)                   # light tracing: N_L against spp
    terms += [vc[s] * PL[s] * eta * use_vm for s in range(1, n)]         # merging at y_s: N_L light paths
    t = np.array(terms) ** beta
    return t / t.sum()


def geometry(rng):
    return dict(D=rng.uniform(0.2, 3.0, N), co=rng.uniform(0.1, 1.0, N), ci=rng.uniform(0.1, 1.0, N),
                pf=rng.uniform(0.05, 4.0, N), pr=rng.uniform(0.05, 4.0, N), pA=float(rng.uniform(0.2, 2.0)),
                d_cam=float(rng.uniform(1.0, 9.0)), c_sc=float(rng.uniform(0.2, 1.0)),
                cpw=float(rng.uniform(500.0, 5000.0)))


@pytest.mark.parametrize("technique", ["vcm", "bdpt", "bpm"])
@pytest.mark.parametrize("heuristic", ["power", "balance"])
def test_weights_are_the_written_out_heuristic_and_sum_to_one(technique, heuristic):
    from engine.photon.vcm.runner import TECHNIQUES
    use_vc, use_vm, _ = TECHNIQUES[technique]
    power = int(heuristic == "power")
    beta = 2 if power else 1
    rng = np.random.default_rng(7)
    for case in range(6):
        g = geometry(rng)
        n_light, spp, radius = float(rng.choice([1024, 65536])), int(rng.choice([1, 4])), float(rng.uniform(0.005, 0.1))
        eta = math.pi * radius * radius * n_light
        mis = (lambda x: x * x) if power else (lambda x: x)
        vm_weight = mis(eta) if use_vm else 0.0
        vc_weight = mis(1.0 / eta) if use_vc and use_vm else 0.0
        hit_weight = mis(1.0 / eta) if use_vm else 0.0
        arrs = {k: wp.array(np.asarray(g[k], np.float32), dtype=float, device="cpu") for k in ("D", "co", "ci", "pf", "pr")}
        out = wp.zeros(2 * N, dtype=float, device="cpu")
        mL = wp.zeros(N, dtype=wp.vec3, device="cpu")
        mC = wp.zeros(N, dtype=wp.vec3, device="cpu")
        wp.launch(path_weights, 1, inputs=[arrs["D"], arrs["co"], arrs["ci"], arrs["pf"], arrs["pr"], g["pA"], g["d_cam"],
                                           g["c_sc"], g["cpw"], n_light, spp, use_vc, vm_weight, vc_weight, hit_weight,
                                           power, mL, mC, out], device="cpu")
        w = out.numpy().astype(np.float64)
        expect = oracle(g, n_light, spp, radius, use_vc, use_vm, beta)
        used = expect > 0  # the estimator's techniques (the others it never runs)
        print(technique, heuristic, case, np.round(w, 5), "sum", w[used].sum())
        np.testing.assert_allclose(w[used], expect[used], rtol=2e-4, atol=1e-6)
        assert w[used].sum() == pytest.approx(1.0, abs=5e-4)
