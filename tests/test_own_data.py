"""docs/OWN_DATA.md end to end on a place made from files only, not an embedded scene: a model
built with trimesh (a ground, a hall and a wall in one GLB, three parts), its capture
path-traced by Mitsuba under a real sky (Poly Haven's park, ``scenes/plaza/sky/park.exr``, as the
plaza's truth: the clipped sun a disc of documented irradiance) stored as a Radiance ``.hdr``
whose column u = 0 looks at a known azimuth; then ``ibl-dr init``, a camera added as a user
would, ``offline`` (the quick profile), ``estimate`` of a path-traced camera frame and the
augmented render. The truth (albedo, heading, ``Pa``, ``Pd``) is known by construction."""

import json
import tomllib
from pathlib import Path

import colour
import numpy as np
import pytest
import trimesh

from ibl_dr.augment.augmenter import Augmenter
from ibl_dr.cli.main import main
from ibl_dr.cli.offline import run_offline
from ibl_dr.core.exr import read_exr
from ibl_dr.core.hdr import write_rgbe
from ibl_dr.evaluate.frames import add_sensor_noise, render_frame
from ibl_dr.evaluate.skies import sky_state
from ibl_dr.mitsuba import build as MS
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.offline import transport as O
from ibl_dr.perframe.estimator import FrameEstimator
from ibl_dr.scene.spec import load_scene
from ibl_dr.scene.sun import sun_position

pytestmark = [pytest.mark.mitsuba, pytest.mark.gl]

ROOT = Path(__file__).resolve().parents[1]
PLAZA = tomllib.loads((ROOT / "scenes" / "plaza" / "scene.toml").read_text())
ALBEDO = {"ground": 0.35, "hall": 0.55, "wall": 0.45}
W, H = 512, 256  # at 256 × 128 a 10° sun's disc irradiance reads 13 % high
#: The azimuth the stored capture's column u = 0 looks at: a whole number of columns, so the
#: stored file is the world-frame render with its columns rolled (no resampling involved).
K_COLUMNS = 74
HEADING_DEG = 360.0 * K_COLUMNS / W
CAMERA = """
[camera]
resolution = [160, 120]
vfov_deg = 55.0
look_at = { eye_m = [-5.0, 1.7, 6.0], target_m = [0.5, 0.5, -0.5] }
"""


def _model(path: Path) -> None:
    sc = trimesh.Scene()
    ground = trimesh.creation.box((40.0, 0.2, 40.0))
    ground.apply_translation((0, -0.1, 0))
    hall = trimesh.creation.box((8.0, 10.0, 20.0))
    hall.apply_translation((12.0, 5.0, -2.0))
    wall = trimesh.creation.box((0.3, 1.2, 4.0))
    wall.apply_translation((-4.0, 0.6, -4.0))
    for name, m in (("ground", ground), ("hall", hall), ("wall", wall)):
        sc.add_geometry(m, node_name=name, geom_name=name)
    sc.export(str(path))


def _truth_toml(model: Path, with_camera: bool) -> str:
    """The scene that makes the test data: the model's parts with their true albedo, the
    plaza's real sky (its site, time and ``[capture.truth]``, the sky file by absolute path)."""
    truth = dict(PLAZA["capture"]["truth"], file=str(ROOT / "scenes/plaza/sky/park.exr"))
    t = 'format = 1\nname = "maker"\n[site]\nlatitude_deg = 57.048\nlongitude_deg = 9.921\n'
    t += 'timezone = "Europe/Copenhagen"\n[capture]\nfile = "capture.exr"\n'
    t += f'position_m = [0.0, 1.5, 0.0]\ntime = "{PLAZA["capture"]["time"]}"\n'
    t += f"resolution = [{W}, {H}]\n[capture.truth]\n"
    t += "".join(f"{k} = {json.dumps(v)}\n" for k, v in truth.items())
    for name, rho in ALBEDO.items():
        t += f'[[surfaces]]\nname = "{name}"\nmesh = "{model.parent / (name + ".glb")}"\n'
        t += f"albedo_truth = {{ value = {rho} }}\n"
    t += CAMERA if with_camera else ""
    return t + "[probes]\nmin_m = [-1, 0.05, -1]\nmax_m = [1, 1.05, 1]\nspacing_m = 0.5\n"


def _make_files(d: Path) -> tuple[Path, Path]:
    """The user's files: ``site.glb`` and ``capture.hdr``; and the maker scene (with camera)."""
    d.mkdir()
    _model(d / "site.glb")
    sc = trimesh.load(str(d / "site.glb"), force="scene")
    for name in ALBEDO:  # the maker scene reads the parts one by one
        sc.geometry[name].export(str(d / f"{name}.glb"))
    maker = d / "maker"
    maker.mkdir()
    (maker / "scene.toml").write_text(_truth_toml(d / "site.glb", with_camera=True))
    scene = load_scene(maker, require_capture=False)
    l = sun_position(scene.site, scene.capture.time).direction
    st = sky_state(scene, l)
    sensor = R.equirect_sensor_dict(scene.capture.position_m, H, W, spp=256)
    ms = MS.build(scene, emitter=st.emitter(), sensors={"capture": sensor},
                  integrator={"type": "path", "max_depth": 8})  # fmt: skip
    world = R.render(ms, spp=256, seed=1)
    write_rgbe(d / "capture.hdr", np.roll(world, -K_COLUMNS, axis=1))
    return d, maker


def glb_against_envmap(scene_dir: Path, maps: Path, n: int = 20000) -> dict:
    """Reload ``model_albedo.glb`` with trimesh, sample each surface at ``n`` random points,
    read its base-colour texture there (sRGB decoded) and compare with the albedo env map at the
    texel through which the capture point sees the point (points it does not see are skipped):
    ``{surface: (relative error of the mean, mean |relative error| per point)}``."""
    scene = load_scene(scene_dir)
    rho = read_exr(maps / "albedo_inverse_gi.exr", negative="keep").astype(np.float64)
    _, far = O.footprint_distance_range(scene, height=rho.shape[0], width=rho.shape[1])
    flat = rho.reshape(-1, 3)
    out = {}
    for name, m in trimesh.load(str(maps / "model_albedo.glb")).geometry.items():
        pts, fi = trimesh.sample.sample_surface(m, n, seed=1)
        bary = trimesh.triangles.points_to_barycentric(m.triangles[fi], pts)
        uv = np.einsum("nk,nkj->nj", bary, m.visual.uv[m.faces[fi]])
        img = np.asarray(m.visual.material.baseColorTexture.convert("RGB")) / 255.0
        S = img.shape[0]
        i = np.clip(((1 - uv[:, 1]) * S).astype(int), 0, S - 1)
        j = np.clip((uv[:, 0] * S).astype(int), 0, S - 1)
        tex = colour.cctf_decoding(img[i, j], function="sRGB")
        t = O.texel_of_points(scene, pts, far)
        ok = t >= 0
        ok[ok] = flat[t[ok]].min(axis=1) > 0  # seen, with an albedo (not NaN, not 0)
        env = flat[t[ok]]
        rel_mean = float(np.abs(tex[ok].mean(0) / env.mean(0) - 1).max())
        out[name] = (rel_mean, float(np.mean(np.abs(tex[ok] / env - 1))))
    return out


def test_albedo_textures_round_trip_through_gltf(offline_quick_parking):
    """The parking's textured surfaces (tarmac, brick, …) in the written ``.glb``: each
    surface's texture, read back at 20 000 points the capture saw, has the equirect albedo's mean
    to 1 % (sRGB encoding, UV orientation, the surface each texture belongs to); point by point
    they differ by the resampling between the 256² texture (quick profile) and the env map's
    texels, which a flipped or misplaced texture would raise to tens of per cent."""
    errors = glb_against_envmap(ROOT / "scenes/parking", offline_quick_parking)
    for name, (rel_mean, per_point) in errors.items():
        assert rel_mean < 0.01 and per_point < 0.05, (name, rel_mean, per_point)


def test_own_place_from_files_to_albedo_estimate_and_render(tmp_path, capsys):
    files, maker = _make_files(tmp_path / "files")
    scene_dir = tmp_path / "myplace"
    rc = main(["init", str(scene_dir), "--capture", str(files / "capture.hdr"),
               "--model", str(files / "site.glb"), "--site", "57.048,9.921",
               "--time", "2026-03-20T17:09:00", "--timezone", "Europe/Copenhagen",
               "--position", "0,1.5,0", "--object", str(ROOT / "scenes/plaza/models/bunny.glb"),
               "--json"])  # fmt: skip
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert any("[camera]" in n for n in out["to_decide"])
    spec = tomllib.loads((scene_dir / "scene.toml").read_text())
    assert spec["capture"]["north_deg"] == "sun" and spec["capture"]["resolution"] == [W, H]
    assert "camera" not in spec
    assert sorted(s["name"] for s in spec["surfaces"]) == ["site_ground", "site_hall", "site_wall"]

    # the albedo step needs only the capture and the model
    rep = run_offline(scene_dir, tmp_path / "maps_nocam", profile="quick", progress=False)
    assert not (tmp_path / "maps_nocam" / "camera_albedo.exr").exists()
    cap = rep["capture"]
    assert cap["north_source"] == "sun" and cap["source"] == "RGBE"
    assert abs((cap["north_deg"] - HEADING_DEG + 180) % 360 - 180) < 0.5
    assert rep["albedo"]["textures"]["site_hall"]["uv_source"] == "xatlas"  # boxes have no UVs
    for name, (rel_mean, _) in glb_against_envmap(scene_dir, tmp_path / "maps_nocam").items():
        assert rel_mean < 0.01, (name, rel_mean)
    means = rep["albedo"]["inverse_gi"]["surface_mean"]
    for name, rho in ALBEDO.items():
        got = np.asarray(means[f"site_{name}"])
        assert np.all(np.abs(got / rho - 1) < 0.05), (name, got)

    # the camera the user then adds; the maps again (the scene changed), a path-traced frame
    # of the true world, its Pa, Pd and the augmented frame
    with open(scene_dir / "scene.toml", "a") as f:
        f.write(CAMERA)
    maps = tmp_path / "maps"
    run_offline(scene_dir, maps, profile="quick", progress=False)
    truth_scene = load_scene(maker, require_capture=False)
    when = truth_scene.capture.time
    st = sky_state(truth_scene, sun_position(truth_scene.site, when).direction)
    frame = add_sensor_noise(render_frame(truth_scene, st, spp=64), rel_sigma=0.01, seed=7)
    e = FrameEstimator(scene_dir, maps, spp=256).estimate(frame, when).estimate
    true = st.lighting()
    for k in ("Pa", "Pd"):  # within 3 of their sigmas, which include the sky-shape term
        err = np.abs(getattr(e, k) - true[k])
        assert np.all(err < 3 * getattr(e, k + "_sigma")), (k, getattr(e, k), true[k])
    a = Augmenter(load_scene(scene_dir), maps).frame(frame, when)
    assert a.hdr.shape == frame.shape and np.isfinite(a.hdr).all()
    changed = np.abs(a.hdr - frame).max(-1) > 1e-3 * frame.max()
    assert 0.002 < changed.mean() < 0.5  # the bunny (and its shadow) is in the frame
