"""Tests for ibl_dr.perframe.estimate (and its consensus, irls, uncertainty and temporal
modules): Pa, Pd from pixel samples (Jensen, Andersen & Madsen 2006,
and the 3-term model with the sun's bounce light).

Samples are rendered here by the model's own equation,
``I = ρ/π · (c·Pa + Pd·(s·max(n·l, 0) + b))`` (``b = 0`` for the paper's 2-term model), so the
truth is known exactly; noise is multiplicative (``I·(1 + σ·ε)``), outliers are gross (3× too
bright or 0, a lit/shadow mix-up)."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.stats import binom

from ibl_dr.perframe.estimate import Estimate, estimate, sample_pixels, sun_visible_rule
from ibl_dr.perframe.pack import PACK, PACK_ROWS, pack_columns
from ibl_dr.perframe.temporal import TemporalFilter
from ibl_dr.perframe.uncertainty import cluster_jackknife

PA = np.array([0.35, 0.45, 0.60])  # a bluish sky
PD = np.array([1.50, 1.40, 1.20])  # a yellowish sun (sunsky units at ~50° elevation)


def render(rho, c, s, nl, b, Pa, Pd):
    """The model's pixel radiance ``(N, 3)``; ``b=None`` → 2-term."""
    c = c if np.ndim(c) == 2 else np.asarray(c)[:, None]
    sun = (np.asarray(s) * np.maximum(nl, 0.0))[:, None]
    if b is not None:
        sun = sun + b
    return rho / np.pi * (c * Pa + sun * Pd)


def samples(
    n=500,
    seed=0,
    *,
    lit=0.5,
    bounce=True,
    Pa=PA,
    Pd=PD,
    noise=0.0,
    s_values=None,
    nl=None,
    c=None,
):
    """A random sample set: ``dict(I, rho, c, s, n_dot_l, b)`` and the truth."""
    rng = np.random.default_rng(seed)
    rho = rng.uniform(0.1, 0.9, (n, 3))
    c = rng.uniform(0.2, 1.0, (n, 3)) if c is None else np.broadcast_to(c, (n, 3)).copy()
    s = (rng.random(n) < lit).astype(float) if s_values is None else np.asarray(s_values, float)
    nl = rng.uniform(-0.2, 1.0, n) if nl is None else np.broadcast_to(nl, (n,)).astype(float)
    b = rng.uniform(0.0, 0.3, (n, 3)) if bounce else None
    I = render(rho, c, s, nl, b, Pa, Pd)
    if noise:
        I = I * (1.0 + noise * rng.standard_normal((n, 3)))
    return dict(I=I, rho=rho, c=c, s=s, n_dot_l=nl, b=b), rng


def rel_err(x, truth):
    return np.max(np.abs(np.asarray(x) / truth - 1.0))


# --------------------------------------------------------------------------- exact recovery


@pytest.mark.parametrize("robust", [True, False])
@pytest.mark.parametrize("model", ["2term", "3term"])
def test_exact_recovery(model, robust):
    d, _ = samples(bounce=model == "3term", seed=3)
    e = estimate(**d, model=model, robust=robust)
    np.testing.assert_allclose(e.Pa, PA, rtol=1e-9)
    np.testing.assert_allclose(e.Pd, PD, rtol=1e-9)
    assert e.model == model
    assert e.sun_visible and e.reason == "ok"
    assert e.outlier_fraction == 0.0 and e.n_used == e.n_valid == 500
    assert np.all(e.Pa_sigma < 1e-6 * PA) and np.all(e.Pd_sigma < 1e-6 * PD)
    assert 1.0 < e.condition_number < 10.0


def test_default_model_follows_b():
    d, _ = samples(bounce=True)
    assert estimate(**d).model == "3term"
    d["b"] = None
    assert estimate(**d).model == "2term"


def test_two_term_model_is_biased_by_bounce_light_three_term_is_exact():
    d, _ = samples(bounce=True, seed=5)
    e3 = estimate(**d, model="3term")
    e2 = estimate(**d, model="2term", robust=False)
    np.testing.assert_allclose(e3.Pa, PA, rtol=1e-9)
    np.testing.assert_allclose(e3.Pd, PD, rtol=1e-9)
    # the bounce light in shadow is read as sky: Pa over-estimated by far more than noise
    assert np.all(e2.Pa > 1.2 * PA)
    assert rel_err(e2.Pd, PD) > 0.01


def test_scalar_sky_weight_and_deterministic():
    d, _ = samples(seed=8, noise=0.01)
    d["c"] = d["c"][:, 0]
    d["I"] = render(d["rho"], d["c"], d["s"], d["n_dot_l"], d["b"], PA, PD)
    e1, e2 = estimate(**d), estimate(**d)
    np.testing.assert_allclose(e1.Pa, PA, rtol=1e-9)
    np.testing.assert_array_equal(e1.Pd, e2.Pd)


def test_exposure_scales_the_result_per_channel():
    """Scaling the intensities per channel (exposure, white balance) scales Pa, Pd and their
    sigmas by the same factors and changes no decision."""
    d, _ = samples(seed=9, noise=0.01)
    d["I"][:60] *= 3.0
    k = np.array([1e-3, 1.0, 1e4])
    e1 = estimate(**d)
    e2 = estimate(**{**d, "I": d["I"] * k})
    for f in ("Pa", "Pd", "Pa_sigma", "Pd_sigma"):
        np.testing.assert_allclose(getattr(e2, f), getattr(e1, f) * k, rtol=1e-9)
    assert e1.sun_visible == e2.sun_visible
    assert e1.outlier_fraction == e2.outlier_fraction
    assert e1.sun_visible == sun_visible_rule(e1.Pa, e1.Pd, e1.Pd_sigma, e1.sun_term_mean)[0]


# --------------------------------------------------------------------------- noise, sigmas


def test_sigmas_are_calibrated_with_one_percent_noise():
    """Over 200 seeds × 3 channels the error is within 2σ of the reported sigma about 95.45 %
    of the time (binomial acceptance region at 1e−4 either side), and never beyond 5σ."""
    z_pa, z_pd, noise = [], [], []
    for seed in range(200):
        d, _ = samples(seed=1000 + seed, noise=0.01)
        e = estimate(**d)
        z_pa.append((e.Pa - PA) / e.Pa_sigma)
        z_pd.append((e.Pd - PD) / e.Pd_sigma)
        noise.append(e.rel_noise)
        assert e.sun_visible
    z_pa, z_pd = np.concatenate(z_pa), np.concatenate(z_pd)
    n = z_pa.size
    p = math.erf(2 / math.sqrt(2))
    lo, hi = binom.ppf(1e-4, n, p), binom.ppf(1 - 1e-4, n, p)
    for z in (z_pa, z_pd):
        k = int(np.count_nonzero(np.abs(z) <= 2))
        assert lo <= k <= hi, (k, n, lo, hi)
        assert np.max(np.abs(z)) < 5
        assert 0.8 < np.mean(z**2) < 1.2
    np.testing.assert_allclose(np.mean(noise), 0.01, rtol=0.02)


def test_noise_error_is_small():
    d, _ = samples(seed=11, noise=0.01)
    e = estimate(**d)
    assert rel_err(e.Pa, PA) < 0.01 and rel_err(e.Pd, PD) < 0.01
    assert np.all(np.abs(e.Pa - PA) < 4 * e.Pa_sigma)
    assert np.all(np.abs(e.Pd - PD) < 4 * e.Pd_sigma)
    assert e.outlier_fraction < 0.01


# --------------------------------------------------------------------------- outliers


@pytest.mark.parametrize("seed", range(8))
def test_thirty_percent_gross_outliers(seed):
    d, rng = samples(seed=200 + seed, noise=0.01)
    n = len(d["s"])
    bad = rng.permutation(n)[: int(0.3 * n)]
    half = len(bad) // 2
    d["I"][bad[:half]] *= 3.0  # specular / a bright passer-by
    d["I"][bad[half:]] = 0.0  # a dark passer-by / dead pixel
    e = estimate(**d)
    assert rel_err(e.Pa, PA) < 0.01 and rel_err(e.Pd, PD) < 0.01
    assert abs(e.outlier_fraction - 0.3) < 0.01
    assert e.n_used == n - round(e.outlier_fraction * n)
    assert e.sun_visible
    # without rejection the same data are far off
    e0 = estimate(**d, robust=False)
    assert rel_err(e0.Pa, PA) > 0.05 or rel_err(e0.Pd, PD) > 0.05


def test_misregistered_shadows_and_passers_by():
    """20 % of the samples with the shadow flag wrong (lit ↔ shadow), 10 % darkened by 30–70 %."""
    d, rng = samples(seed=31, noise=0.01)
    n = len(d["s"])
    idx = rng.permutation(n)
    wrong, dark = idx[:100], idx[100:150]
    I_wrong = render(d["rho"], d["c"], 1.0 - d["s"], d["n_dot_l"], d["b"], PA, PD)
    # a flipped flag only changes pixels with n·l > 0 noticeably
    d["I"][wrong] = I_wrong[wrong]
    d["I"][dark] *= rng.uniform(0.3, 0.7, (50, 1))
    e = estimate(**d)
    assert rel_err(e.Pa, PA) < 0.01 and rel_err(e.Pd, PD) < 0.01
    assert 0.15 < e.outlier_fraction < 0.32


# --------------------------------------------------------------------------- degenerate cases


@pytest.mark.parametrize("seed", range(5))
def test_overcast_pd_zero_truth(seed):
    d, _ = samples(seed=40 + seed, Pd=np.zeros(3), noise=0.01)
    e = estimate(**d)
    assert not e.sun_visible
    assert np.all(e.Pd >= 0) and np.all(e.Pd <= 5 * e.Pd_sigma)
    assert rel_err(e.Pa, PA) < 0.01
    assert "sun not visible" in e.reason


def test_overcast_no_contrast_collinear():
    """All lit, one n·l, one c: the sun column is the sky column times a constant — only
    Pa + 0.6·Pd is determined. Pd = 0 (not negative, not exploding), sigmas inf."""
    d, _ = samples(seed=50, lit=1.0, nl=0.6, c=0.8, bounce=False, noise=0.01)
    e = estimate(**d)
    assert not e.sun_visible
    np.testing.assert_array_equal(e.Pd, 0.0)
    assert np.all(np.isinf(e.Pd_sigma)) and np.all(np.isinf(e.Pa_sigma))
    assert math.isinf(e.condition_number) or e.condition_number > 1e6
    assert "collinear" in e.reason
    np.testing.assert_allclose(e.Pa, PA + 0.6 / 0.8 * PD, rtol=0.01)


def test_overcast_constant_sun_column_pd_zero_truth():
    """s·n·l constant (flat lit ground) but c varying, truth Pd = 0: separable, Pd ≈ 0."""
    d, _ = samples(seed=51, lit=1.0, nl=0.6, bounce=False, Pd=np.zeros(3), noise=0.01)
    e = estimate(**d)
    assert not e.sun_visible
    assert np.all(e.Pd >= 0) and np.all(e.Pd <= 5 * e.Pd_sigma)
    assert np.all(np.isfinite(e.Pd_sigma))


@pytest.mark.parametrize("bounce", [False, True])
def test_all_shadow(bounce):
    d, _ = samples(seed=60, lit=0.0, bounce=bounce, noise=0.01)
    e = estimate(**d)
    assert np.all(np.isfinite(e.Pa_sigma)) and np.all(e.Pa_sigma > 0)
    if not bounce:
        assert not e.sun_visible
        np.testing.assert_array_equal(e.Pd, 0.0)
        assert np.all(np.isinf(e.Pd_sigma))
        assert "sun not observed" in e.reason
        assert rel_err(e.Pa, PA) < 0.01
        assert math.isinf(e.condition_number)
    else:  # the 3-term model still sees the sun through its bounce light
        assert "through its bounce light only" in e.reason
        assert np.all(np.isfinite(e.Pd_sigma))
        assert np.all(np.abs(e.Pd - PD) <= 4 * e.Pd_sigma)
        assert np.all(np.abs(e.Pa - PA) <= 4 * e.Pa_sigma)
        # the same samples under the 2-term model: sun not observed, bounce read as sky
        e2 = estimate(**{**d, "model": "2term"})
        assert "sun not observed" in e2.reason and np.all(e2.Pa > PA)


def test_all_lit_separable_through_n_dot_l_and_c():
    d, _ = samples(seed=70, lit=1.0)
    d["n_dot_l"] = np.random.default_rng(1).uniform(0.1, 1.0, 500)
    d["I"] = render(d["rho"], d["c"], d["s"], d["n_dot_l"], d["b"], PA, PD)
    e = estimate(**d)
    np.testing.assert_allclose(e.Pa, PA, rtol=1e-9)
    np.testing.assert_allclose(e.Pd, PD, rtol=1e-9)
    assert e.sun_visible


def test_all_lit_nearly_flat_reports_low_confidence():
    """All lit, n·l and c varying by 0.1 %: the fit is legal but its sigmas are huge."""
    rng = np.random.default_rng(71)
    d, _ = samples(seed=71, lit=1.0, bounce=False, noise=0.01)
    d["n_dot_l"] = 0.6 * (1 + 1e-3 * rng.uniform(-1, 1, 500))
    d["c"] = 0.8 * (1 + 1e-3 * rng.uniform(-1, 1, (500, 3)))
    d["I"] = render(d["rho"], d["c"], d["s"], d["n_dot_l"], None, PA, PD)
    d["I"] *= 1 + 0.01 * rng.standard_normal((500, 3))
    e = estimate(**d)
    assert not e.sun_visible
    assert np.all(e.Pd_sigma > 0.3 * PD) and np.all(e.Pa_sigma > 0.3 * PA)
    assert e.condition_number > 100
    assert np.all(e.Pd >= 0) and np.all(np.isfinite(e.Pd))


def test_sun_below_horizon():
    d, _ = samples(seed=80, Pd=np.zeros(3), noise=0.01)
    e = estimate(**d, sun_above_horizon=False)
    assert not e.sun_visible
    np.testing.assert_array_equal(e.Pd, 0.0)
    np.testing.assert_array_equal(e.Pd_sigma, 0.0)
    assert rel_err(e.Pa, PA) < 0.01 and np.all(np.isfinite(e.Pa_sigma))
    assert e.condition_number == 1.0 and "below the horizon" in e.reason
    # exact without noise, whatever s and n·l say
    d, _ = samples(seed=81, Pd=np.zeros(3))
    e = estimate(**d, sun_above_horizon=False)
    np.testing.assert_allclose(e.Pa, PA, rtol=1e-9)


# --------------------------------------------------------------------------- bad input


def test_too_few_valid_samples_names_counts():
    d, _ = samples(n=20, seed=90)
    d["I"][:8, 1] = np.nan
    d["rho"][8:11, 0] = 0.0
    d["I"][11:13, 2] = -1.0
    with pytest.raises(ValueError, match=r"only 7 of 20 samples are valid") as ei:
        estimate(**d)
    msg = str(ei.value)
    assert "non-finite input: 8" in msg and "albedo" in msg and "negative intensity: 2" in msg


def test_saturated_samples_dropped():
    d, _ = samples(seed=91)
    sat = np.zeros(500, dtype=bool)
    sat[:50] = True
    d["I"][:50] = 10.0  # clipped, would be outliers
    e = estimate(**d, saturated=sat, robust=False)
    np.testing.assert_allclose(e.Pa, PA, rtol=1e-9)
    assert e.dropped == {"saturated": 50} and e.n_valid == 450
    sat[:495] = True
    with pytest.raises(ValueError, match=r"only 5 of 500.*saturated: 495"):
        estimate(**d, saturated=sat)


def test_nan_inf_negative_samples_are_dropped_and_counted():
    d, _ = samples(seed=92)
    d["I"][0, 0] = np.inf
    d["c"][1, 2] = np.nan
    d["n_dot_l"][2] = -np.inf
    d["I"][3, 1] = -0.1
    d["s"][4] = 1.5
    d["b"][5, 0] = -0.2
    d["rho"][6] = 0.0
    e = estimate(**d, robust=False)
    np.testing.assert_allclose(e.Pa, PA, rtol=1e-9)
    np.testing.assert_allclose(e.Pd, PD, rtol=1e-9)
    assert e.n_valid == 493
    assert e.dropped["non-finite input"] == 3
    assert e.dropped["negative intensity"] == 1
    assert e.dropped["out of range (c or b outside [0, 1e6], s outside [0, 1])"] == 2
    assert e.dropped["albedo < 0.001"] == 1


@pytest.mark.parametrize(
    ("name", "value", "pattern"),
    [
        ("I", np.ones((10, 4)), r"I must have shape \(N, 3\), got \(10, 4\)"),
        ("rho", np.ones((10,)), r"rho must have shape \(10, 3\), got \(10,\)"),
        ("c", np.ones((9, 3)), r"c must have shape \(10, 3\) or \(10,\), got \(9, 3\)"),
        ("s", np.ones((10, 1)), r"s must have shape \(10,\), got \(10, 1\)"),
        ("n_dot_l", np.ones(11), r"n_dot_l must have shape \(10,\), got \(11,\)"),
        ("b", np.ones((10, 2)), r"b must have shape \(10, 3\) or \(10,\), got \(10, 2\)"),
        ("rho", np.full((10, 3), "a"), r"rho must be real numbers"),
    ],
)
def test_bad_shapes_raise_naming_the_argument(name, value, pattern):
    d, _ = samples(n=10)
    d[name] = value
    with pytest.raises(ValueError, match=pattern):
        estimate(**d)


def test_bad_options_raise():
    d, _ = samples(n=30)
    with pytest.raises(ValueError, match="model must be one of"):
        estimate(**d, model="4term")
    d["b"] = None
    with pytest.raises(ValueError, match="needs the sun-bounce basis b"):
        estimate(**d, model="3term")
    with pytest.raises(ValueError, match=r"saturated must be a \(30,\) bool mask"):
        estimate(**d, saturated=np.zeros(30))


# --------------------------------------------------------------------------- properties

finite01 = st.floats(0.0, 1.0, allow_subnormal=False)
intensity = st.one_of(st.just(0.0), st.floats(1e-4, 1e5))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(10, 60),
    data=st.data(),
    binary_s=st.booleans(),
    with_b=st.booleans(),
    robust=st.booleans(),
)
def test_any_sample_set_gives_finite_nonnegative_bounded_result(n, data, binary_s, with_b, robust):
    rho = data.draw(arrays(np.float64, (n, 3), elements=finite01))
    c = data.draw(arrays(np.float64, (n, 3), elements=finite01))
    s_el = st.sampled_from([0.0, 1.0]) if binary_s else finite01
    s = data.draw(arrays(np.float64, (n,), elements=s_el))
    nl = data.draw(arrays(np.float64, (n,), elements=st.floats(-1.0, 1.0)))
    I = data.draw(arrays(np.float64, (n, 3), elements=intensity))
    b = data.draw(arrays(np.float64, (n, 3), elements=finite01)) if with_b else None
    g = (s * np.maximum(nl, 0))[:, None] + (b if with_b else 0.0)
    g = np.broadcast_to(g, (n, 3))
    valid = (rho >= 1e-3).all(1) & ~((c <= 0) & (g <= 0)).any(1)
    if valid.sum() < 10:
        with pytest.raises(ValueError, match="samples are valid"):
            estimate(I, rho, c, s, nl, b, robust=robust)
        return
    e = estimate(I, rho, c, s, nl, b, robust=robust)
    for x in (e.Pa, e.Pd):
        assert x.shape == (3,) and np.all(np.isfinite(x)) and np.all(x >= 0)
    for x in (e.Pa_sigma, e.Pd_sigma):
        assert not np.any(np.isnan(x)) and np.all(x >= 0)
    assert not math.isnan(e.condition_number) and 0 <= e.outlier_fraction <= 1
    # any weighted NNLS solution satisfies Pd ≤ max z/g and Pa ≤ max z/c (z = πI/ρ)
    z = np.pi * I[valid] / rho[valid]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        pd_bound = np.nanmax(np.where(g[valid] > 0, z / g[valid], 0.0), axis=0)
        pa_bound = np.nanmax(np.where(c[valid] > 0, z / c[valid], 0.0), axis=0)
    assert np.all(e.Pd <= pd_bound * (1 + 1e-6) + 1e-300)
    assert np.all(e.Pa <= pa_bound * (1 + 1e-6) + 1e-300)
    json.dumps(e.to_json(), allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), with_b=st.booleans())
def test_sigma_grows_as_the_sun_column_becomes_collinear_with_the_sky_column(seed, with_b):
    """Sun column g_ε = (1 − ε)·0.7·c̄ + ε·g (c̄: the sky weight's channel mean): as ε → 0 the
    lit/shadow contrast vanishes; σ_Pd must grow (≈ 1/ε), then be inf at ε = 0."""
    rng = np.random.default_rng(seed)
    n = 300
    rho = rng.uniform(0.1, 0.9, (n, 3))
    c = np.repeat(rng.uniform(0.2, 1.0, (n, 1)), 3, axis=1)
    s = (rng.random(n) < 0.5).astype(float)
    nl_true = rng.uniform(0.0, 1.0, n)
    eps_noise = rng.standard_normal((n, 3))
    sig = []
    for eps in (1.0, 1e-1, 1e-2, 1e-3, 0.0):
        # s = 1 everywhere with n·l chosen so that s·n·l = (1 − ε)·0.7·c + ε·s_true·n·l_true
        nl = (1 - eps) * 0.7 * c[:, 0] + eps * s * nl_true
        b = np.zeros((n, 3)) if with_b else None
        I = render(rho, c, np.ones(n), nl, b, PA, PD) * (1 + 0.01 * eps_noise)
        e = estimate(I, rho, c, np.ones(n), nl, b, robust=False)
        assert np.all(np.isfinite(e.Pd)) and np.all(e.Pd >= 0)
        sig.append(e.Pd_sigma)
    sig = np.array(sig)
    assert np.all(sig[1:4] > 3 * sig[:3]), sig
    assert np.all(np.isinf(sig[4]))


# --------------------------------------------------------------------------- sun_visible rule


def test_sun_visible_rule():
    assert sun_visible_rule(PA, PD, 0.01 * PD, 0.5)[0]
    ok, why = sun_visible_rule(PA, PD, PD, 0.5)
    assert not ok and "not significant" in why
    ok, why = sun_visible_rule(PA, 0.05 * PA, 1e-4 * PA, 0.5)
    assert not ok and "of the sky" in why
    assert not sun_visible_rule(PA, np.zeros(3), np.zeros(3), 0.5)[0]


def test_thin_sun_is_not_visible():
    """A sun adding 2.5 % to the sky on lit pixels is significant but not worth a shadow."""
    d, _ = samples(seed=100, Pd=0.1 * PA, bounce=False, noise=0.002)
    e = estimate(**d)
    assert np.all(e.Pd > 5 * e.Pd_sigma)
    assert not e.sun_visible and "of the sky" in e.reason


# --------------------------------------------------------------------------- result, sampling


def test_to_json_is_strict_json_with_the_documented_keys():
    d, _ = samples(seed=110, lit=0.0, bounce=False)
    e = estimate(**d)
    j = e.to_json()
    text = json.dumps(j, allow_nan=False)
    keys = {"Pa", "Pd", "Pa_sigma", "Pd_sigma", "sun_visible", "condition_number"}
    assert keys | {"outlier_fraction", "model", "reason"} <= set(json.loads(text))
    assert j["Pd_sigma"] == [None, None, None]  # inf: not determined
    assert j["model"] == "2term" and j["sun_visible"] is False
    assert isinstance(e, Estimate)


def test_sample_pixels():
    mask = np.zeros((40, 60), dtype=bool)
    mask[5:25, 10:50] = True  # 800 pixels
    r, c = sample_pixels(mask, 500, rng=1)
    assert r.shape == c.shape == (500,)
    assert np.all(mask[r, c])
    assert len(set(zip(r.tolist(), c.tolist(), strict=True))) == 500
    r2, c2 = sample_pixels(mask, 500, rng=1)
    np.testing.assert_array_equal(r, r2)
    np.testing.assert_array_equal(c, c2)
    small = np.zeros((4, 4), dtype=bool)
    small[1, 1:4] = True
    r, c = sample_pixels(small, 500, rng=np.random.default_rng(0))
    assert sorted(zip(r.tolist(), c.tolist(), strict=True)) == [(1, 1), (1, 2), (1, 3)]
    r, _ = sample_pixels(np.zeros((3, 3), dtype=bool), 10)
    assert r.size == 0


@pytest.mark.parametrize(
    ("mask", "n", "pattern"),
    [
        (np.ones((4, 4, 1), dtype=bool), 5, r"mask must be \(H, W\), got shape \(4, 4, 1\)"),
        (np.ones((4, 4)), 5, r"mask must be bool, got dtype float64 \(shape \(4, 4\)\)"),
        (np.ones((4, 4), dtype=bool), -1, "n must be a non-negative int"),
    ],
)
def test_sample_pixels_rejects_bad_input(mask, n, pattern):
    with pytest.raises(ValueError, match=pattern):
        sample_pixels(mask, n)


def _synthetic(n: int, rng, *, noise: float = 0.01, outliers: float = 0.1):
    """A 3-term sample set (half sunlit) with multiplicative noise and gross outliers."""
    Pa = np.array([0.35, 0.45, 0.6])
    Pd = np.array([1.5, 1.4, 1.2])
    rho = rng.uniform(0.1, 0.9, (n, 3))
    c = rng.uniform(0.2, 1.0, (n, 3))
    s = (rng.random(n) < 0.5).astype(float)
    nl = rng.uniform(-0.2, 1.0, n)
    b = rng.uniform(0.0, 0.2, (n, 3))
    I = rho / np.pi * (c * Pa + Pd * ((s * np.maximum(nl, 0))[:, None] + b))
    I *= 1 + noise * rng.standard_normal((n, 3))
    bad = rng.random(n) < outliers
    I[bad] *= 3.0
    return I, rho, c, s, nl, b


def time_estimate(n: int = 500, repeats: int = 200, *, seed: int = 0) -> float:
    """Median wall time in seconds of one :func:`estimate` call on ``n`` synthetic samples
    (3-term, 1 % noise, 10 % outliers), over ``repeats`` calls (docs/ESTIMATE.md quotes it)."""
    args = _synthetic(n, np.random.default_rng(seed))
    estimate(*args)  # warm-up
    times = np.empty(repeats)
    for k in range(repeats):
        t0 = time.perf_counter()
        estimate(*args)
        times[k] = time.perf_counter() - t0
    return float(np.median(times))


def test_time_estimate_helper_returns_seconds():
    t = time_estimate(n=100, repeats=3)
    assert isinstance(t, float) and 0 < t < 10


# --------------------------------------------------------------------------- temporal filter


def frames(Pd_seq, seed=0, noise=0.01):
    """One Estimate per frame, from 500 fresh noisy samples with the frame's Pd."""
    out = []
    for k, pd in enumerate(Pd_seq):
        d, _ = samples(seed=seed * 1000 + k, Pd=pd, noise=noise)
        out.append(estimate(**d))
    return out


def test_temporal_filter_follows_a_cloud_edge_and_reduces_noise():
    seq = [PD] * 80 + [0.2 * PD] * 10
    raw = frames(seq, seed=1)
    f = TemporalFilter()
    out = [f.update(e, 1 / 30) for e in raw]
    # steady: the noise of the filtered Pd is well below that of the raw estimates
    # (expected ratio 0.4–0.6 per channel; the worst over 15 seeds was 0.64)
    raw_pd = np.array([e.Pd for e in raw[10:80]])
    flt_pd = np.array([e.Pd for e in out[10:80]])
    assert np.all(np.std(flt_pd, axis=0) < 0.75 * np.std(raw_pd, axis=0))
    assert np.all(np.abs(flt_pd.mean(0) / PD - 1) < 0.01)
    # cloud edge, Pd −80 %: within 5 % no later than the third frame after it
    assert any(rel_err(out[k].Pd, 0.2 * PD) < 0.05 for k in range(80, 83))
    assert all(rel_err(out[k].Pd, 0.2 * PD) < 0.05 for k in range(83, 90))
    assert "Pd held" in out[80].reason and "Pd jumped" in out[81].reason


def test_temporal_filter_follows_a_ramp():
    """Pd −50 % over 3 s at 30 fps: the adaptive process noise keeps the lag ≲ one frame."""
    seq = [PD * (1 - 0.5 * min(max((k - 30) / 90, 0), 1)) for k in range(150)]
    raw = frames(seq, seed=6)
    f = TemporalFilter()
    out = [f.update(e, 1 / 30) for e in raw]
    assert max(rel_err(out[k].Pd, seq[k]) for k in range(150)) < 0.01
    assert sum("Pd held" in e.reason for e in out) <= 3


def test_temporal_filter_rejects_a_single_outlier_frame():
    raw = frames([PD] * 20, seed=2)
    f = TemporalFilter()
    for e in raw[:10]:
        f.update(e, 1 / 30)
    spike = raw[10]
    bad = Estimate(**{**spike.__dict__, "Pd": 3 * spike.Pd})
    held = f.update(bad, 1 / 30)
    assert rel_err(held.Pd, PD) < 0.02 and "Pd held" in held.reason
    after = [f.update(e, 1 / 30) for e in raw[11:]]
    assert all(rel_err(e.Pd, PD) < 0.02 for e in after)


def test_temporal_filter_unobservable_pd_keeps_state_and_bad_dt_raises():
    raw = frames([PD] * 5, seed=3)
    f = TemporalFilter()
    for e in raw:
        f.update(e, 0.1)
    unobs = Estimate(**{**raw[-1].__dict__, "Pd": np.zeros(3), "Pd_sigma": np.full(3, np.inf)})
    out = f.update(unobs, 0.1)
    assert rel_err(out.Pd, PD) < 0.02  # no information about Pd: the state carries on
    with pytest.raises(ValueError, match="dt_s must be finite"):
        f.update(raw[0], -1.0)
    with pytest.raises(ValueError, match="process_rel_sigma"):
        TemporalFilter(process_rel_sigma=0.0)


# --------------------------------------------------------------------------- noisy regressors


def test_regressor_noise_correction_removes_regression_dilution():
    """Shadowed samples lit mostly by the bounce, with ``b`` known only to ±15 % (Monte Carlo
    noise of a path-traced basis): plain least squares reads part of the bounce as sky (Pa
    high: regression dilution); with ``b_var`` the normal equations are corrected. The weights
    1/ẑ² come from the prediction, which carries the noise of ``b``, so the correction removes
    most of the bias, not all (measured: 8.2 → 2.2 % in R); what is asserted is at least
    two thirds."""
    n, trials = 2000, 12
    bias_plain, bias_eiv, sig = [], [], []
    for t in range(trials):
        rng = np.random.default_rng(900 + t)
        rho = rng.uniform(0.2, 0.8, (n, 3))
        c = rng.uniform(0.2, 0.6, (n, 3))
        s = (rng.random(n) < 0.3).astype(float)
        nl = rng.uniform(0.2, 1.0, n)
        b = rng.uniform(0.05, 0.4, (n, 3))
        I = render(rho, c, s, nl, b, PA, PD) * (1 + 0.005 * rng.standard_normal((n, 3)))
        sd = 0.15 * b
        b_obs = np.maximum(b + sd * rng.standard_normal((n, 3)), 0.0)
        e0 = estimate(I, rho, c, s, nl, b_obs, robust=False)
        e1 = estimate(I, rho, c, s, nl, b_obs, robust=False, b_var=sd**2)
        bias_plain.append(e0.Pa / PA - 1)
        bias_eiv.append(e1.Pa / PA - 1)
        sig.append(e1.Pa_sigma / PA)
    plain, eiv = np.mean(bias_plain, 0), np.mean(bias_eiv, 0)
    se_mean = np.mean(sig, 0) / np.sqrt(trials)
    assert np.all(plain > 10 * se_mean)  # the dilution bias is real and large
    assert np.all((eiv > -4 * se_mean) & (eiv < plain / 3))


def test_regressor_variances_are_validated():
    d, _ = samples(seed=5)
    with pytest.raises(ValueError, match="b_var"):
        estimate(**d, b_var=-np.ones((500, 3)))
    with pytest.raises(ValueError, match="c_var"):
        estimate(**d, c_var=np.ones((3, 3)))


def test_compiled_kernels_equal_the_numpy_reference():
    """The numba kernels (ibl_dr.core.kernels) against the numpy functions they mirror, on
    random sample sets with outliers, overcast and all-shadow cases, with and without the
    regressor-noise correction: the same inliers, iterations and notes, and Pa, Pd equal to
    rounding (the sums run in a different order)."""
    import ibl_dr.perframe.consensus as CS
    import ibl_dr.perframe.estimate as E
    import ibl_dr.perframe.irls as IR

    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(150):
        n = int(rng.integers(12, 800))
        rho = rng.uniform(0.05, 0.9, (n, 3))
        c = rng.uniform(0.1, 1, (n, 3))
        s = (rng.random(n) < rng.uniform(0, 1)).astype(float)
        nl = rng.uniform(-0.2, 1, n)
        b = rng.uniform(0, 0.3, (n, 3))
        Pa, Pd = rng.uniform(0.05, 1, 3), rng.uniform(0, 3, 3) * (rng.random() < 0.8)
        I = rho / np.pi * (c * Pa + Pd * ((s * np.maximum(nl, 0))[:, None] + b))
        I *= 1 + 0.01 * rng.standard_normal((n, 3))
        I[rng.random(n) < 0.1] *= 3
        kw = dict(model="3term", robust=bool(rng.random() < 0.9))
        kw["sun_above_horizon"] = bool(rng.random() < 0.9)
        if rng.random() < 0.5:
            kw.update(c_var=(0.01 * c) ** 2, b_var=(0.02 * b) ** 2)
        fast = E.estimate(I, rho, c, s, nl, b, **kw)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(E, "refine_fast", IR.refine_numpy)
            mp.setattr(CS, "consensus_loss", CS.consensus_loss_reference)
            mp.setattr(CS, "hypotheses_fast", CS.hypotheses)
            ref = E.estimate(I, rho, c, s, nl, b, **kw)
        assert (fast.iterations, fast.n_used, fast.reason) == (
            ref.iterations,
            ref.n_used,
            ref.reason,
        )
        scale = max(ref.Pa.max(), ref.Pd.max())
        worst = max(
            worst, np.abs(fast.Pa - ref.Pa).max() / scale, np.abs(fast.Pd - ref.Pd).max() / scale
        )
    assert worst < 1e-8


# --------------------------------------------------------------------------- model error


def _pack(d) -> np.ndarray:
    """The estimate's channel-first column pack (ibl_dr.perframe.pack.PACK) of a sample set."""

    return pack_columns(d["rho"], d["c"], d["s"], d["n_dot_l"], d["b"])


def test_cluster_sums_compiled_equal_the_numpy_reference():
    """ibl_dr.core.kernels.cluster_sums against its numpy reference, 2- and 3-term, with outliers,
    zero predictions and a zero albedo (z = inf: out of the sums in both)."""
    import ibl_dr.perframe.uncertainty as U

    rng = np.random.default_rng(11)
    for trial in range(40):
        n = int(rng.integers(5, 700))
        X = np.zeros((PACK_ROWS, n))
        X[PACK.rho] = rng.uniform(0.05, 0.9, (3, n))
        X[PACK.c] = rng.uniform(0.0, 1.0, (3, n)) * (rng.random(n) > 0.05)
        X[PACK.s], X[PACK.n_dot_l] = rng.random(n) < 0.6, rng.uniform(-0.3, 1, n)
        X[PACK.b] = rng.uniform(0, 0.3, (3, n))
        X[PACK.rho.start, 0] = 0.0  # z = inf
        Pa, Pd = rng.uniform(0.1, 1, 3), rng.uniform(0, 3, 3) * (trial % 4 != 0)
        I = rng.uniform(0.0, 1.0, (n, 3))
        tau = rng.uniform(0.05, 2.0, 3)
        lab = rng.integers(0, int(rng.integers(1, 12)), n)
        G = int(lab.max()) + 1
        for three in (True, False):
            ref = U.cluster_sums_numpy(I, X, Pa, Pd, tau, three, lab, G)
            fast = U.cluster_sums(I, X, Pa, Pd, tau, three, lab, G)
            assert np.isfinite(fast).all()
            np.testing.assert_allclose(fast, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_cluster_jackknife_is_the_noise_when_the_model_holds():
    """Clusters of samples whose model is right: the leave-one-cluster-out jackknife agrees with
    the fit's own sigma (the ratio of their mean squares over 60 seeds is 1 within the
    jackknife's spread with 20 clusters, ±0.3 per seed: ±0.04 in the mean of 360), and the
    model error it reports beyond the noise is small against the noise."""

    ratios, model = [], []
    for seed in range(60):
        d, rng = samples(n=600, seed=2000 + seed, noise=0.01)
        e = estimate(**d)
        sp = cluster_jackknife(d["I"], _pack(d), e, rng.integers(0, 20, 600))
        assert sp.groups == 20 and np.all(sp.replicates_pa == 20)
        ratios.append(np.concatenate([sp.Pa / e.Pa_sigma, sp.Pd / e.Pd_sigma]) ** 2)
        m_pa, _ = sp.model_sigmas(e.Pa_sigma, e.Pd_sigma)
        model.append(m_pa / e.Pa_sigma)
    np.testing.assert_allclose(np.mean(ratios), 1.0, atol=0.15)
    assert np.median(model) < 0.5


def test_cluster_jackknife_covers_a_model_error_shared_by_surfaces():
    """A sky weight wrong by a different factor on each of 8 surfaces and channels (±10 %):
    the fit's own sigma misses the resulting bias (< 50 % inside 2σ), the noise plus the
    model's spread between the surfaces covers it at 2σ in at least 90 % of the 600
    channel-estimates (the goal of docs/SKIES.md)."""

    inside_noise, inside, n = 0, 0, 0
    for seed in range(200):
        d, rng = samples(n=600, seed=5000 + seed, noise=0.01)
        lab = rng.integers(0, 8, 600)
        wrong = dict(d, c=d["c"] * rng.uniform(0.9, 1.1, (8, 3))[lab])
        e = estimate(**wrong)
        m_pa, _ = cluster_jackknife(d["I"], _pack(wrong), e, lab).model_sigmas(
            e.Pa_sigma, e.Pd_sigma
        )
        err = np.abs(e.Pa - PA)
        inside_noise += int(np.count_nonzero(err <= 2 * e.Pa_sigma))
        inside += int(np.count_nonzero(err <= 2 * np.hypot(e.Pa_sigma, m_pa)))
        n += 3
    assert inside >= 0.9 * n and inside_noise < 0.5 * n, (inside, inside_noise, n)


def test_cluster_jackknife_needs_two_clusters_and_leaves_out_a_cluster_holding_a_parameter():
    """One cluster: no spread (inf). A cluster holding every shadowed sample (most of Pa's
    precision): its replicate is left out for Pa, not for Pd."""

    d, _ = samples(seed=5, noise=0.01)
    e = estimate(**d)
    sp = cluster_jackknife(d["I"], _pack(d), e, np.zeros(500, int))
    assert sp.groups == 1 and np.all(np.isinf(sp.Pa)) and np.all(np.isinf(sp.Pd))
    lit = d["s"] * np.maximum(d["n_dot_l"], 0) > 0
    lab = np.where(lit, np.arange(500) % 5, 5)  # cluster 5: every shadowed sample
    sp = cluster_jackknife(d["I"], _pack(d), e, lab)
    assert sp.groups == 6 and np.all(sp.replicates_pa == 5) and np.all(sp.replicates_pd == 6)
