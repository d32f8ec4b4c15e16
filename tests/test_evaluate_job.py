"""Differential-rendering references and the evaluate job."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

from ibl_dr.cli.main import main
from ibl_dr.core.display import auto_exposure
from ibl_dr.core.io import portable_name
from ibl_dr.evaluate import differential as DF
from ibl_dr.evaluate.frames import SkyState, render_frame
from ibl_dr.evaluate.metrics import delta_e2000, region_metrics
from ibl_dr.evaluate.references import Reference, reference_task
from ibl_dr.evaluate.score import score_frame
from ibl_dr.evaluate.skies import sky_state
from ibl_dr.evaluate.states import STATES
from ibl_dr.lighting import volume as V
from ibl_dr.mitsuba import build as MS
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.offline import transport as O
from ibl_dr.render.frame import Lighting
from ibl_dr.render.mitsuba_check import reference_layer
from ibl_dr.scene.spec import load_scene
from ibl_dr.scene.sun import sun_position
from ibl_dr.sequence.folder import run_tasks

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

    scene = _small(load_scene(ROOT / "scenes" / "courtyard"))
    l = sun_position(scene.site, "2026-06-21T17:30:00").direction
    state = sky_state(scene, l)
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


def _pair(L_obj, L_noobj, mask):

    h, w = mask.shape
    return DF.ReferencePair(L_obj, L_noobj, DF.Box(0, 0, w, h), mask, ~mask, 1, 0.0)


def test_ratio_and_additive_forms_agree_without_noise_and_differ_in_the_frames_noise():
    """On real pixels the two forms give ``L_obj`` for a noise-free frame ``B = L_noobj``; a
    frame with relative noise ``n`` gives ``L_obj·(1 + n)`` in the ratio form (the noise
    scaled with the shading, as the compositor scales it) and ``L_obj + n·L_noobj`` in the
    additive form (the noise whole under the shadow)."""

    rng = np.random.default_rng(1)
    mask = np.zeros((6, 7), bool)
    mask[1:3, 2:4] = True
    L0 = rng.uniform(0.2, 1.0, (6, 7, 3))
    L1 = L0 * rng.uniform(0.05, 1.2, (6, 7, 3))  # a shadow here, light reflected there
    pair = _pair(L1, L0, mask)
    for form in DF.FORMS:
        R = DF.composite(pair, L0, form=form)
        np.testing.assert_allclose(R, L1, rtol=1e-12)
    n = rng.normal(0, 0.05, (6, 7, 3))
    B = L0 * (1 + n)
    real = ~mask
    np.testing.assert_allclose(DF.composite(pair, B)[real], (L1 * (1 + n))[real], rtol=1e-12)
    np.testing.assert_allclose(
        DF.composite(pair, B, form="additive")[real], (L1 + n * L0)[real], rtol=1e-12
    )
    np.testing.assert_array_equal(DF.composite(pair, B)[mask], L1[mask])
    # no light without the objects in a channel: nothing to scale, the additive form there
    L0z = L0.copy()
    L0z[0, 0, 1] = 0.0
    R = DF.composite(_pair(L1, L0z, mask), B)
    assert R[0, 0, 1] == B[0, 0, 1] + L1[0, 0, 1]
    with pytest.raises(ValueError, match="form"):
        DF.composite(pair, B, form="multiplicative")


def test_lights_share_the_samples_in_powers_of_four():

    l = (0.3, 0.8, 0.52)
    two = DF._lights(SkyState(l), 512)
    assert [n for _, n in two] == [256, 256]
    assert list(two[0][0]) == ["sun_disc"] and list(two[1][0]) == ["sky"]  # one light each
    assert [n for _, n in DF._lights(SkyState(l), 100)] == [16, 16]  # 50 → 16
    sky = DF._lights(SkyState(l, sun_scale=0.0), 512)  # overcast: the sky alone
    assert [n for _, n in sky] == [256] and list(sky[0][0]) == ["sky"]
    with pytest.raises(ValueError, match="neither sun nor sky"):
        DF._lights(SkyState(l, sun_scale=0.0, sky_scale=0.0), 512)


@pytest.mark.mitsuba
def test_sun_and_sky_rendered_apart_sum_to_the_sunsky_render():
    """The light is linear in the emitter, and the baked light is Mitsuba's ``sunsky``: the
    baked sun disc alone plus the baked sky alone (the references' sampler) equals ``sunsky``
    itself with both and independent samples, to the noise of the frame's mean (4σ from the
    per-pixel spread)."""

    scene = _small(load_scene(ROOT / "scenes" / "courtyard"))
    state = sky_state(scene, sun_position(scene.site, "2026-06-21T10:00:00").direction)
    mask = np.zeros((120, 160), bool)
    mask[60:80, 70:90] = True  # any pixels: only the box matters here
    pair = DF.render_pair(scene, state, mask, mask, spp=128, max_passes=1, margin=100)
    assert pair.box == DF.Box(0, 0, 160, 120) and pair.spp == 128  # 64 sun + 64 sky
    sensor = MS.perspective_sensor_dict(scene.camera, spp=64)  # independent samples
    both = MS.build(scene, emitter=state.sunsky_emitter(), sensors={"camera": sensor},
                    integrator={"type": "path", "max_depth": 8})  # fmt: skip
    imgs = np.stack([R.render(both, spp=64, seed=100 + k) for k in range(8)]).mean(-1)
    Y = imgs.mean(0)
    se = np.sqrt(imgs.var(0, ddof=1).mean() / 8 / Y.size)  # of the mean over the frame
    split = pair.L_noobj.mean(-1)
    # the split's own noise is below the independent render's at equal spp (docstring of
    # ibl_dr.evaluate.differential.SAMPLER): σ of the difference ≤ √2·se
    assert abs(split.mean() - Y.mean()) < 4 * np.sqrt(2) * se


def test_delta_e2000_and_region_metrics():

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


def test_score_frame_scores_every_region_against_both_forms():

    rng = np.random.default_rng(0)
    R = rng.uniform(0.05, 0.5, (6, 8, 3))
    halves = np.stack([R * 1.02, R * 0.98])
    m = np.zeros((6, 8), bool)
    m[1:3, 1:4] = True
    regions = {"object": m, "shadow": ~m}
    ref = Reference(R, R * 1.1, halves, m, ~m, np.zeros((6, 8), np.int32), 64, 0.01)
    same = score_frame(R, ref, regions)
    assert np.all(same.delta_e == 0) and same.metrics["object"]["delta_e2000_mean"] == 0
    assert same.additive["object"] > 0 and same.noise_floor["shadow"] > 0
    assert same.exposure == auto_exposure(R) and same.ref8.dtype == np.uint8
    s = score_frame(R * 1.2, ref, regions, exposure=2.0, additive=False, noise=False)
    assert s.additive is None and s.noise_floor is None and s.exposure == 2.0
    assert s.metrics["shadow"]["pixels"] == int((~m).sum())
    assert abs(s.metrics["object"]["rel_error_mean"] - 0.2) < 1e-9
    one_pass = dataclasses.replace(ref, R_half=np.zeros((0, 6, 8, 3)))
    assert score_frame(R, one_pass, regions).noise_floor == {"object": None, "shadow": None}


@pytest.mark.mitsuba
@pytest.mark.gl
@pytest.mark.slow
def test_evaluate_quick_runs_end_to_end(offline_quick_parking, tmp_path):
    """``ibl-dr evaluate --quick`` on the parking scene: the summary keys of the issue, finite
    figures, the images written."""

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
        "realtime_ms_per_frame_sun_moved",
        "reference_noise_delta_e2000_object",
        "reference_noise_delta_e2000_shadow",
        "shadow_delta_e2000_mean_additive_reference",
    ):
        assert s[key] is not None and np.isfinite(s[key]), key
    assert len(rep["frames"]) == 2
    for f in rep["frames"]:
        d = out / f["folder"]
        assert (d / "augmented.png").is_file() and (d / "reference.exr").is_file()


@pytest.mark.mitsuba
@pytest.mark.slow
def test_references_on_a_dask_cluster_equal_a_serial_run():
    """The references ``ibl-dr evaluate --workers N`` path-traces as tasks equal the serial
    ones, bit for bit (masks, both renders, their halves)."""

    scene = load_scene(ROOT / "scenes" / "parking")
    l = sun_position(scene.site, "2026-10-15T13:00:00").direction
    states = [sky_state(scene, l), sky_state(scene, l, sun_scale=0.2)]
    kw = dict(scene_path=str(scene.root), quick=True, spp=8, passes=2)
    serial = run_tasks(reference_task, states, progress=False, **kw)
    dask = run_tasks(reference_task, states, workers=2, progress=False, **kw)
    for (la, pa), (lb, pb) in zip(serial, dask, strict=True):
        np.testing.assert_array_equal(la.shadow_on_real, lb.shadow_on_real)
        np.testing.assert_array_equal(la.virtual, lb.virtual)
        np.testing.assert_array_equal(pa.L_obj, pb.L_obj)
        np.testing.assert_array_equal(pa.L_noobj, pb.L_noobj)
        np.testing.assert_array_equal(pa.halves[1], pb.halves[1])
        # 8 spp a pass: 4 of the sun and 4 of the sky (cloud: both lights too), 2 passes
        assert pa.spp == pb.spp == 16 and pa.box == pb.box


def test_state_folders_are_portable_names():

    assert portable_name("sun moved 15°") == "sun_moved_15deg"
    for states in STATES.values():
        names = [portable_name(ls.label) for ls in states]
        assert all(re.fullmatch(r"[A-Za-z0-9._-]+", n) for n in names)
        assert len(set(names)) == len(names)  # one folder per state of a scene
