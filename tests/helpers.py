"""Shared test scenes: an open plane (a 4 km quad, so nearly infinite) seen from 1.5 m."""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ibl_dr.core.exr import write_exr
from ibl_dr.mitsuba import build as MS
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.offline import transport as O
from ibl_dr.offline.sky import sunsky_sky_map
from ibl_dr.scene.spec import load_scene
from ibl_dr.scene.sun import sun_position

OPEN_GROUND = """\
name = "open"
[site]
latitude_deg = 57.05
longitude_deg = 9.92
timezone = "Europe/Copenhagen"
[capture]
file = "cap.exr"
position_m = [0.0, 1.5, 0.0]
time = "2026-06-21T14:00:00"
[camera]
resolution = [32, 24]
vfov_deg = 60.0
look_at = { eye_m = [2.0, 1.6, 2.0], target_m = [0.0, 0.3, 0.0] }
[[surfaces]]
name = "ground"
primitive = { type = "quad", center_m = [0.0, 0.0, 0.0], size_m = [4000.0, 4000.0] }
albedo_truth = { value = [0.3, 0.3, 0.3] }
[probes]
min_m = [-1.0, 0.1, -1.0]
max_m = [1.0, 1.1, 1.0]
spacing_m = 0.5
"""


def open_ground(tmp_path: Path, extra: str = "", shape=(32, 64)):
    """The open-ground scene (plus the TOML tables ``extra``) with a constant capture of
    ``shape``, written to ``tmp_path`` and loaded."""
    write_exr(tmp_path / "cap.exr", np.ones((*shape, 3), np.float32))
    (tmp_path / "scene.toml").write_text(OPEN_GROUND + extra)
    return load_scene(tmp_path)


YARD = """
[[surfaces]]
name = "wall"
primitive = { type = "box", center_m = [0.0, 2.0, -3.0], size_m = [8.0, 4.0, 1.0] }
albedo_truth = { value = [0.6, 0.4, 0.3] }
[[surfaces]]
name = "shed"   # behind the wall: the capture never sees it
primitive = { type = "box", center_m = [0.0, 1.0, -6.0], size_m = [2.0, 2.0, 2.0] }
albedo_truth = { value = [0.5, 0.5, 0.5] }
albedo_prior = [0.25, 0.25, 0.25]
[[surfaces]]
name = "tar"   # a zero-albedo patch
primitive = { type = "quad", center_m = [1.5, 0.01, 1.5], size_m = [1.0, 1.0] }
albedo_truth = { value = [0.0, 0.0, 0.0] }
"""


@dataclass(frozen=True)
class Yard:
    """The yard scene (ground 0.3, a wall, a shed behind it, a black patch) and its capture
    ``L`` ``(64, 128, 3)`` float64 path-traced under ``sunsky``; ``g`` its env-map g-buffer;
    the true lighting split as the pipeline splits it: ``L_sky`` the sky (sun off) float32 and
    ``sun = (l, Pd)`` a directional light of the sun's true irradiance."""

    scene: object
    L: np.ndarray
    g: object
    L_sky: np.ndarray
    sun: tuple


def yard_capture(tmp_path: Path, *, spp: int, passes: int = 1) -> Yard:

    scene = open_ground(tmp_path, YARD, shape=(64, 128))
    H, W = 64, 128
    l = sun_position(scene.site, scene.capture.time).direction
    ms = MS.build(
        scene,
        emitter=MS.sunsky_dict(l),
        sensors={"c": R.equirect_sensor_dict(scene.capture.position_m, H, W)},
        integrator={"type": "path", "max_depth": 8},
    )
    L = R.render(ms, spp=spp, passes=passes).astype(np.float64)
    g = O.envmap_gbuffer(scene, height=H, width=W)
    sun_only = R.mi().load_dict({"type": "scene", "e": MS.sunsky_dict(l, sky_scale=0.0)})
    Pd, _ = R.emitter_irradiance(
        sun_only, np.zeros((1, 3)), l[None], n_samples=1 << 16, test_visibility=False
    )
    L_sky = sunsky_sky_map(l, H, W, turbidity=3.0).astype(np.float32)
    return Yard(scene, L, g, L_sky, (l, Pd[0]))
