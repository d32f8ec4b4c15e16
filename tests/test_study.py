"""The accuracy–time study: its Pareto front and tables, the configurations it varies (ambient
models, coarser env maps, variants sharing their parts)."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from ibl_dr.augment.augmenter import Augmenter, AugmentOptions
from ibl_dr.cli import study
from ibl_dr.cli.study import StudyRow, configurations, markdown, pareto_front, summarise
from ibl_dr.core.envmap import sh9_irradiance
from ibl_dr.core.exr import read_exr
from ibl_dr.lighting.relight import load_envmaps
from ibl_dr.scene.spec import load_scene

ROOT = Path(__file__).resolve().parents[1]


def test_pareto_front_keeps_only_points_nothing_beats():

    pts = [(10.0, 2.0), (5.0, 3.0), (20.0, 2.5), (30.0, 1.0), (5.0, 4.0), (40.0, 1.0)]
    front = pareto_front(pts)
    assert front == [1, 0, 3]
    for i, (c, e) in enumerate(pts):  # every dropped point is beaten by one on the front
        if i not in front:
            assert any(pts[j][0] <= c and pts[j][1] <= e for j in front)
    # within the timing tolerance a faster point is no faster: (5, 3) loses to (5.4, 2)
    assert pareto_front([(5.0, 3.0), (5.4, 2.0), (9.0, 1.0)], rel_tol=0.1) == [1, 2]
    assert pareto_front([(5.0, 3.0), (5.6, 2.0), (9.0, 1.0)], rel_tol=0.1) == [0, 1, 2]


#: (config, object ΔE, shadow ΔE, ms) of a made-up study
_CONFIGS = [("fast", 3.0, 4.0, 1.0), ("good", 1.0, 2.0, 10.0), ("slow_bad", 2.0, 5.0, 20.0),
            ("best", 0.5, 0.5, 100.0)]  # fmt: skip


def _rows():
    rows = []
    for scene in ("a", "b"):
        for frame in ("noon", "cloud"):
            for cfg, obj, shadow, ms in _CONFIGS:
                rows.append(StudyRow(scene=scene, frame=frame, config=cfg, label=cfg.upper(),
                                     group="g", object_delta_e2000=obj,
                                     shadow_delta_e2000=None if frame == "cloud" else shadow,
                                     ms=ms, reference_spp=512))  # fmt: skip
    return rows


def test_summary_averages_regions_and_marks_the_front():

    s = {e["config"]: e for e in summarise(_rows())}
    # the shadow mean skips frames with no shadow region instead of counting them as 0
    assert s["good"]["shadow_delta_e2000"] == 2.0 and s["good"]["delta_e2000"] == 1.5
    assert [n for n, e in s.items() if e["pareto"]] == ["fast", "good", "best"]
    assert s["good"]["scenes"]["b"] == {"object_delta_e2000": 1.0, "shadow_delta_e2000": 2.0}
    md = markdown(list(s.values()), {"command": "ibl-dr study", "seconds": 60.0, "machine": "m",
                                     "scenes": ["a", "b"], "frames": 4,
                                     "reference_max_spp": 512})  # fmt: skip
    assert md.count("**P**") == 3 + 1  # three front rows and the legend
    # the steps along the front: fast → good gains 3.5 − 1.5 = 2.00 ΔE for 9.0 ms
    assert "| GOOD | 1.50 | 10.0 | 2.00 | 9.0 |" in md


def test_run_study_writes_csv_markdown_plot_and_json(tmp_path, monkeypatch):

    monkeypatch.setattr(study, "study_scene", lambda s, **kw: [r for r in _rows() if r.scene == s])
    monkeypatch.setattr(study, "_checked_scene", lambda s: s)
    rep = study.run_study(["a", "b"], tmp_path / "out", progress=False)
    out = tmp_path / "out"
    with open(out / "study.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert len(table) == len(_rows()) and table[4]["shadow_delta_e2000"] == ""  # a cloud row
    assert json.loads((out / "study.json").read_text())["summary"] == rep["summary"]
    assert (out / "study.md").read_text().startswith("# Accuracy–time study")
    png = (out / "pareto.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert not list(out.glob("*.tmp"))
    # a row without timing quartiles (a path-traced one) has no such keys
    assert "ms_p25" not in rep["rows"][0] and rep["rows"][0]["config"] == "fast"


def test_configurations_vary_one_option_each():

    scene = load_scene(ROOT / "scenes" / "courtyard")
    full, quick = configurations(scene), configurations(scene, quick=True)
    assert {c.name for c in quick} < {c.name for c in full}
    assert len({c.name for c in full}) == len(full)
    known = {f.name for f in dataclasses.fields(AugmentOptions)}
    for c in full:
        assert c.realtime == (c.spp is None)
        assert set(c.options) <= known
        # one change from the default, except the paper's basic rendering, which also turns
        # off the default's self-occlusion (beyond the paper), and the antialiasing rows that
        # combine supersampling with the sun's disc
        if c.name == "basic":
            assert c.options == {"ambient": "constant", "self_occlusion": False}
        elif c.name.endswith("-soft8"):
            assert set(c.options) == {"supersample", "sun_samples"}, c.name
        else:
            assert len(c.options) <= 1, c.name
    assert {"default", "no-self-occlusion", "ss2", "pt512"} <= {c.name for c in full}


@pytest.mark.mitsuba
@pytest.mark.gl
def test_coarser_env_maps_keep_the_radiometry(offline_quick_parking):

    m = load_envmaps(offline_quick_parking)
    h = m.downsampled(2)
    H, W = m.surface_id.shape
    assert h.rho.shape == (H // 2, W // 2, 3) and h.surface_id.shape == (H // 2, W // 2)
    # box means: every radiometric map keeps its mean; geometry comes from one texel per block
    for name in ("rho", "L_sky", "c_shape", "s", "b"):
        np.testing.assert_allclose(getattr(h, name).mean(), getattr(m, name).mean(), rtol=1e-12)
    np.testing.assert_array_equal(h.surface_id, m.surface_id[1::2, 1::2])
    np.testing.assert_array_equal(h.normal, m.normal[1::2, 1::2])
    assert m.downsampled(1) is m
    with pytest.raises(ValueError, match=f"{H}×{W}"):
        m.downsampled(7)


@pytest.mark.mitsuba
@pytest.mark.gl
def test_ambient_models_and_shared_parts(offline_quick_parking):

    off = offline_quick_parking
    scene = load_scene(ROOT / "scenes" / "parking")
    rho = read_exr(off / "camera_albedo.exr").astype(np.float64)
    c = read_exr(off / "camera_sky_weight.exr").astype(np.float64)
    frame = rho / np.pi * c * np.array([0.3, 0.35, 0.4])  # overcast: a frame with Pa alone
    when = "2026-10-15T13:00:00"
    n = np.random.default_rng(0).normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    with Augmenter(scene, off) as base:
        a0 = base.frame(frame, when)
        const = base.variant(ambient="constant")
        dist = base.variant(ambient="distant", lookup="pixel")
        coarse = base.variant(M=64)
        try:
            a = const.frame(frame, when)
            # the basic rendering's ambient: E(n) = Pa for every probe and normal
            E = sh9_irradiance(a.lighting.coeffs[7], n)
            np.testing.assert_allclose(
                E, np.broadcast_to(a.result.estimate.Pa, E.shape), rtol=1e-12
            )
            d = dist.frame(frame, when).lighting.coeffs
            # distant IBL: every probe holds the one probe at the capture point
            np.testing.assert_array_equal(d, np.broadcast_to(d[0], d.shape))
            assert not np.allclose(d[0], a0.lighting.coeffs[0])
            # variants share what the change leaves alone, and rebuild the rest
            assert dist.estimator is base.estimator and dist.layout is base.layout
            assert dist.renderer is not base.renderer and dist.context is base.context
            assert coarse.layout is not base.layout and coarse.layout.directions.shape == (64, 3)
            assert coarse.relighter is base.relighter
            with pytest.raises(TypeError, match="unknown options"):
                base.variant(spp=3)
            with pytest.raises(ValueError, match="ambient"):
                base.variant(ambient="sh")
        finally:
            for v in (const, dist, coarse):
                v.close()


def test_augment_options_normalise_and_check_themselves():

    o = AugmentOptions(occlusion=True, self_occlusion=False, M=64.0, probe_spacing=[1, 2, 3])
    assert o.occlusion == "radiance" and o.self_occlusion is None
    assert o.M == 64 and isinstance(o.M, int) and o.probe_spacing == (1.0, 2.0, 3.0)
    with pytest.raises(ValueError, match="ambient"):
        AugmentOptions(ambient="sh")
    with pytest.raises(ValueError, match="occlusion"):
        AugmentOptions(occlusion="some")
    with pytest.raises(TypeError, match="unknown options"):
        o.replace(spp=3)
    assert AugmentOptions.from_mapping({"supersample": 2}) == AugmentOptions(supersample=2)
    assert AugmentOptions.from_mapping(None) == AugmentOptions()
