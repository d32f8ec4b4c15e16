"""Per-frame estimate: reading frames (EXR, 8-bit sRGB), ``FrameEstimator`` on frames made from
our own model (exact recovery), the per-sun basis cache, night, and ``ibl-dr estimate``."""

import dataclasses
import json
import re
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import colour
import imageio.v3 as iio
import numpy as np
import pandas as pd
import pytest

from ibl_dr.cli.main import main
from ibl_dr.core.exr import write_exr
from ibl_dr.evaluate.frames import SkyState, add_sensor_noise, render_frame, true_lighting
from ibl_dr.evaluate.skies import sky_state
from ibl_dr.evaluate.states import CIE_OVERCAST
from ibl_dr.offline.folder import OFFLINE_FILES, check_offline_dir
from ibl_dr.offline.transport import footprint_distance_range, texel_of_points
from ibl_dr.perframe.estimator import FrameEstimator
from ibl_dr.perframe.frame_io import Frame, read_frame
from ibl_dr.perframe.samples import FootprintGroups
from ibl_dr.scene.spec import load_scene

ROOT = Path(__file__).resolve().parents[1]
PARKING = ROOT / "scenes" / "parking"
PA = np.array([0.31, 0.42, 0.55])
PD = np.array([1.52, 1.41, 1.23])


# --------------------------------------------------------------------------- read_frame


def _png(path: Path, a: np.ndarray, *, bit_depth: int, colour_type: int) -> None:
    """A minimal PNG encoder (Pillow cannot write 16-bit RGB)."""
    h, w = a.shape[:2]
    dt = ">u2" if bit_depth == 16 else "u1"
    raw = b"".join(b"\x00" + a[i].astype(dt).tobytes() for i in range(h))

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    ihdr = struct.pack(">IIBBBBB", w, h, bit_depth, colour_type, 0, 0, 0)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(raw))
        + chunk(b"IEND", b"")
    )


def test_read_frame_exr_roundtrip_and_policy(tmp_path):
    I = np.random.default_rng(0).uniform(0, 50, (6, 8, 3)).astype(np.float32)
    write_exr(tmp_path / "f.exr", I)
    f = read_frame(tmp_path / "f.exr", expect_hw=(6, 8))
    assert f.source == "exr" and f.path == tmp_path / "f.exr" and f.I.dtype == np.float64
    np.testing.assert_array_equal(f.I, I)
    assert f.saturated.shape == (6, 8) and not f.saturated.any()
    write_exr(tmp_path / "a.EXR", np.concatenate([I, np.ones((6, 8, 1), np.float32)], -1))
    np.testing.assert_array_equal(read_frame(tmp_path / "a.EXR").I, I)  # alpha dropped
    I[2, 3, 1] = -0.5
    write_exr(tmp_path / "neg.exr", I)
    with pytest.raises(ValueError, match=r"neg\.exr.*negative"):
        read_frame(tmp_path / "neg.exr")
    write_exr(tmp_path / "grey.exr", I[..., 0] ** 2)
    with pytest.raises(ValueError, match=r"grey\.exr: grey image"):
        read_frame(tmp_path / "grey.exr")


def test_read_frame_srgb8_decodes_with_colour_and_flags_code_255(tmp_path):
    v = np.random.default_rng(1).integers(0, 255, (5, 7, 3)).astype(np.uint8)  # 0 … 254
    v[0, 0] = 255
    v[1, 2, 1] = 255
    v[4, 6, 2] = 255
    v[3, 3] = 0
    iio.imwrite(tmp_path / "f.png", v)
    f = read_frame(tmp_path / "f.png", expect_hw=(5, 7))
    assert f.source == "srgb8"
    np.testing.assert_array_equal(f.I, colour.cctf_decoding(v / 255.0, function="sRGB"))
    want = np.zeros((5, 7), bool)
    want[0, 0] = want[1, 2] = want[4, 6] = True
    np.testing.assert_array_equal(f.saturated, want)
    assert f.I[0, 0, 0] == 1.0 and np.all(f.I[3, 3] == 0)
    rgba = np.concatenate([v, np.full((5, 7, 1), 7, np.uint8)], -1)
    iio.imwrite(tmp_path / "a.png", rgba)
    np.testing.assert_array_equal(read_frame(tmp_path / "a.png").I, f.I)  # alpha dropped
    iio.imwrite(tmp_path / "f.jpg", v, quality=95)
    j = read_frame(tmp_path / "f.jpg")
    code = iio.imread(tmp_path / "f.jpg")
    np.testing.assert_array_equal(j.saturated, (code == 255).any(-1))
    np.testing.assert_allclose(j.I, colour.cctf_decoding(code / 255.0, function="sRGB"))


def test_read_frame_errors_name_the_file(tmp_path):
    iio.imwrite(tmp_path / "grey.png", np.zeros((4, 6), np.uint8))
    with pytest.raises(ValueError, match=r"grey\.png: grey image \(shape \(4, 6\)\)"):
        read_frame(tmp_path / "grey.png")
    iio.imwrite(tmp_path / "small.png", np.zeros((4, 6, 3), np.uint8))
    with pytest.raises(ValueError, match=r"small\.png: frame is 6×4 px.*expected 640×480"):
        read_frame(tmp_path / "small.png", expect_hw=(480, 640))
    (tmp_path / "bad.png").write_bytes(b"not a png at all" * 8)
    with pytest.raises(ValueError, match=r"bad\.png: not a readable PNG"):
        read_frame(tmp_path / "bad.png")
    (tmp_path / "bad.exr").write_bytes(b"\x00" * 64)
    with pytest.raises(ValueError, match=r"bad\.exr"):
        read_frame(tmp_path / "bad.exr")
    (tmp_path / "f.tif").write_bytes(b"II*\x00")
    with pytest.raises(ValueError, match=r"f\.tif: unknown frame format '\.tif'"):
        read_frame(tmp_path / "f.tif")
    with pytest.raises(FileNotFoundError, match=r"nope\.exr: no such file"):
        read_frame(tmp_path / "nope.exr")
    _png(tmp_path / "deep.png", np.full((3, 4, 3), 60000), bit_depth=16, colour_type=2)
    with pytest.raises(ValueError, match=r"deep\.png: 16-bit PNG is not supported"):
        read_frame(tmp_path / "deep.png")  # Pillow alone would truncate it to 8 bits


def test_check_offline_dir_names_what_is_missing_or_foreign(tmp_path):

    scene = load_scene(PARKING)
    with pytest.raises(FileNotFoundError, match=r"no such folder.*ibl-dr offline .* --out"):
        check_offline_dir(scene, tmp_path / "none")
    for f in OFFLINE_FILES[1:]:
        (tmp_path / f).write_bytes(b"")
    (tmp_path / "offline.json").write_text(json.dumps({"scene": "courtyard"}))
    (tmp_path / "camera_albedo.exr").unlink()
    with pytest.raises(FileNotFoundError, match=r"missing camera_albedo\.exr.*ibl-dr offline"):
        check_offline_dir(scene, tmp_path)
    (tmp_path / "camera_albedo.exr").write_bytes(b"")
    with pytest.raises(ValueError, match=r"scene 'courtyard', not 'parking'"):
        check_offline_dir(scene, tmp_path)
    rep = {"scene": "parking", "profile": "quick", "cache_key": "0" * 20}
    (tmp_path / "offline.json").write_text(json.dumps(rep))
    with pytest.raises(ValueError, match="stale"):
        check_offline_dir(scene, tmp_path)
    assert check_offline_dir(scene, tmp_path, check_cache_key=False).json == rep


def test_cli_estimate_input_errors_exit_2(tmp_path, capsys):
    write_exr(tmp_path / "frame.exr", np.ones((480, 640, 3), np.float32))
    missing = tmp_path / "no_offline"
    rc = main(["estimate", str(PARKING), str(tmp_path / "frame.exr"), "--offline", str(missing)])
    err = capsys.readouterr().err
    assert rc == 2 and str(missing) in err and "ibl-dr offline" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    write_exr(tmp_path / "small.exr", np.ones((48, 64, 3), np.float32))
    rc = main(["estimate", str(PARKING), str(tmp_path / "small.exr"), "--offline", str(missing)])
    err = capsys.readouterr().err
    assert rc == 2 and "small.exr" in err and "640×480" in err and len(err.splitlines()) == 1


# --------------------------------------------------------------------------- FrameEstimator


def _model_frame(fe, B, *, Pa=PA, Pd=PD, c=None, three_term=True):
    """A camera frame ``(H, W, 3)`` that is exactly our model at the candidates — every pixel
    of a footprint group (default sampling) or the candidate pixel — and 0 elsewhere (never
    sampled)."""
    c = B.c_shape if c is None else c
    g = (B.s * np.maximum(B.n_dot_l, 0))[:, None] + (B.b if three_term else 0.0)
    return _paint(fe, B.rho / np.pi * (c * Pa + Pd * g))


def _paint(fe, value):
    """A frame holding ``value[k]`` ``(K, 3)`` on candidate ``k`` (all its footprint's pixels)."""
    I = np.zeros((*fe.hw, 3))
    if fe.groups is None:
        I[fe.rows, fe.cols] = value
    else:
        flat = I.reshape(-1, 3)
        for k, px in enumerate(fe.groups.pixels):
            flat[px[px >= 0]] = value[k]
    return I


@pytest.fixture(scope="module")
def exact(offline_quick_parking, tmp_path_factory):
    """A default ``FrameEstimator`` (what the CLI builds), its basis at the capture time and a
    frame made from the 3-term model there (array and EXR)."""

    fe = FrameEstimator(PARKING, offline_quick_parking)
    when = fe.scene.capture.time
    B, recomputed = fe.basis(fe.sun_at(when).direction)
    assert recomputed
    # the frame is made from this basis, so its columns are exact here: no Monte Carlo noise to
    # correct for (the correction itself: tests/test_estimate.py)
    B = dataclasses.replace(B, c_shape_var=np.zeros_like(B.c_shape), b_var=np.zeros_like(B.b))
    fe.cache.maps = B
    I = _model_frame(fe, B)
    exr = tmp_path_factory.mktemp("frames") / "model_frame.exr"
    write_exr(exr, I.astype(np.float32))
    return fe, B, when, I, exr


@pytest.mark.mitsuba
@pytest.mark.gl
def test_frame_estimator_recovers_model_lighting_exactly(exact):
    fe, B, when, I, _ = exact
    r = fe.estimate(I, when)
    e = r.estimate
    np.testing.assert_allclose(e.Pa, PA, rtol=1e-6)
    np.testing.assert_allclose(e.Pd, PD, rtol=1e-6)
    assert e.model == "3term" and e.sun_visible and e.reason == "ok" and e.n_used == 500
    assert not r.basis_recomputed and r.sky == "shape" and r.n_saturated == 0
    np.testing.assert_array_equal(r.l, B.l)
    assert np.degrees(np.arccos(min(1.0, r.l @ r.sun.direction))) < 1e-9
    assert len(set(zip(r.rows, r.cols, strict=True))) == 500
    # saturated candidates are never drawn, so garbage there changes nothing
    sat = np.zeros(fe.hw, bool)
    sat[B.rows[::3], B.cols[::3]] = True
    J = np.where(sat[..., None], 1e3, I)
    r2 = fe.estimate(Frame.from_array(J, sat), when)
    assert r2.n_saturated == len(B.rows[::3]) and not sat[r2.rows, r2.cols].any()
    np.testing.assert_allclose(r2.estimate.Pa, PA, rtol=1e-6)
    np.testing.assert_allclose(r2.estimate.Pd, PD, rtol=1e-6)
    with pytest.raises(ValueError, match=r"<array>: frame is 64×48 px.*640×480"):
        fe.estimate(np.zeros((48, 64, 3)), when)


@pytest.mark.mitsuba
@pytest.mark.gl
def test_two_term_uniform_sky_and_the_basis_cache(offline_quick_parking):

    fe = FrameEstimator(
        PARKING, offline_quick_parking, model="2term", sky="uniform", n_candidates=600, spp=16
    )
    t0 = pd.Timestamp(fe.scene.capture.time)
    B, _ = fe.basis(fe.sun_at(t0).direction)
    I = _model_frame(fe, B, c=B.c_uniform, three_term=False)
    r = fe.estimate(I, t0)
    np.testing.assert_allclose(r.estimate.Pa, PA, rtol=1e-6)
    np.testing.assert_allclose(r.estimate.Pd, PD, rtol=1e-6)
    assert r.estimate.model == "2term" and r.sky == "uniform" and not r.basis_recomputed
    r1 = fe.estimate(I, (t0 + pd.Timedelta(minutes=1)).isoformat())  # sun moved ~0.2°
    assert not r1.basis_recomputed and fe.cache.misses == 1
    r2 = fe.estimate(I, (t0 + pd.Timedelta(hours=1)).to_pydatetime())
    assert r2.basis_recomputed and fe.cache.misses == 2
    assert np.degrees(np.arccos(r2.l @ B.l)) > 5


@pytest.mark.mitsuba
@pytest.mark.gl
def test_capture_without_its_resolution_takes_the_size_offline_read(
    offline_quick_parking, tmp_path
):
    import shutil

    dst = tmp_path / "parking"
    shutil.copytree(PARKING, dst)
    toml = dst / "scene.toml"
    text = toml.read_text()
    assert "resolution = [512, 256]\n" in text  # [capture]'s: optional, "from the file"
    toml.write_text(text.replace("resolution = [512, 256]\n", "", 1))
    scene = load_scene(dst)
    assert scene.capture.resolution is None
    fe = FrameEstimator(scene, offline_quick_parking, n_candidates=600, check_cache_key=False)
    assert fe._capture_size() == (512, 256)
    r0, c0 = fe.rows, fe.cols
    I = _paint(fe, fe.maps.albedo[r0, c0] / np.pi * fe.maps.c_uniform[r0, c0] * PA)
    np.testing.assert_allclose(fe.estimate(I, "2026-10-15T23:30").estimate.Pa, PA, rtol=1e-6)


@pytest.mark.mitsuba
@pytest.mark.gl
def test_sun_below_the_horizon_solves_pa_only(offline_quick_parking):

    fe = FrameEstimator(PARKING, offline_quick_parking, n_candidates=600)
    r0, c0 = fe.rows, fe.cols
    I = _paint(fe, fe.maps.albedo[r0, c0] / np.pi * fe.maps.c_uniform[r0, c0] * PA)
    r = fe.estimate(I, "2026-10-15T23:30")  # local clock time in Aalborg
    assert r.sun.elevation_deg < -20 and not r.sun.above_horizon
    assert np.all(r.estimate.Pd == 0) and not r.estimate.sun_visible
    np.testing.assert_allclose(r.estimate.Pa, PA, rtol=1e-6)
    assert r.l is None and r.sky == "uniform" and fe.cache.misses == 0
    out = r.to_json()
    assert out["sun"]["direction"] is None and out["time"].startswith("2026-10-15T21:30")


@pytest.mark.mitsuba
@pytest.mark.gl
def test_cli_estimate_json_and_text(exact, capsys):
    fe, _, _, _, exr = exact
    assert main(["estimate", str(PARKING), str(exr), "--offline", str(fe.offline_dir)]) == 0
    text = capsys.readouterr().out
    for line in ("sun: elevation 19.", "Pa  R 0.31", "Pd  R 1.5", "sun_visible True"):
        assert line in text, text
    # the CLI's estimator corrects for its basis's Monte Carlo noise (b_var, c_var), which this
    # frame — made from the noise-free basis — does not have: a bias of order var/b² ≈ 1e-4
    for name, truth in (("Pa", PA), ("Pd", PD)):
        got = re.search(rf"{name}  R (\S+) .* G (\S+) .* B (\S+) ", text).groups()
        np.testing.assert_allclose([float(x) for x in got], truth, rtol=1e-3)
    assert "condition number" in text and "outlier fraction 0.000" in text and "reason: ok" in text
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "ibl_dr.cli.main",
            "estimate",
            "scenes/parking",
            str(exr),
            "--offline",
            str(fe.offline_dir),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)  # strict JSON: json.loads accepts NaN, so check for it too
    assert "NaN" not in r.stdout and "Infinity" not in r.stdout
    for k in ("Pa", "Pd", "Pa_sigma", "Pd_sigma", "sun_visible", "condition_number"):
        assert k in out
    for k in ("outlier_fraction", "model", "reason", "sun", "time", "frame", "scene"):
        assert k in out
    assert out["scene"] == "parking" and out["frame"] == str(exr) and out["model"] == "3term"
    assert set(out["sun"]) >= {"elevation_deg", "azimuth_deg", "direction"}
    assert out["time"] == pd.Timestamp(fe.scene.capture.time).isoformat()
    # the CLI's own basis (same seed), a float32 frame and the noise correction (above)
    np.testing.assert_allclose(out["Pa"], PA, rtol=1e-3)
    np.testing.assert_allclose(out["Pd"], PD, rtol=1e-3)
    assert out["sun_visible"] is True


# --------------------------------------------------------------------------- Mitsuba frames


@pytest.mark.mitsuba
@pytest.mark.gl
def test_footprint_groups_share_one_texel_and_one_surface(exact):

    fe = exact[0]
    g = fe.groups
    W_env, H_env = fe.scene.capture.resolution
    _, far = footprint_distance_range(fe.scene, height=H_env, width=W_env)
    pos = fe.maps.position.reshape(-1, 3)
    sid = fe.maps.surface_id.ravel()
    for k in range(0, len(g.texel), 97):
        px = g.pixels[k][g.pixels[k] >= 0]
        assert len(px) == g.count[k] >= 3
        np.testing.assert_array_equal(texel_of_points(fe.scene, pos[px], far), g.texel[k])
        assert len(set(sid[px])) == 1 and fe.maps.diffuse.ravel()[px].all()
        assert g.rows[k] * fe.hw[1] + g.cols[k] in set(px)
    X = np.random.default_rng(0).random((*fe.hw, 3))
    k = np.arange(0, len(g.texel), 13)
    want = np.array([X.reshape(-1, 3)[p[p >= 0]].mean(axis=0) for p in g.pixels[k]])
    np.testing.assert_allclose(g.mean(X, k), want, rtol=1e-12)


@pytest.mark.mitsuba
@pytest.mark.gl
@pytest.mark.parametrize(
    ("when", "sun_scale", "sky_scale"),
    [("2026-10-15T13:00:00", 1.0, 1.0), ("2026-10-15T11:00:00", 0.4, 1.0)],
)
def test_estimate_on_mitsuba_frames(exact, when, sun_scale, sky_scale):
    """A path-traced frame (Mitsuba ``sunsky``, 16 spp, 1 % sensor noise) of the parking scene:
    Pa and Pd within the 2 % goal plus 3σ of this estimate's own noise (``*_sigma_noise``: the
    full sigmas add the model's error, which a 16-spp frame cannot tell from its noise with
    four surfaces; quick-profile maps; `results/estimate.md` has the full-quality figures)."""

    fe = exact[0]
    sun = fe.sun_at(when)
    st = SkyState(tuple(sun.direction), turbidity=2.5, sun_scale=sun_scale, sky_scale=sky_scale)
    truth = true_lighting(st)
    I = add_sensor_noise(render_frame(fe.scene, st, spp=16), rel_sigma=0.01, seed=3)
    e = fe.estimate(I, when).estimate
    assert e.sun_visible and e.model == "3term"
    assert np.all(np.abs(e.Pa - truth["Pa"]) <= 0.02 * truth["Pa"] + 3 * e.Pa_sigma_noise)
    assert np.all(np.abs(e.Pd - truth["Pd"]) <= 0.02 * truth["Pd"] + 3 * e.Pd_sigma_noise)
    assert np.all(e.Pa_sigma_noise < 0.06 * truth["Pa"])
    assert np.all(e.Pd_sigma_noise < 0.04 * truth["Pd"])
    assert np.all(e.Pa_sigma >= e.Pa_sigma_noise) and np.all(e.Pd_sigma >= e.Pd_sigma_noise)


@pytest.mark.mitsuba
@pytest.mark.gl
def test_overcast_mitsuba_frame_reports_no_sun(exact):

    fe = exact[0]
    when = "2026-10-15T13:00:00"
    st = SkyState(tuple(fe.sun_at(when).direction), turbidity=2.5, sun_scale=0.0, sky_scale=0.6)
    truth = true_lighting(st)
    I = add_sensor_noise(render_frame(fe.scene, st, spp=16), rel_sigma=0.01, seed=4)
    e = fe.estimate(I, when).estimate
    assert not e.sun_visible
    assert np.all(e.Pd >= 0) and np.all(e.Pd <= 0.02 * truth["Pa"] + 3 * e.Pd_sigma)
    assert np.all(np.abs(e.Pa - truth["Pa"]) <= 0.02 * truth["Pa"] + 3 * e.Pa_sigma)


def test_footprint_mean_compiled_equals_numpy():
    """FootprintGroups.mean: the compiled path (RGB float64 frames) equals the numpy path."""

    rng = np.random.default_rng(3)
    H, W, G, k = 48, 64, 40, 12
    count = rng.integers(3, k + 1, G)
    pixels = np.full((G, k), -1)
    for g in range(G):
        pixels[g, : count[g]] = rng.choice(H * W, count[g], replace=False)
    fg = FootprintGroups(
        texel=np.arange(G), pixels=pixels, count=count, rows=np.zeros(G, int), cols=np.zeros(G, int)
    )
    X = rng.random((H, W, 3))
    want = np.stack([X.reshape(-1, 3)[pixels[g, : count[g]]].mean(axis=0) for g in range(G)])
    np.testing.assert_allclose(fg.mean(X), want, rtol=1e-14)
    sel = rng.choice(G, 9, replace=False)
    np.testing.assert_allclose(fg.mean(X, sel), want[sel], rtol=1e-14)
    np.testing.assert_allclose(fg.mean(X.astype(np.float32), sel), want[sel], rtol=1e-6)


# --------------------------------------------------------------------------- other skies


@pytest.mark.mitsuba
@pytest.mark.gl
def test_overcast_frame_of_another_sky_shape_selects_the_overcast_sky(exact):
    """A CIE standard overcast frame (no sun, a shape the sunsky capture never showed): the
    captured sky's shape would read a phantom sun and Pa 30 % low (results/estimate.md); the
    estimate finds the overcast sky fitting better, says so, and gets Pa within the 3 % goal
    plus 2σ; sun not visible."""

    fe = exact[0]
    when = "2026-10-15T13:00:00"
    st = sky_state(fe.scene, fe.sun_at(when).direction, sun_scale=0.0, sky_scale=0.6,
                   sky=CIE_OVERCAST)  # fmt: skip
    truth = true_lighting(st)
    I = add_sensor_noise(render_frame(fe.scene, st, spp=16), rel_sigma=0.01, seed=5)
    r = fe.estimate(I, when)
    e = r.estimate
    assert not e.sun_visible and r.sky_source["selected"] == "overcast (CIE 1)"
    assert "CIE overcast" in e.reason
    assert np.all(np.abs(e.Pa - truth["Pa"]) <= 0.03 * truth["Pa"] + 2 * e.Pa_sigma)
    assert np.all(e.Pa_sigma < 0.05 * truth["Pa"])


@pytest.mark.mitsuba
@pytest.mark.gl
def test_sigmas_cover_the_error_under_skies_the_capture_never_saw(exact):
    """The parking scene (captured under Hosek–Wilkie's sky) framed under CIE standard skies
    with a sun (type 12, clear; type 7, partly cloudy with a bright circumsolar sky; the sun a
    disc of the sunsky sun's irradiance) at two times: the captured sky's shape is wrong for
    these frames. Over the 4 frames × 3 draws × 6 channels the truth lies within 2σ in at least
    75 % (the goal is 90 %; with ~24 frame-channels of shared errors, 75 % is its binomial 5 %
    lower bound), where the noise part of the sigma alone holds under half."""

    fe = exact[0]
    inside, inside_noise = [], []
    for when in ("2026-10-15T13:00:00", "2026-10-15T11:00:00"):
        sun = fe.sun_at(when)
        Pd = true_lighting(SkyState(tuple(sun.direction), turbidity=2.5))["Pd"]
        for sky_type in (12, 7):
            cie = {"sky": "cie", "type": sky_type, "Pa": [0.5, 0.7, 1.0],
                   "sun_irradiance": Pd.tolist(), "match_Pa": True}  # fmt: skip
            st = sky_state(fe.scene, sun.direction, sky=cie)
            truth = true_lighting(st)
            I = add_sensor_noise(render_frame(fe.scene, st, spp=16), rel_sigma=0.01, seed=6)
            t = np.concatenate([truth["Pa"], truth["Pd"]])
            for _ in range(3):
                e = fe.estimate(I, sun).estimate
                err = np.abs(np.concatenate([e.Pa, e.Pd]) - t)
                inside.append(err <= 2 * np.concatenate([e.Pa_sigma, e.Pd_sigma]))
                inside_noise.append(err <= 2 * np.concatenate([e.Pa_sigma_noise, e.Pd_sigma_noise]))
    assert np.mean(inside) >= 0.75 and np.mean(inside_noise) < 0.5, (
        np.mean(inside),
        np.mean(inside_noise),
    )
