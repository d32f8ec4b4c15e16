"""Synthetic camera frames: the real scene path-traced by Mitsuba under a known sky state, with
sensor noise, and the true lighting that made them (for evaluation).

A state is a :class:`SkyState` (``sunsky``) or one of :mod:`ibl_dr.evaluate.skies` (a real HDR sky,
a CIE sky). For ``sunsky`` the true ``Pd`` is its sun's irradiance at normal incidence (Mitsuba's
own emitter sampling, sky off) times ``sun_scale``; the true ``Pa`` is the horizontal irradiance
of its sky (sun off) times ``sky_scale`` — the definitions of docs/CONVENTIONS.md.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import numpy as np

from ibl_dr.core.exr import read_exr, write_exr
from ibl_dr.core.io import portable_name
from ibl_dr.mitsuba import build as MS
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.offline.folder import cache_key
from ibl_dr.offline.sky import horizontal_sky_irradiance, sunsky_sky_map
from ibl_dr.scene.spec import Scene

#: Rows of the map a ``sunsky`` state's sky is baked into (:meth:`SkyState.emitter`): 0.7° texels.
BAKE_HEIGHT = 256


@dataclass(frozen=True)
class SkyState:
    """A ``sunsky`` lighting state: sun direction ``l`` (unit, world), turbidity, and the sun and
    sky scales (a cloud passing: ``sun_scale`` < 1; overcast: 0).

    As a light (:meth:`emitter`) the Hosek–Wilkie sky (Hosek & Wilkie 2012) is baked once into an
    importance-sampled ``envmap`` of :data:`BAKE_HEIGHT` rows and the sun becomes a disc of the
    same normal irradiance (:func:`ibl_dr.mitsuba.build.sun_disc_dict`): the same light as
    Mitsuba's ``sunsky`` (tested to the noise), cheaper per path since the analytic model is
    not evaluated and sampled at every path vertex (``ibl-dr bench``, docs/BENCH.md).
    :meth:`sunsky_emitter` is Mitsuba's own emitter."""

    l: tuple[float, float, float]
    turbidity: float = 3.0
    sun_scale: float = 1.0
    sky_scale: float = 1.0
    ground_albedo: float = 0.2
    kind: str = "sunsky"

    def sunsky_emitter(self, *, sun: bool = True, sky: bool = True) -> dict:
        """Mitsuba's ``sunsky`` emitter with the state's scales (a part asked off: scale 0)."""
        return MS.sunsky_dict(
            np.asarray(self.l),
            turbidity=self.turbidity,
            ground_albedo=self.ground_albedo,
            sun_scale=self.sun_scale if sun else 0.0,
            sky_scale=self.sky_scale if sky else 0.0,
        )

    def emitter(self, *, sun: bool = True, sky: bool = True) -> dict:
        """Mitsuba scene entries ``{"sky": envmap, "sun_disc": disk}`` of the parts asked for
        and on (class docstring)."""
        out = {}
        if sky and self.sky_scale > 0:
            out["sky"] = R.envmap_emitter_dict(_baked_sky(self).astype(np.float32),
                                               scale=self.sky_scale)  # fmt: skip
        if sun and self.sun_scale > 0:
            out["sun_disc"] = MS.sun_disc_dict(self.l, self.sun_scale * _sun_irradiance(self))
        return out

    def lighting(self, *, height: int = BAKE_HEIGHT) -> dict:
        """``{"Pa": (3,), "Pd": (3,)}`` (:func:`true_lighting`; ``Pa`` by quadrature of the
        sky at ``height`` rows: at :data:`BAKE_HEIGHT`, exactly the baked light's)."""
        sky = _baked_sky(self) if height == BAKE_HEIGHT else _sky_map(self, height)
        Pa = self.sky_scale * horizontal_sky_irradiance(sky)
        Pd = self.sun_scale * _sun_irradiance(self) if self.sun_scale > 0 else np.zeros(3)
        return {"Pa": Pa, "Pd": Pd}

    def key(self) -> tuple:
        """What the rendered light depends on (for cache digests)."""
        return (tuple(round(float(x), 9) for x in self.l), self.turbidity, self.sun_scale,
                self.sky_scale, self.ground_albedo)  # fmt: skip


def true_lighting(state, *, height: int | None = None) -> dict:
    """``{"Pa": (3,), "Pd": (3,)}`` of a sky state (see the module docstring); ``height``: the
    rows of the ``sunsky`` sky's quadrature (the other skies' truths are exact)."""
    return state.lighting() if height is None else state.lighting(height=height)


def _sky_map(state: SkyState, height: int) -> np.ndarray:
    l = np.asarray(state.l, dtype=np.float64)
    return sunsky_sky_map(
        l, height, 2 * height, turbidity=state.turbidity, ground_albedo=state.ground_albedo
    )


def _baked_sky(state: SkyState) -> np.ndarray:
    """The state's ``sunsky`` sky (sun off, ``sky_scale`` 1) at :data:`BAKE_HEIGHT` rows,
    read-only (shared by the emitter and the truth of one state)."""
    return _unit_sky(dataclasses.replace(state, sun_scale=1.0, sky_scale=1.0))


@functools.lru_cache(maxsize=8)
def _unit_sky(state: SkyState) -> np.ndarray:
    sky = _sky_map(state, BAKE_HEIGHT)
    sky.flags.writeable = False
    return sky


def _sun_irradiance(state: SkyState) -> np.ndarray:
    """RGB normal irradiance of the state's ``sunsky`` sun at ``sun_scale`` 1 (Mitsuba's own
    emitter sampling, sky off, 2¹⁴ samples)."""
    return _unit_sun(dataclasses.replace(state, sun_scale=1.0, sky_scale=1.0))


@functools.lru_cache(maxsize=8)
def _unit_sun(state: SkyState) -> np.ndarray:
    l = np.asarray(state.l, dtype=np.float64)
    sun = MS.sunsky_dict(
        l, turbidity=state.turbidity, ground_albedo=state.ground_albedo, sky_scale=0.0
    )
    sun_only = R.mi().load_dict({"type": "scene", "e": sun})
    E, _ = R.emitter_irradiance(
        sun_only, np.zeros((1, 3)), l[None], n_samples=1 << 14, test_visibility=False
    )
    return E[0]


#: How :func:`render_frame` renders (a change re-renders :func:`cached_frame`'s frames): 4 = a
#: sky of two lights rendered light by light, ``sunsky`` baked (:meth:`SkyState.emitter`), pixels
#: sampled by Mitsuba's ``multijitter``.
FRAME_METHOD = 4


def render_frame(
    scene: Scene,
    state: SkyState,
    *,
    spp: int = 128,
    seed: int = 0,
    include_virtual: bool = False,
    max_depth: int = 8,
    sampler: str = "multijitter",
) -> np.ndarray:
    """The scene's camera view ``(H, W, 3)`` path-traced under ``state`` (true albedo).

    A sky of two lights (:mod:`ibl_dr.evaluate.skies`: an ``envmap`` and a sun disc) is rendered as
    two images of ``spp/2`` samples each, the sun alone and the sky alone, summed: in one render
    Mitsuba would pick one of the two lights per sample, a coin flip that leaves ≈ 7 % noise
    on a sunlit pixel at 128 spp (``sunsky`` samples its own sun and sky in one emitter).
    ``sampler``: Mitsuba's; ``multijitter`` (Kensler 2013) stratifies each pixel's samples (a
    frame at 16 spp is as noisy as one of 32 independent samples, results/sampling.md) and
    takes :func:`~ibl_dr.mitsuba.wrappers.stratified_count` samples per light (≥ ``spp/2``)."""
    sensor = MS.perspective_sensor_dict(scene.camera, spp=spp, sampler=sampler)
    integrator = {"type": "path", "max_depth": max_depth}
    lights = state.emitter()
    parts = [lights] if "type" in lights or len(lights) < 2 else [{k: v} for k, v in lights.items()]
    n = spp if len(parts) == 1 else max(spp // len(parts), 1)
    if sampler == "multijitter":
        n = R.stratified_count(n)
    out = 0.0
    for j, em in enumerate(parts):
        ms = MS.build(scene, emitter=em, sensors={"camera": {**sensor, "sampler": {
            **sensor["sampler"], "sample_count": n}}}, include_virtual=include_virtual,
            integrator=integrator)  # fmt: skip
        out = out + R.render(ms, spp=n, seed=seed * len(parts) + j).astype(np.float64)
    return out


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
    of the scene's files and values (:func:`~ibl_dr.offline.folder.cache_key`: geometry, albedo,
    camera), the state (sun direction, sky, scales) and ``spp``; float64 ``(H, W, 3)``."""
    import hashlib
    from pathlib import Path

    scene.require("camera", "a synthetic camera frame")
    key = repr((FRAME_METHOD, cache_key(scene, "full"), state.key(), spp))
    digest = hashlib.sha1(key.encode()).hexdigest()[:10]
    f = Path(cache) / f"{scene.name}_{portable_name(label)}_{digest}.exr"
    if f.is_file():
        return read_exr(f).astype(np.float64)
    f.parent.mkdir(parents=True, exist_ok=True)
    I = add_sensor_noise(render_frame(scene, state, spp=spp), rel_sigma=0.01, seed=7)
    write_exr(f, I.astype(np.float32))
    return I.astype(np.float32).astype(np.float64)
