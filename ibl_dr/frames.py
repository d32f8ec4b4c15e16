"""Synthetic camera frames: the real scene path-traced by Mitsuba under a known ``sunsky`` state,
with sensor noise, and the true lighting that made them (for evaluation).

The true ``Pd`` is the ``sunsky`` sun's irradiance at normal incidence (Mitsuba's own emitter
sampling, sky off) times ``sun_scale``; the true ``Pa`` is the horizontal irradiance of its sky
(sun off) times ``sky_scale`` — the definitions of docs/CONVENTIONS.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ibl_dr import mitsuba_scene as MS
from ibl_dr import reference as R
from ibl_dr.scene import Scene


@dataclass(frozen=True)
class SkyState:
    """A ``sunsky`` lighting state: sun direction ``l`` (unit, world), turbidity, and the sun and
    sky scales (a cloud passing: ``sun_scale`` < 1; overcast: 0)."""

    l: tuple[float, float, float]
    turbidity: float = 3.0
    sun_scale: float = 1.0
    sky_scale: float = 1.0
    ground_albedo: float = 0.2

    @classmethod
    def of_scene(cls, scene: Scene, l, **overrides) -> SkyState:
        """The sky of the scene's capture (``[capture.truth]``: turbidity, ground albedo) with
        the sun at ``l``; ``overrides`` (e.g. ``sun_scale``) replace fields. A scene without
        that table gets the defaults."""
        truth = scene.capture.truth or {}
        kw = {k: float(truth[k]) for k in ("turbidity", "ground_albedo") if k in truth}
        kw.update(overrides)
        return cls(tuple(float(x) for x in l), **kw)

    def emitter(self, *, sun: bool = True, sky: bool = True) -> dict:
        return MS.sunsky_dict(
            np.asarray(self.l),
            turbidity=self.turbidity,
            ground_albedo=self.ground_albedo,
            sun_scale=self.sun_scale if sun else 0.0,
            sky_scale=self.sky_scale if sky else 0.0,
        )


def true_lighting(state: SkyState, *, height: int = 128) -> dict:
    """``{"Pa": (3,), "Pd": (3,)}`` of a sky state (see the module docstring)."""
    from ibl_dr.sky import horizontal_sky_irradiance, sunsky_sky_map

    mi = R.mi()
    l = np.asarray(state.l, dtype=np.float64)
    sky = sunsky_sky_map(
        l, height, 2 * height, turbidity=state.turbidity, ground_albedo=state.ground_albedo
    )
    Pa = state.sky_scale * horizontal_sky_irradiance(sky)
    if state.sun_scale > 0:
        sun_only = mi.load_dict(
            {
                "type": "scene",
                "e": MS.sunsky_dict(
                    l, turbidity=state.turbidity, ground_albedo=state.ground_albedo, sky_scale=0.0
                ),
            }
        )
        E, _ = R.emitter_irradiance(
            sun_only, np.zeros((1, 3)), l[None], n_samples=1 << 14, test_visibility=False
        )
        Pd = state.sun_scale * E[0]
    else:
        Pd = np.zeros(3)
    return {"Pa": Pa, "Pd": Pd}


def render_frame(
    scene: Scene,
    state: SkyState,
    *,
    spp: int = 128,
    seed: int = 0,
    include_virtual: bool = False,
    max_depth: int = 8,
) -> np.ndarray:
    """The scene's camera view ``(H, W, 3)`` path-traced under ``state`` (true albedo)."""
    ms = MS.build(
        scene,
        emitter=state.emitter(),
        sensors={"camera": MS.perspective_sensor_dict(scene.camera, spp=spp)},
        include_virtual=include_virtual,
        integrator={"type": "path", "max_depth": max_depth},
    )
    return R.render(ms, spp=spp, seed=seed).astype(np.float64)


def add_sensor_noise(
    I: np.ndarray, *, rel_sigma: float = 0.01, read_sigma: float = 0.0, seed: int = 0
) -> np.ndarray:
    """Gaussian sensor noise: multiplicative ``rel_sigma`` (shot-noise-like) plus additive
    ``read_sigma``; values stay ≥ 0 only where the noise allows (no silent clipping: negative
    readings are kept, as a linear HDR sensor would report them)."""
    rng = np.random.default_rng(seed)
    return I * (1 + rel_sigma * rng.standard_normal(I.shape)) + read_sigma * rng.standard_normal(
        I.shape
    )


def cached_frame(scene: Scene, label: str, state: SkyState, *, spp: int, cache) -> np.ndarray:
    """The camera frame of ``state`` (no virtual objects) with 1 % sensor noise (seed 7),
    path-traced once and kept in ``cache`` (a folder) as EXR, named by ``label`` and a digest
    of the state (sun direction, sky, scales), ``spp`` and the camera resolution; float64
    ``(H, W, 3)``."""
    import hashlib
    from pathlib import Path

    from ibl_dr.io import read_exr, write_exr

    key = repr((tuple(round(float(x), 9) for x in state.l), state.turbidity, state.sun_scale,
                state.sky_scale, state.ground_albedo, spp, scene.camera.resolution))  # fmt: skip
    digest = hashlib.sha1(key.encode()).hexdigest()[:10]
    f = Path(cache) / f"{scene.name}_{label.replace(' ', '_')}_{digest}.exr"
    if f.is_file():
        return read_exr(f).astype(np.float64)
    f.parent.mkdir(parents=True, exist_ok=True)
    I = add_sensor_noise(render_frame(scene, state, spp=spp), rel_sigma=0.01, seed=7)
    write_exr(f, I.astype(np.float32))
    return I.astype(np.float32).astype(np.float64)
