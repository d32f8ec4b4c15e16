"""The effect planner: what it drops changes nothing; what it keeps is needed."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ibl_dr.augment.augmenter import Augmenter
from ibl_dr.augment.planner import EffectPlanner
from ibl_dr.core.exr import read_exr
from ibl_dr.lighting import volume as V
from ibl_dr.offline import transport as O
from ibl_dr.render.frame import Lighting
from ibl_dr.render.realtime import RealtimeRenderer
from ibl_dr.scene.spec import load_scene
from ibl_dr.scene.sun import sun_position

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.gl, pytest.mark.mitsuba]


def _layout(scene):

    g = O.envmap_gbuffer(scene, height=64, width=128)
    _, far = O.footprint_distance_range(scene, height=64, width=128)
    return V.probe_layout(scene, g.surface_id, far, M=32)


def _result(scene, when, *, sun_visible=True):
    """A frame result for the planner: the solar position of ``when`` and a sunny estimate."""
    from types import SimpleNamespace

    est = SimpleNamespace(
        sun_visible=sun_visible, reason="ok", Pa=np.array([0.15, 0.24, 0.42]),
        Pd=np.array([1.48, 1.23, 0.93]),
    )  # fmt: skip
    return SimpleNamespace(estimate=est, sun=sun_position(scene.site, when))


def _render_both(scene, lay, l, **flags):

    coeffs = np.zeros((lay.n_probes, 9, 3))
    coeffs[:, 0] = 1.0
    lit = Lighting(Pa=np.full(3, 0.3), Pd=np.full(3, 1.2), l=l, coeffs=coeffs)
    with RealtimeRenderer(scene, lay) as r:
        on = r.render(lit, keep_stencil=True)
        return on, r.render(dataclasses.replace(lit, **flags))


def test_no_real_caster_near_the_object_drops_real_shadows_and_changes_nothing():

    scene = load_scene(ROOT / "scenes" / "parking")
    when = "2026-10-15T15:30:00"
    open_ground = dataclasses.replace(scene, surfaces=[scene.surface("tarmac")])
    lay = _layout(open_ground)
    res = _result(open_ground, when)
    plan = EffectPlanner(open_ground, lay).plan(res, res.sun.direction)
    assert plan.sun and not plan.real_shadows and plan.virtual_shadows
    on, off = _render_both(open_ground, lay, res.sun.direction, real_shadows=False)
    np.testing.assert_array_equal(on.layer, off.layer)
    # the full scene at the same time: the low wall shades suzanne — kept, and needed
    lay = _layout(scene)
    plan = EffectPlanner(scene, lay).plan(res, res.sun.direction)
    assert plan.real_shadows, plan.why["real_shadows"]
    on, off = _render_both(scene, lay, res.sun.direction, real_shadows=False)
    differ = np.any(on.layer != off.layer, axis=-1)
    # the sunward object pixels the wall shades, and nothing else
    assert differ.sum() > 20 and not (differ & ~on.real_shadow_on_virtual()).any()


def test_hidden_sun_and_night_drop_the_sun_term():

    scene = load_scene(ROOT / "scenes" / "courtyard")
    lay = _layout(scene)
    pl = EffectPlanner(scene, lay)
    cloudy = _result(scene, "2026-06-21T13:00:00", sun_visible=False)
    plan = pl.plan(cloudy, cloudy.sun.direction)
    assert not plan.sun and not plan.real_shadows and not plan.virtual_shadows
    assert "hidden" in plan.why["sun"]
    night = _result(scene, "2026-06-21T23:30:00")
    assert not pl.plan(night, night.sun.direction).sun
    assert len(plan.probes) < lay.n_probes  # only the probes near the statue


def test_overcast_frame_gives_a_plan_without_the_sun(offline_quick_parking):
    """End to end: an overcast frame made by the model itself; the estimate reports the sun
    hidden and the augmenter's plan drops the sun term and both shadow sets."""

    off = offline_quick_parking
    rho = read_exr(off / "camera_albedo.exr").astype(np.float64)
    c = read_exr(off / "camera_sky_weight.exr").astype(np.float64)
    frame = rho / np.pi * c * np.array([0.3, 0.35, 0.4])
    scene = load_scene(ROOT / "scenes" / "parking")
    with Augmenter(scene, off) as aug:
        a = aug.frame(frame, "2026-10-15T13:00:00")
        ao = aug.renderer.sky_occlusion
    assert not a.result.estimate.sun_visible
    assert not a.plan.sun and not a.lighting.sun
    # no sun shadow: the real scene is darkened only by the objects' sky occlusion, 1 − ao
    real = ~a.layer.coverage
    np.testing.assert_allclose(a.layer.darkening[real], (1 - ao)[real], atol=1e-6)


def test_maps_made_ahead_give_the_frames_made_without_them(offline_quick_parking):
    """A sequence at a steady cadence, the sun crossing the sharp maps' threshold three times:
    with the look-ahead (the per-sun maps of each switch made on the worker while the frames
    before it render) every frame is the one made without it, and the switches took the maps
    made ahead (bit for bit: the predicted sun is the frame's own)."""
    import pandas as pd

    from ibl_dr.cli.bench import _model_frame

    scene = load_scene(ROOT / "scenes" / "parking")
    t0 = pd.Timestamp(scene.capture.time)
    suns = [sun_position(scene.site, (t0 + pd.Timedelta(seconds=30 * k)).isoformat())
            for k in range(11)]  # fmt: skip
    out = {}
    for ahead in (True, False):
        with Augmenter(scene, offline_quick_parking, look_ahead=ahead) as aug:
            frame = _model_frame(aug.estimator, suns[0])
            out[ahead] = [aug.frame(frame, s).hdr for s in suns]
            used = [c.ahead_used for c in (aug.estimator.cache, aug.relighter.cache)]
            misses = aug.estimator.cache.misses
            fill = aug.renderer.fill_cache
        if ahead:
            assert misses >= 3 and used[0] == used[1] == misses - 1  # all but the first
            assert fill is not None and fill.ahead_used >= 2
        else:
            assert used == [0, 0]
    for a, b in zip(out[True], out[False], strict=True):
        np.testing.assert_array_equal(a, b)
