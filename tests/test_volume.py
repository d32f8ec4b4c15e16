"""Relighting and the irradiance volume: SH closed forms, an open ground in closed form through
the whole trace → gather → SH → lookup chain, the linear basis against the paper's re-gather,
probes inside a wall."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from helpers import open_ground

from ibl_dr.core import envmap
from ibl_dr.core.conventions import pixel_directions
from ibl_dr.lighting import relight as RL
from ibl_dr.lighting import volume as V
from ibl_dr.offline import transport as O
from ibl_dr.scene.spec import load_scene

C0, C1, C3 = 0.5 / np.sqrt(np.pi), np.sqrt(3 / (4 * np.pi)), 0.25 * np.sqrt(5 / np.pi)

WALL = """\
[[surfaces]]
name = "block"
primitive = { type = "box", center_m = [0.75, 0.4, 0.75], size_m = [1.0, 0.8, 1.0], bottom = false }
albedo_truth = { value = [0.5, 0.5, 0.5] }
"""


# --------------------------------------------------------------------------- SH closed forms


def _cosine_lobe(d, axis):
    return np.maximum(d @ axis, 0.0)


def test_sh_projection_of_constant_and_cosine_lobe_matches_closed_form():
    """Constant L: L00 = 2√π·L, the rest 0, E(n) = πL. Cosine lobe max(ω·z, 0):
    L00 = π·Y00, L10(z) = 2π/3·c1, L20 = π/2·c3 (∫ over the hemisphere), the rest 0."""
    H, W = 256, 512
    L = np.full((H, W, 3), 0.7)
    c = envmap.sh9_project(L)
    want = np.zeros((9, 3))
    want[0] = 2 * np.sqrt(np.pi) * 0.7
    # texel quadrature (rows on the poles, docs/CONVENTIONS.md): exact for l = 0, O(Δθ²) ≈ 1e-4
    # relative for the l = 2 zonal term
    np.testing.assert_allclose(c[0], want[0], rtol=1e-12)
    np.testing.assert_allclose(c, want, atol=1e-4 * 0.7)
    n = np.random.default_rng(0).normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    np.testing.assert_allclose(envmap.sh9_irradiance(c, n), np.pi * 0.7, rtol=1e-5)

    z = np.array([0.0, 0.0, 1.0])
    lobe = _cosine_lobe(pixel_directions(H, W), z)[..., None] * np.ones(3)
    want = np.zeros((9, 3))
    want[0], want[2], want[6] = np.pi * C0, 2 * np.pi / 3 * C1, np.pi / 2 * C3
    # texel quadrature of a kinked integrand at 256 rows: error O(Δθ²) ≈ 1e-4
    np.testing.assert_allclose(envmap.sh9_project(lobe), want, atol=2e-4)
    # the probes' Fibonacci quadrature (equal weights 4π/M) on the same lobe
    for M in (1024, 4096):
        d = V.fibonacci_directions(M)
        got = V.sh9_basis(d).T @ _cosine_lobe(d, z) * (4 * np.pi / M)
        np.testing.assert_allclose(got, want[:, 0], atol=8.0 / M)


def test_fibonacci_directions_are_unit_and_balanced():
    d = V.fibonacci_directions(2048)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    assert np.abs(d.mean(axis=0)).max() < 1e-3
    with pytest.raises(ValueError, match="at least 9"):
        V.fibonacci_directions(4)


# --------------------------------------------------------------------------- relighting


def _random_basis_inputs(rng, H=16, W=32):
    surface = rng.random((H, W)) < 0.6
    n = rng.normal(size=(H, W, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return dict(
        rho=rng.uniform(0.05, 0.9, (H, W, 3)),
        c=rng.uniform(0, 1.2, (H, W, 3)),
        s=(rng.random((H, W)) < 0.5).astype(float),
        normal=n,
        sky_shape=rng.uniform(0, 1, (H, W, 3)),
        surface=surface,
        b=rng.uniform(0, 0.3, (H, W, 3)),
    )


# 16×32 is whole tiles of the relight kernel; 7×9 leaves a remainder, 1×1 is only one
@pytest.mark.parametrize("H, W", [(16, 32), (7, 9), (1, 1)])
def test_relight_is_the_papers_equation_plus_bounce(H, W):
    rng = np.random.default_rng(1)
    x = _random_basis_inputs(rng, H, W)
    l = np.array([0.3, 0.8, -0.5])
    l /= np.linalg.norm(l)
    Pa, Pd = np.array([0.2, 0.3, 0.45]), np.array([1.5, 1.2, 0.9])
    ndl = np.maximum(x["normal"] @ l, 0)[..., None]
    s = x["s"][..., None]
    paper = x["rho"] / np.pi * (x["c"] * Pa + s * Pd * ndl)
    ours = paper + x["rho"] / np.pi * Pd * x["b"]
    sky = x["sky_shape"] * Pa
    for model, want in (("2term", paper), ("3term", ours)):
        args = {k: v for k, v in x.items() if k != "b"}
        basis = RL.relight_basis(**args, l=l, b=x["b"], model=model)
        P = RL.relight(basis, Pa, Pd)
        srf = x["surface"]
        # float32 bases: each non-negative term rounded by ≤ 2⁻²⁴ relative
        np.testing.assert_allclose(P[srf], want[srf], rtol=2**-23, atol=0)
        np.testing.assert_allclose(P[~srf], sky[~srf], rtol=2**-23, atol=0)
        assert P.dtype == np.float64
        out = np.empty_like(P)
        assert RL.relight(basis, Pa, Pd, out=out) is out


def test_relight_basis_rejects_bad_shapes():
    rng = np.random.default_rng(2)
    x = _random_basis_inputs(rng)
    l = np.array([0.0, 1.0, 0.0])
    with pytest.raises(ValueError, match="rho"):
        RL.relight_basis(**{**x, "rho": x["rho"][:, :5]}, l=l)
    with pytest.raises(ValueError, match="3-term model needs"):
        RL.relight_basis(**{**x, "b": None}, l=l)
    with pytest.raises(ValueError, match="model must be"):
        RL.relight_basis(**x, l=l, model="4term")


# --------------------------------------------------------------------------- the volume (Mitsuba)


def _ground_basis(scene, l, *, rho=0.3):

    g = O.envmap_gbuffer(scene, height=32, width=64)
    ms = O.real_scene(scene)
    _, far = O.footprint_distance_range(scene, height=32, width=64, mscene=ms)
    H, W = g.shape
    srf = ~g.sky
    basis = RL.relight_basis(
        np.full((H, W, 3), rho),
        np.ones((H, W, 3)),  # open ground under a uniform dome: c = 1 (tests/test_offline.py)
        srf.astype(float),  # nothing shadows an open plane
        g.normal,
        l,
        O.uniform_sky(H, W),
        srf,
        b=np.zeros((H, W, 3)),  # nothing for the sun to bounce off onto a plane
    )
    return g, far, ms, basis


@pytest.mark.mitsuba
def test_open_ground_probe_irradiance_in_closed_form(tmp_path):
    """Uniform sky Pa/π over a plane of albedo ρ lit by the sun: every probe sees Pa/π above the
    horizon and ρ/π·(Pa + Pd·l_y) below, so E(n) = [Pa(1 + n_y) + ρ(Pa + Pd l_y)(1 − n_y)]/2 —
    degree 1 in n, hence exact in SH9. Remaining error: the directions' quadrature of the
    horizon step, measured on the analytic radiance at the same directions (the traced chain
    must reproduce that to rounding, up to rays grazing past the 2 km plane's edge)."""
    scene = open_ground(tmp_path)
    l = np.array([0.3, 0.8, -0.52])
    l /= np.linalg.norm(l)
    g, far, ms, basis = _ground_basis(scene, l)
    M = 2048
    lay = V.probe_layout(scene, g.surface_id, far, M=M, mscene=ms)
    assert lay.valid.all() and lay.n_probes == 5 * 3 * 5
    vol = V.IrradianceVolume(lay, basis)
    Pa, Pd, rho = np.array([0.2, 0.3, 0.45]), np.array([1.5, 1.2, 0.9]), 0.3
    vol.update(Pa, Pd)
    ground = rho * (Pa + Pd * l[1]) / np.pi
    d = lay.directions
    for k, o in enumerate(lay.positions):
        # a ray below the horizon hits the plane unless it passes its edge (±2 km), then it
        # sees the uniform dome's zero below the horizon
        t = -o[1] / np.minimum(d[:, 1], -1e-300)
        x = o[[0, 2]] + t[:, None] * d[:, [0, 2]]
        on_plane = np.all(np.abs(x) < 2000.0, axis=1)
        below = np.where(on_plane[:, None], ground, 0.0)
        L_analytic = np.where(d[:, 1:2] > 0, Pa / np.pi, below)
        c_analytic = np.einsum("mk,mc->kc", lay.Yw, L_analytic)
        np.testing.assert_allclose(vol.coeffs[k], c_analytic, atol=1e-6)  # float32 ray casts
    rng = np.random.default_rng(3)
    n = rng.normal(size=(200, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    p = rng.uniform([-1, 0.1, -1], [1, 1.1, 1], (200, 3))
    E = vol.irradiance(p, n)
    ny = n[:, 1:2]
    want = 0.5 * (Pa * (1 + ny) + rho * (Pa + Pd * l[1]) * (1 - ny))
    # Fibonacci quadrature of the horizon step at M = 2048: ~1/M relative (measured 3e-4)
    np.testing.assert_allclose(E, want, rtol=2e-3)


@pytest.mark.mitsuba
def test_linear_basis_equals_regather_and_neighbourhood_update(tmp_path):
    scene = open_ground(tmp_path, WALL)
    l = np.array([-0.4, 0.7, 0.3])
    l /= np.linalg.norm(l)

    g = O.envmap_gbuffer(scene, height=32, width=64)
    ms = O.real_scene(scene)
    _, far = O.footprint_distance_range(scene, height=32, width=64, mscene=ms)
    rng = np.random.default_rng(4)
    x = _random_basis_inputs(rng, 32, 64)
    x["surface"], x["normal"] = ~g.sky, g.normal
    basis = RL.relight_basis(**x, l=l)
    lay = V.probe_layout(scene, g.surface_id, far, M=256, mscene=ms)
    vol = V.IrradianceVolume(lay, basis)
    for _ in range(3):
        Pa, Pd = rng.uniform(0.05, 0.5, 3), rng.uniform(0, 2, 3)
        fast = vol.update(Pa, Pd).copy()
        paper = vol.regather(Pa, Pd).copy()
        # the re-gather reads the float32 relit map (≤ 2⁻²³ relative a texel, all P ≥ 0): a
        # coefficient Σ w·Y_lm·P is then off by ≤ 2⁻²³·max|Y_lm|/Y_00·L_00, max|Y_lm|/Y_00 ≤ 2.24
        bound = 2**-23 * 2.24 * paper[:, :1, :] + 1e-12 * np.abs(paper)
        assert np.all(np.abs(fast - paper) <= bound)
    # neighbourhood only: the probes a lookup near one point reads, and only those change
    pts = np.array([[-0.8, 0.3, -0.7], [-0.6, 0.5, -0.9]])
    near = V.probes_near(lay, pts)
    assert 0 < len(near) < lay.n_probes
    near1 = V.probes_near(lay, pts, margin=1)
    assert set(near) < set(near1) and lay.valid[near1].all()
    before = vol.coeffs.copy()
    Pa2, Pd2 = Pa * 2, Pd * 0.5
    vol.update(Pa2, Pd2, probes=near)
    changed = np.flatnonzero(np.any(vol.coeffs != before, axis=(1, 2)))
    assert set(changed) <= set(near)
    full = V.IrradianceVolume(lay, basis)
    full.update(Pa2, Pd2)
    n = np.tile([[0.0, 1.0, 0.0]], (2, 1))
    np.testing.assert_allclose(vol.irradiance(pts, n), full.irradiance(pts, n), rtol=1e-12)
    vol.regather(Pa2 * 3, Pd2, probes=near)
    full.update(Pa2 * 3, Pd2)
    # E = Σ (≈ non-negative cosine-lobe weights)·P over a map rounded ≤ 2⁻²³ a texel (above)
    np.testing.assert_allclose(vol.irradiance(pts, n), full.irradiance(pts, n), rtol=2**-22)


@pytest.mark.mitsuba
def test_probe_inside_a_wall_is_excluded_from_interpolation(tmp_path):
    scene = open_ground(tmp_path, WALL)
    l = np.array([0.3, 0.8, -0.52])
    l /= np.linalg.norm(l)
    g, far, ms, basis = _ground_basis(scene, l)
    lay = V.probe_layout(scene, g.surface_id, far, M=256, mscene=ms)
    # the block spans x, z ∈ [0.25, 1.25], y ∈ [0, 0.8]: the probes at x, z ∈ {0.5, 1.0},
    # y ∈ {0.1, 0.6} are inside it
    p = lay.positions
    inside = (p[:, 0] > 0.25) & (p[:, 0] < 1.25) & (p[:, 2] > 0.25) & (p[:, 2] < 1.25)
    inside &= p[:, 1] < 0.8
    assert inside.sum() == 8
    np.testing.assert_array_equal(~lay.valid, inside)
    vol = V.IrradianceVolume(lay, basis)
    vol.update([0.2, 0.3, 0.4], [1.0, 1.0, 1.0])
    vol.coeffs[~lay.valid] = np.nan  # whatever a flagged probe holds must never be read
    q = np.array([[0.2, 0.4, 0.2], [0.7, 0.4, 0.7], [1.0, 0.9, 1.0], [-0.9, 0.2, 0.1]])
    n = np.tile([[0.0, 1.0, 0.0]], (len(q), 1))
    E = vol.irradiance(q, n)
    assert np.isfinite(E).all() and (E > 0).all()
    idx, w, outside = V.trilinear_weights(lay, q)
    assert not outside.any()
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    assert lay.valid[idx[w > 0]].all()
    # a point in the middle of the block: all 8 corners flagged → the nearest valid probe
    assert w[1].max() == 1.0
    none = dataclasses.replace(lay, valid=np.zeros_like(lay.valid))
    with pytest.raises(ValueError, match="every probe of the volume lies inside geometry"):
        V.trilinear_weights(none, q)


@pytest.mark.mitsuba
@pytest.mark.gl
def test_sun_relighter_regenerates_only_when_the_sun_moved(offline_quick_parking):
    """The relight basis of the capture's sun comes from the offline maps; a sun 0.3° away
    reuses it; one 5° away rebuilds it (footprint shadows, bounce, shaped-sky c) — finite, in
    range, and a probe volume accepts it."""

    scene = load_scene(Path(__file__).resolve().parents[1] / "scenes" / "parking")
    maps = RL.load_envmaps(offline_quick_parking)
    rl = RL.SunRelighter(scene, maps, b_spp=16, c_rays=8)
    l0 = maps.l_capture
    b0 = rl.basis(l0)
    assert rl.cache.misses == 1
    np.testing.assert_allclose(b0.d[maps.surface], RL.capture_basis(maps).d[maps.surface])

    def turned(l, deg):
        axis = np.cross(l, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        a = np.radians(deg)
        return l * np.cos(a) + np.cross(axis, l) * np.sin(a)

    assert rl.basis(turned(l0, 0.3)) is b0 and rl.cache.hits == 1
    b5 = rl.basis(turned(l0, 5.0))
    assert rl.cache.misses == 2 and b5 is not b0
    for x in (b5.a, b5.d, b5.sky):
        assert np.isfinite(x).all() and (x >= 0).all()
    assert not np.allclose(b5.d, b0.d)
