"""Synthetic frames and the per-sun sample basis."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ibl_dr.evaluate.frames import SkyState, add_sensor_noise, true_lighting
from ibl_dr.offline.albedo import AlbedoEnv
from ibl_dr.offline.sky import SkyShapeSource, sunsky_sky_map
from ibl_dr.offline.transport import camera_gbuffer
from ibl_dr.perframe.samples import CameraMaps, candidate_pixels, sample_basis
from ibl_dr.scene.spec import load_scene
from ibl_dr.scene.sun import direction_from_angles

ROOT = Path(__file__).resolve().parents[1]


def test_sensor_noise_is_multiplicative_and_unclipped():
    I = np.full((200, 300, 3), 2.0)
    n = add_sensor_noise(I, rel_sigma=0.01, seed=1)
    assert abs(np.std(n / I - 1) - 0.01) < 5e-4 and abs(np.mean(n) - 2.0) < 1e-3
    z = add_sensor_noise(np.zeros((50, 50, 3)), read_sigma=0.1, seed=2)
    assert (z < 0).any()  # a linear sensor reports negative readings; nothing is clipped


@pytest.mark.mitsuba
def test_true_lighting_scales_and_overcast():

    st = SkyState(tuple(direction_from_angles(40.0, 200.0)))
    t = true_lighting(st, height=64)
    assert np.all(t["Pa"] > 0) and np.all(t["Pd"] > 0)
    assert np.all(t["Pd"] > 2 * t["Pa"])  # a clear sky: the sun dominates
    half = true_lighting(dataclasses.replace(st, sun_scale=0.5, sky_scale=2.0), height=64)
    np.testing.assert_allclose(half["Pd"], 0.5 * t["Pd"], rtol=0.02)
    np.testing.assert_allclose(half["Pa"], 2.0 * t["Pa"], rtol=1e-6)
    over = true_lighting(dataclasses.replace(st, sun_scale=0.0), height=64)
    assert np.all(over["Pd"] == 0)


@pytest.mark.mitsuba
def test_sample_basis_on_a_small_camera(tmp_path):
    """Candidates are diffuse pixels; s ∈ [0, 1]; on the open ground of the parking scene far
    from the casters the sun is visible and n·l = l_y."""

    l0 = direction_from_angles(25.0, 140.0)
    scene = load_scene(ROOT / "scenes" / "parking")
    cam = dataclasses.replace(
        scene.camera,
        resolution=(64, 48),
        fx=scene.camera.fx / 10,
        fy=scene.camera.fy / 10,
        cx=32.0,
        cy=24.0,
    )
    scene = dataclasses.replace(scene, camera=cam)
    g = camera_gbuffer(scene)
    diffuse = ~g.sky & np.isin(g.surface_id, [0, 1, 4])
    maps = CameraMaps(
        position=g.position.astype(np.float64),
        normal=g.normal.astype(np.float64),
        surface_id=g.surface_id,
        diffuse=diffuse,
        albedo=np.full((48, 64, 3), 0.2),
        c_uniform=np.ones((48, 64, 3)),
        surface_albedo={s.name: [0.2, 0.2, 0.2] for s in scene.surfaces},
        sky=SkyShapeSource(  # a capture of Hosek–Wilkie's own sky (the fit is exact)
            L_measured=sunsky_sky_map(l0, 32, 64, turbidity=2.5),
            l_capture=l0,
            turbidity=2.5,
            scale=np.ones(3),
            log_rms=0.0,
            seen_fraction=1.0,
        ),
        albedo_env=AlbedoEnv(  # albedo 0.2 wherever a point maps
            rho=np.full((8, 16, 3), 0.2),
            far=np.full((8, 16), np.inf),
            surface_id=np.zeros((8, 16), int),
        ),
    )
    rows, cols = candidate_pixels(diffuse, n=300, seed=1)
    assert np.all(diffuse[rows, cols]) and len(set(zip(rows, cols, strict=True))) == len(rows)
    l = direction_from_angles(30.0, 150.0)
    B = sample_basis(scene, maps, rows, cols, l, spp=32)
    assert np.all((B.s >= 0) & (B.s <= 1)) and np.all(np.isfinite(B.b))
    ground = g.surface_id[rows, cols] == 0
    np.testing.assert_allclose(B.n_dot_l[ground], l[1], atol=1e-5)
    assert np.all(B.c_shape[ground] > 0) and np.all(B.b >= 0)
    with pytest.raises(ValueError, match="no diffuse"):
        candidate_pixels(np.zeros((4, 4), bool))
