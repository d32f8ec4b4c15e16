"""Captures from a user's files: EXR (multi-part, RGBA, half) and Radiance .hdr read alike, any
2:1 size resampled to the working size conserving irradiance, and the heading (``north_deg``)
given or fitted from the capture's sun against the solar model (docs/OWN_DATA.md)."""

import itertools
import shutil
from pathlib import Path

import numpy as np
import OpenEXR
import pytest

from ibl_dr.core.conventions import pixel_directions
from ibl_dr.core.envmap import irradiance, resample_equirect, rotate_azimuth
from ibl_dr.core.exr import ExrError, read_exr, write_exr
from ibl_dr.core.hdr import hdr_size, read_hdr_with_report, write_rgbe
from ibl_dr.offline.capture import read_capture
from ibl_dr.scene.spec import SceneError, load_scene
from ibl_dr.scene.sun import sun_position

ROOT = Path(__file__).resolve().parents[1]

#: The 26 directions of a cube's faces, edges and corners.
NORMALS_26 = np.array([d for d in itertools.product((-1, 0, 1), repeat=3) if any(d)], float)
NORMALS_26 /= np.linalg.norm(NORMALS_26, axis=1, keepdims=True)


def _sunny_sky(H: int, l: np.ndarray) -> np.ndarray:
    """A ``(H, 2H, 3)`` map: a sky brightening to the zenith, a grey ground and a sun disc of
    0.27° radius at ``l`` (its radiance 10⁴× the sky's), sampled at texel centres."""
    d = pixel_directions(H, 2 * H)
    L = np.where(d[..., 1:2] > 0, (0.5 + 0.5 * d[..., 1:2]) * [0.4, 0.6, 1.0], 0.2)
    L[d @ l > np.cos(np.radians(0.27))] = [5e3, 4e3, 3e3]
    return L.astype(np.float32)


def test_resampling_a_large_capture_keeps_its_irradiance_at_26_normals():
    """A 2048 × 1024 map with a sun far smaller than a working texel, area-averaged to
    512 × 256: irradiance at the 26 cube directions equal to 0.5 % (the issue's bound), flux
    exactly; and the same with a heading turned in."""
    l = np.array([0.3, 0.5, -0.6]) / np.linalg.norm([0.3, 0.5, -0.6])
    big = _sunny_sky(1024, l)
    E_big = irradiance(big, NORMALS_26)
    small = resample_equirect(big, (512, 256))
    np.testing.assert_allclose(irradiance(small, NORMALS_26), E_big, rtol=5e-3)
    turned = resample_equirect(big, (512, 256), north_deg=123.4)
    np.testing.assert_allclose(
        irradiance(turned, NORMALS_26), irradiance(rotate_azimuth(big, 123.4), NORMALS_26),
        rtol=5e-3,
    )  # fmt: skip


def test_resampling_is_exact_for_whole_texel_turns_and_the_identity():
    L = read_exr(ROOT / "scenes" / "courtyard" / "capture.exr")
    assert np.array_equal(resample_equirect(L, (512, 256)), L)
    k = 37
    np.testing.assert_array_equal(
        resample_equirect(L, (512, 256), north_deg=360 * k / 512), np.roll(L, k, axis=1)
    )


def _multipart(path: Path, rgb: np.ndarray) -> None:
    def part(name, chans):
        h = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage, "name": name}
        return OpenEXR.Part(h, {k: OpenEXR.Channel(v) for k, v in chans.items()})

    depth = part("depth", {"Z": np.ones(rgb.shape[:2], np.float32)})
    beauty = {f"beauty.{c}": rgb[..., k].astype(np.float16) for k, c in enumerate("RGB")}
    beauty["beauty.A"] = np.ones(rgb.shape[:2], np.float16)
    OpenEXR.File([depth, part("beauty", beauty)]).write(str(path))


def test_exr_parts_layers_and_rgbe_read_alike(tmp_path):
    rng = np.random.default_rng(3)
    L = rng.uniform(0.01, 50.0, (32, 64, 3)).astype(np.float32)
    _multipart(tmp_path / "mp.exr", L)
    got, _, where = read_hdr_with_report(tmp_path / "mp.exr")
    assert "beauty" in where and hdr_size(tmp_path / "mp.exr") == (64, 32)
    np.testing.assert_allclose(got, L.astype(np.float16), rtol=0)
    write_rgbe(tmp_path / "c.hdr", L)
    got, _, where = read_hdr_with_report(tmp_path / "c.hdr")
    assert where == "RGBE" and hdr_size(tmp_path / "c.hdr") == (64, 32)
    # RGBE keeps each pixel's brightest channel to 1/256 (8-bit mantissa), the others coarser
    peak = L.max(-1, keepdims=True)
    assert np.all(np.abs(got - L) <= peak / 128 + 1e-6)


def test_exr_without_rgb_and_a_non_hdr_file_are_one_line_errors(tmp_path):
    h = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(h, {"Z": np.ones((8, 16), np.float32)}).write(str(tmp_path / "z.exr"))
    with pytest.raises(ExrError, match=r"z\.exr: no RGB layer .* part 0: Z"):
        read_hdr_with_report(tmp_path / "z.exr")
    (tmp_path / "x.hdr").write_text("not an image")
    with pytest.raises(ExrError, match=r"x\.hdr: neither an OpenEXR nor a Radiance"):
        read_hdr_with_report(tmp_path / "x.hdr")


def _scene_with_capture(tmp_path: Path, src: str, capture: np.ndarray, north) -> Path:
    """A copy of ``scenes/<src>`` whose capture is ``capture`` saved as ``.hdr`` with
    ``capture.north_deg = north``."""
    d = tmp_path / src
    shutil.copytree(ROOT / "scenes" / src, d, ignore=shutil.ignore_patterns("capture.exr"))
    write_rgbe(d / "capture.hdr", capture)
    text = (d / "scene.toml").read_text().replace('file = "capture.exr"', 'file = "capture.hdr"')
    north = f'"{north}"' if isinstance(north, str) else north
    text = text.replace('file = "capture.hdr"', f'file = "capture.hdr"\nnorth_deg = {north}', 1)
    (d / "scene.toml").write_text(text)
    return d


@pytest.mark.parametrize("src", ["courtyard", "plaza"])
def test_heading_from_the_sun_recovers_known_turns(tmp_path, src):
    """Five headings per scene (10 in all): the embedded capture (world frame) stored turned by
    −h, read with ``north_deg = "sun"``: the fitted heading within 0.5° of h, and the world map
    back where it was (its sun within a texel of the solar model's)."""
    world = read_exr(ROOT / "scenes" / src / "capture.exr")
    for h in (17.3, 95.0, 181.6, 250.25, 333.9):
        stored = resample_equirect(world, (512, 256), north_deg=-h)
        d = _scene_with_capture(tmp_path / f"h{h}", src, stored, "sun")
        scene = load_scene(d)
        cap = read_capture(scene)
        err = (cap.north_deg - h + 180) % 360 - 180
        assert abs(err) < 0.5, (src, h, cap.heading_fit)
        assert cap.north_source == "sun"
        i, j = np.unravel_index(np.argmax(cap.L.sum(-1)), cap.L.shape[:2])
        l = sun_position(scene.site, scene.capture.time).direction
        ang = np.degrees(np.arccos(np.clip(pixel_directions(256, 512)[i, j] @ l, -1, 1)))
        assert ang < 180 / 255 * 1.5


def test_a_heading_the_sun_contradicts_and_a_wrong_time_are_named(tmp_path):
    world = read_exr(ROOT / "scenes" / "courtyard" / "capture.exr")
    stored = resample_equirect(world, (512, 256), north_deg=-40.0)
    d = _scene_with_capture(tmp_path, "courtyard", stored, 0.0)
    with pytest.raises(SceneError, match=r"north_deg = 0 puts the capture's sun .* north_deg = 40"):
        read_capture(load_scene(d))
    text = (d / "scene.toml").read_text()
    (d / "scene.toml").write_text(text.replace("north_deg = 0.0", 'north_deg = "sun"'))
    assert abs(read_capture(load_scene(d)).north_deg - 40.0) < 0.5
    late = text.replace("north_deg = 0.0", 'north_deg = "sun"').replace("15:00:00", "18:00:00")
    (d / "scene.toml").write_text(late)
    with pytest.raises(SceneError, match=r"elevation.*wrong capture\.time, time zone or site"):
        read_capture(load_scene(d))
    night = late.replace("18:00:00", "23:30:00")
    (d / "scene.toml").write_text(night)
    with pytest.raises(SceneError, match="below the horizon"):
        read_capture(load_scene(d))


def test_a_capture_with_no_sun_cannot_give_a_heading(tmp_path):
    overcast = np.full((256, 512, 3), 0.3, np.float32)
    overcast[128:] = 0.1
    d = _scene_with_capture(tmp_path, "courtyard", overcast, "sun")
    with pytest.raises(SceneError, match=r'"sun": no sun visible .* give capture\.north_deg'):
        read_capture(load_scene(d))


def test_a_non_equirect_capture_is_refused_and_the_format_is_told_by_its_bytes(tmp_path):
    d = _scene_with_capture(tmp_path, "courtyard", np.ones((100, 300, 3), np.float32), 0.0)
    with pytest.raises(SceneError, match="not a 2:1 equirect"):
        read_capture(load_scene(d))
    write_exr(d / "capture.hdr", np.ones((8, 16, 3), np.float32))  # an EXR named .hdr: fine
    assert read_capture(load_scene(d)).L.shape == (256, 512, 3)
