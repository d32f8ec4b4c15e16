"""Differential-rendering references and the evaluate job."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _small(scene, w=160, h=120):
    f = w / scene.camera.resolution[0]
    cam = dataclasses.replace(
        scene.camera,
        resolution=(w, h),
        fx=scene.camera.fx * f,
        fy=scene.camera.fy * f,
        cx=scene.camera.cx * f,
        cy=scene.camera.cy * f,
    )
    return dataclasses.replace(scene, camera=cam)


@pytest.mark.mitsuba
@pytest.mark.gl
def test_differential_composite_is_the_background_where_the_object_has_no_influence():
    """Same sampler seed with and without the object: a pixel none of whose paths meets it gets
    identical samples, so the composite is exactly the background there (and outside the
    influence box); where the object shades sunlit ground the composite is darker."""
    from ibl_dr import differential as DF
    from ibl_dr import offline as O
    from ibl_dr import volume as V
    from ibl_dr.frames import SkyState, render_frame
    from ibl_dr.render.mitsuba_check import reference_layer
    from ibl_dr.render.realtime import Lighting
    from ibl_dr.scene import load_scene
    from ibl_dr.sun import sun_position

    scene = _small(load_scene(ROOT / "scenes" / "courtyard"))
    l = sun_position(scene.site, "2026-06-21T17:30:00").direction
    state = SkyState.of_scene(scene, l)
    g = O.envmap_gbuffer(scene, height=32, width=64)
    _, far = O.footprint_distance_range(scene, height=32, width=64)
    lay = V.probe_layout(scene, g.surface_id, far, M=16)
    lit = Lighting(Pa=np.ones(3), Pd=np.ones(3), l=l, coeffs=np.zeros((lay.n_probes, 9, 3)))
    ref = reference_layer(scene, lay, lit)
    assert ref.virtual.sum() > 20 and ref.shadow_on_real.sum() > 10
    pair = DF.render_pair(scene, state, ref.virtual, ref.shadow_on_real, spp=32, max_passes=2)
    B = render_frame(scene, state, spp=16, seed=5)
    R = DF.composite(pair, B)
    inside = np.zeros(B.shape[:2], bool)
    inside[pair.box.slices()] = True
    np.testing.assert_array_equal(R[~inside], B[~inside])
    same = np.zeros_like(inside)
    same[pair.box.slices()] = np.all(pair.L_obj == pair.L_noobj, axis=-1)
    same &= ~ref.virtual
    assert same.sum() > 0.1 * (inside & ~ref.virtual).sum()
    np.testing.assert_array_equal(R[same], B[same])
    shade = ref.shadow_on_real
    darker = np.mean(R[shade].sum(-1) < B[shade].sum(-1))
    assert darker > 0.9


def test_delta_e2000_and_region_metrics():
    from ibl_dr.evaluate import delta_e2000, region_metrics

    a = np.full((4, 5, 3), 128, np.uint8)
    assert np.all(delta_e2000(a, a) == 0)
    b = a.copy()
    b[0, 0] = (140, 128, 128)
    dE = delta_e2000(a, b)
    assert dE[0, 0] > 1 and np.all(dE.ravel()[1:] == 0)
    m = np.zeros((4, 5), bool)
    m[0, :2] = True
    hdr = np.ones((4, 5, 3))
    r = region_metrics(hdr * 1.1, hdr, dE, m)
    assert r["pixels"] == 2 and abs(r["delta_e2000_mean"] - dE[0, 0] / 2) < 1e-12
    assert abs(r["rel_error_mean"] - 0.1) < 1e-9 and abs(r["rmse_rel"] - 0.1) < 1e-9
    assert region_metrics(hdr, hdr, dE, np.zeros_like(m))["delta_e2000_mean"] is None


@pytest.mark.mitsuba
@pytest.mark.gl
@pytest.mark.slow
def test_evaluate_quick_runs_end_to_end(offline_quick_parking, tmp_path):
    """``ibl-dr evaluate --quick`` on the parking scene: the summary keys of the issue, finite
    figures, the images written."""
    from ibl_dr.cli import main

    out = tmp_path / "ev"
    argv = ["evaluate", str(ROOT / "scenes" / "parking"), "--quick", "--out", str(out)]
    assert main([*argv, "--offline", str(offline_quick_parking)]) == 0
    rep = json.loads((out / "evaluate.json").read_text())
    s = rep["summary"]
    for key in (
        "object_delta_e2000_mean",
        "shadow_delta_e2000_mean",
        "Pa_rel_error",
        "Pd_rel_error",
        "probe_irradiance_rel_error",
        "realtime_ms_per_frame",
    ):
        assert s[key] is not None and np.isfinite(s[key]), key
    assert len(rep["frames"]) == 2
    for f in rep["frames"]:
        d = out / f["label"]
        assert (d / "augmented.png").is_file() and (d / "reference.exr").is_file()


@pytest.mark.mitsuba
@pytest.mark.slow
def test_references_on_a_dask_cluster_equal_a_serial_run():
    """The references ``ibl-dr evaluate --workers N`` path-traces as tasks equal the serial
    ones, bit for bit (masks, both renders, their halves)."""
    from ibl_dr.evaluate_job import reference_task
    from ibl_dr.frames import SkyState
    from ibl_dr.scene import load_scene
    from ibl_dr.sequence import run_tasks
    from ibl_dr.sun import sun_position

    scene = load_scene(ROOT / "scenes" / "parking")
    l = sun_position(scene.site, "2026-10-15T13:00:00").direction
    states = [SkyState.of_scene(scene, l), SkyState.of_scene(scene, l, sun_scale=0.2)]
    kw = dict(scene_path=str(scene.root), quick=True, spp=4, passes=2)
    serial = run_tasks(reference_task, states, progress=False, **kw)
    dask = run_tasks(reference_task, states, workers=2, progress=False, **kw)
    for (la, pa), (lb, pb) in zip(serial, dask, strict=True):
        np.testing.assert_array_equal(la.shadow_on_real, lb.shadow_on_real)
        np.testing.assert_array_equal(la.virtual, lb.virtual)
        np.testing.assert_array_equal(pa.L_obj, pb.L_obj)
        np.testing.assert_array_equal(pa.L_noobj, pb.L_noobj)
        np.testing.assert_array_equal(pa.halves[1], pb.halves[1])
        assert pa.spp == pb.spp == 8 and pa.box == pb.box
