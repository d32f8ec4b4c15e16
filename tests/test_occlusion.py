"""The light the virtual objects exchange with the real surfaces around them
(:mod:`ibl_dr.lighting.occlusion`): the stratified hemisphere rays, the radiance-weighted occlusion
``a`` against the cases it must reduce to, and the sun's disc for soft shadows."""

from __future__ import annotations

import types
from pathlib import Path

import numpy as np
import pytest

from ibl_dr.augment.augmenter import Augmenter
from ibl_dr.core.conventions import SUN_RADIUS_DEG
from ibl_dr.core.envmap import SH_Y00
from ibl_dr.lighting.occlusion import (
    object_self_occlusion,
    object_sky_occlusion,
    stratified_cosine_rays,
)
from ibl_dr.render.frame import sun_disc_directions
from ibl_dr.scene.spec import load_scene

ROOT = Path(__file__).resolve().parents[1]


def test_stratified_cosine_rays_are_cosine_distributed_about_each_normal():
    """Unit directions in each normal's hemisphere with the cosine density's moments:
    ``E[n·d] = 2/3`` and ``E[d] = 2/3·n`` (to the lattice's error, ≪ 1/√M)."""

    rng = np.random.default_rng(3)
    n = rng.normal(size=(40, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n[0] = (0.0, 0.0, -1.0)  # the frame's branch point
    p = rng.normal(size=(40, 3))
    o, d = stratified_cosine_rays(p, n, 1024, seed=5)
    d = d.reshape(40, 1024, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=2), 1.0, atol=1e-12)
    cos = np.einsum("pkc,pc->pk", d, n)
    assert cos.min() > 0
    np.testing.assert_allclose(cos.mean(axis=1), 2 / 3, atol=2e-3)
    np.testing.assert_allclose(d.mean(axis=1), 2 / 3 * n, atol=3e-3)
    np.testing.assert_allclose(o.reshape(40, 1024, 3)[:, 0], p + 1e-4 * n, atol=1e-12)


def test_sun_disc_directions_cover_the_disc_about_l():

    l = np.array([0.3, 0.8, -0.2])
    l /= np.linalg.norm(l)
    np.testing.assert_allclose(sun_disc_directions(l, 1), l[None], atol=1e-15)
    d = sun_disc_directions(l, 64)
    ang = np.degrees(np.arccos(np.clip(d @ l, -1, 1)))
    assert ang.max() <= SUN_RADIUS_DEG + 1e-9 and ang.max() > 0.9 * SUN_RADIUS_DEG
    m = d.mean(axis=0)
    assert np.degrees(np.arccos(m @ l / np.linalg.norm(m))) < 0.02 * SUN_RADIUS_DEG
    # equal areas: the fraction within half the radius is a quarter
    assert abs(np.mean(ang < SUN_RADIUS_DEG / 2) - 0.25) <= 1 / 64


def _uniform_basis(layout, L: float, l):
    """A relight basis of a uniform environment of radiance ``L`` per unit ``Pa``."""
    H, W = layout.env_shape
    const = np.full((H, W, 3), L)
    return types.SimpleNamespace(a=const, d=np.zeros((H, W, 3)), sky=const, l=np.asarray(l))


@pytest.mark.gl
@pytest.mark.mitsuba
def test_light_exchange_reduces_to_the_uniform_occlusion_and_to_nothing(offline_quick_parking):
    """In a uniform environment the hidden radiance is the hidden share of the hemisphere, so
    a black object gives ``a = ao`` (the uniform model's occlusion, same rays); an object that
    sends back ``ρ·E_o/π`` = the radiance it hides gives ``a = 0`` (the ground sees no
    change), half of it ``a = ao/2``."""

    scene = load_scene(ROOT / "scenes" / "parking")
    with Augmenter(scene, offline_quick_parking, plan=False) as aug:
        ex, lay = aug.exchange, aug.layout
        gcam = aug.gcam
    assert ex is not None
    ao = ex.ao.ravel()[ex.pixels].astype(np.float64)
    assert ao.max() > 0.3 and ao.min() == 0
    np.testing.assert_array_equal(ex.ao, object_sky_occlusion(scene, camera_gbuffer=gcam))
    L, Pa, zero = 0.7, np.array([1.0, 2.0, 0.5]), np.zeros(3)
    basis = _uniform_basis(lay, L, [0.0, 1.0, 0.0])
    E0 = [np.zeros((len(u), 3)) for u in ex.used]
    a = ex.occlusion(Pa, zero, basis, lay, E0, [(0.0, 0.0, 0.0)])
    np.testing.assert_allclose(a, np.repeat(ao[:, None], 3, axis=1), atol=1e-9)
    rho = np.array([0.5, 0.25, 0.8])
    same = [np.broadcast_to(np.pi * L * Pa / rho, (len(u), 3)) for u in ex.used]
    np.testing.assert_allclose(ex.occlusion(Pa, zero, basis, lay, same, [rho]), 0.0, atol=1e-9)
    half = [0.5 * e for e in same]
    np.testing.assert_allclose(ex.occlusion(Pa, zero, basis, lay, half, [rho]), 0.5 * a, atol=1e-9)


def _sky_only_frame(fe, sun, Pa):
    """A frame of the footprint groups lit by the sky alone: ``ρ/π·c·Pa``, 1 % noise."""
    from ibl_dr.evaluate.frames import add_sensor_noise

    B, _ = fe.basis(sun.direction)
    I = np.zeros((*fe.hw, 3))
    flat = I.reshape(-1, 3)
    for k, px in enumerate(fe.groups.pixels):
        flat[px[px >= 0]] = B.rho[k] / np.pi * B.c_shape[k] * Pa
    return add_sensor_noise(I, rel_sigma=0.01, seed=2)


@pytest.mark.gl
@pytest.mark.mitsuba
def test_exchange_response_is_the_direct_light_exchange(offline_quick_parking):
    """Per sun the light exchange's response per unit ``Pa`` and ``Pd``
    (:class:`~ibl_dr.lighting.occlusion.ExchangeResponse`) gives the renderer the sky occlusion
    and ambient offsets of the direct computation at the same estimate to float32 rounding,
    and so the same augmented frame — for frames of other colours and for one lit by the sky
    alone; it is built once per sun and basis."""
    from ibl_dr.cli.bench import _model_frame
    from ibl_dr.scene.sun import sun_position

    scene = load_scene(ROOT / "scenes" / "parking")
    with Augmenter(scene, offline_quick_parking) as aug:
        sun = sun_position(scene.site, scene.capture.time)
        base = _model_frame(aug.estimator, sun)
        sky = _sky_only_frame(aug.estimator, sun, np.array([0.3, 0.4, 0.6]))
        built, r = [], aug.renderer
        for f in (base, base * [0.5, 1.2, 2.0], sky):
            aug.linear_exchange = True
            aug.frame(f, sun)  # the first frame of a basis goes the direct way, the next builds
            a = aug.frame(f, sun)
            e, lit, basis = a.result.estimate, a.lighting, aug.volume.basis
            assert aug._response[0] is basis
            built.append(aug._response[2])
            Pd = e.Pd if lit.sun else np.zeros(3)
            assert built[-1].at(e.Pa, Pd) is not None  # the response, not the direct way
            ao1, off1 = r.sky_occlusion.copy(), [o.copy() for o in r.ambient_offset]
            aug.linear_exchange = False
            aug._occlusion(e, lit, lit.coeffs, basis, sun.direction)
            ao0, off0 = r.sky_occlusion.copy(), [o.copy() for o in r.ambient_offset]
            assert np.abs(ao0).max() > 0.05
            np.testing.assert_allclose(ao1, ao0, rtol=1e-5, atol=1e-7)
            for o1, o0 in zip(off1, off0, strict=True):
                np.testing.assert_allclose(o1, o0, rtol=1e-5, atol=1e-6 * np.abs(o0).max())
            hdr0 = r.render(lit).composite(np.asarray(f, np.float64))
            np.testing.assert_allclose(a.hdr, hdr0, rtol=1e-5, atol=1e-7)
        assert not lit.sun or not e.sun_visible  # the last frame: no sun
        assert built[0] is not None and built[1] is built[0]


@pytest.mark.mitsuba
def test_objects_self_exchange_reduces_to_visibility_under_uniform_light():
    """Under uniform radiance the probe light the objects hide from a vertex is ``(1 − V)·E0``
    (``V`` its unblocked share of the cosine rays), so with no light back (zero rounds, or
    black objects) ``A = V·E0`` to float rounding; with their albedo ``ρ`` they give some
    back, ``V·E0 ≤ A ≤ E0``, more the more of them a vertex sees."""
    import dataclasses

    scene = load_scene(ROOT / "scenes" / "parking")
    so = object_self_occlusion(scene, rays=32)
    n = [len(v) for v in so.V]
    E = np.array([0.5, 0.7, 1.1])
    E0 = [np.tile(E, (k, 1)) for k in n]
    L = [np.zeros((k, 9, 3)) for k in n]
    for x in L:
        x[:, 0] = E / (np.pi * SH_Y00)  # E(n) = Â0·L00·Y00
    zero = [np.zeros((k, 3)) for k in n]
    V = np.concatenate(so.V).astype(np.float64)[:, None]
    assert (V < 0.9).sum() > 100  # Suzanne's eyes and ears hide much of their hemisphere
    np.testing.assert_allclose(np.concatenate(so.ambient_exchange(E0, L, zero, rounds=0)), V * E,
                               rtol=1e-12, atol=1e-12)  # fmt: skip
    black = dataclasses.replace(so, hit_albedo=[np.zeros_like(a) for a in so.hit_albedo])
    np.testing.assert_allclose(np.concatenate(black.ambient_exchange(E0, L, zero)), V * E,
                               rtol=1e-12, atol=1e-12)  # fmt: skip
    A = np.concatenate(so.ambient_exchange(E0, L, zero))
    assert np.all(A >= V * E - 1e-12) and np.all(A <= E + 1e-12)
    gain = (A - V * E)[:, 1]
    hidden = 1.0 - V[:, 0]
    assert gain[hidden > 0.3].mean() > 2 * gain[(hidden > 0) & (hidden < 0.1)].mean()
