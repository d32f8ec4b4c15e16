"""Temporal filtering of the per-frame estimate: ``Pa`` and ``Pd`` (RGB) smoothed from frame to
frame, following a passing cloud without lag.

Six independent scalar Kalman filters (R. E. Kalman, "A new approach to linear filtering and
prediction problems", J. Basic Eng. 82, 1960) on a random walk with an adaptive process noise
learned from the innovations, and gating with confirmation against outlier frames (a cloud edge
is followed on the second frame after it). Units: those of the :class:`Estimate` (the capture's
unit · sr); ``dt_s`` in seconds. The rules: :class:`TemporalFilter`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ibl_dr.perframe.estimate import Estimate

__all__ = ["TemporalFilter"]


class TemporalFilter:
    """Per-frame smoothing of ``Pa`` and ``Pd`` that keeps up with a passing cloud.

    Six independent scalar Kalman filters (``Pa``, ``Pd`` × RGB) on a random walk. Between
    frames the state variance ``P`` grows by ``Q = (process_rel_sigma·x)²·dt_s + Qₐ``: a small
    relative drift per √s plus an adaptive part ``Qₐ`` learned from the innovations (an
    exponential average, weight ``adapt``, of the excess ``ν² − 4S`` when positive, i.e. of
    innovations beyond 2σ), so that a ramp — the sky darkening as a cloud thickens — is followed
    without lag while steady noise is averaged. The measurement variance ``R`` is the frame's
    ``sigma²`` (at least ``(min_rel_sigma·x)²``); an ``inf`` sigma means no measurement
    (predict only: the state is kept, its variance grows). Gating per quantity: if a channel's
    innovation exceeds ``gate`` standard deviations of ``S = P + Q + R``, the frame's value is
    held back (an outlier frame changes nothing); if the next ``confirm_frames − 1`` frames
    confirm it (beyond the gate, same sign), the filter jumps to the latest measurement
    (``P = R``, ``Qₐ`` = the per-frame change) — a cloud edge (Pd −80 %) is followed on the
    second frame after it.

    ``update(estimate, dt_s)`` returns a copy of ``estimate`` with the filtered ``Pa``, ``Pd``,
    their standard deviations ``√P`` and ``reason`` extended by what the filter did
    (``filtered``, ``held``, ``jumped``)."""

    def __init__(
        self,
        *,
        process_rel_sigma: float = 0.003,
        gate: float = 4.0,
        confirm_frames: int = 2,
        adapt: float = 0.3,
        min_rel_sigma: float = 1e-4,
    ):
        for name, v in (("process_rel_sigma", process_rel_sigma), ("gate", gate)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"TemporalFilter: {name} must be finite and > 0, got {v!r}")
        if not (0 <= adapt <= 1):
            raise ValueError(f"TemporalFilter: adapt must be in [0, 1], got {adapt!r}")
        if not isinstance(confirm_frames, int) or confirm_frames < 1:
            raise ValueError(
                f"TemporalFilter: confirm_frames must be an int ≥ 1, got {confirm_frames!r}"
            )
        self.process_rel_sigma = float(process_rel_sigma)
        self.gate = float(gate)
        self.confirm_frames = confirm_frames
        self.adapt = float(adapt)
        self.min_rel_sigma = float(min_rel_sigma)
        self.reset()

    def reset(self) -> None:
        """Forget the state (the next update starts from its measurement)."""
        self._state: dict[str, dict] = {}
        self._last: Estimate | None = None

    def _step(self, key: str, zv, sig, dt_s: float):
        """One scalar-Kalman step for quantity ``key`` (3 channels). Returns ``(x, P, status)``."""
        zv = np.asarray(zv, dtype=np.float64)
        R = np.asarray(sig, dtype=np.float64) ** 2
        measured = np.isfinite(R)
        st = self._state.get(key)
        if st is None:
            st = self._state[key] = {
                "x": np.where(measured, zv, 0.0),
                "P": np.where(measured, R, np.inf),
                "Qa": np.zeros(3),
                "pending": 0,
                "sign": 0.0,
            }
            return st["x"], st["P"], "init"
        x, Qa = st["x"], st["Qa"]
        P = st["P"] + (self.process_rel_sigma * x) ** 2 * dt_s + Qa
        R = np.maximum(np.where(measured, R, 0.0), (self.min_rel_sigma * np.maximum(zv, x)) ** 2)
        R = np.maximum(R, 1e-300)
        fresh = measured & ~np.isfinite(P)  # no state yet in these channels: take the value
        nu = np.where(measured & ~fresh, zv - x, 0.0)
        S = np.where(fresh, 1.0, P + R)
        gated = measured & ~fresh & (np.abs(nu) > self.gate * np.sqrt(S))
        status = "filtered"
        if gated.any():
            k = int(np.argmax(np.where(gated, np.abs(nu) / np.sqrt(S), -1.0)))
            sign = float(np.sign(nu[k]))
            st["pending"] = st["pending"] + 1 if st["pending"] and st["sign"] == sign else 1
            st["sign"] = sign
            if st["pending"] >= self.confirm_frames:
                x = np.where(measured, zv, x)
                Qa = np.where(measured, (nu / self.confirm_frames) ** 2, Qa)
                P = np.where(measured, R, P)
                st["pending"] = 0
                status = "jumped"
            else:
                status = "held"
        else:
            st["pending"] = 0
            K = np.where(fresh, 1.0, np.where(measured, P / S, 0.0))
            x = np.where(fresh, zv, x + K * nu)
            P = np.where(fresh, R, (1.0 - K) * P)
            excess = np.maximum(nu * nu - 4.0 * S, 0.0)
            Qa = np.where(measured & ~fresh, (1 - self.adapt) * Qa + self.adapt * excess, Qa)
        st["x"], st["P"], st["Qa"] = np.maximum(x, 0.0), P, Qa
        return st["x"], P, status

    def update(self, estimate: Estimate, dt_s: float) -> Estimate:
        """Fold one frame's :class:`Estimate` in (``dt_s`` seconds after the previous one)."""
        if not isinstance(estimate, Estimate):
            raise ValueError(f"TemporalFilter.update: expected an Estimate, got {type(estimate)}")
        dt_s = float(dt_s)
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"TemporalFilter.update: dt_s must be finite and ≥ 0, got {dt_s!r}")

        def parts(sig, noise):  # (the frame's noise, the model's error that does not average)
            sig = np.asarray(sig, dtype=np.float64)
            if noise is None:
                return sig, np.zeros(3)
            noise = np.asarray(noise, dtype=np.float64)
            with np.errstate(invalid="ignore"):
                sys2 = np.where(np.isfinite(sig), np.maximum(sig**2 - noise**2, 0.0), 0.0)
            return noise, sys2

        n_pa, sys_pa = parts(estimate.Pa_sigma, estimate.Pa_sigma_noise)
        n_pd, sys_pd = parts(estimate.Pd_sigma, estimate.Pd_sigma_noise)
        with np.errstate(invalid="ignore", over="ignore"):
            Pa, P_pa, st_a = self._step("Pa", estimate.Pa, n_pa, dt_s)
            Pd, P_pd, st_d = self._step("Pd", estimate.Pd, n_pd, dt_s)
        visible = estimate.sun_visible
        if st_d == "held" and self._last is not None:
            visible = self._last.sun_visible
        out = dataclasses.replace(
            estimate,
            Pa=Pa.copy(),
            Pd=Pd.copy(),
            Pa_sigma=np.sqrt(P_pa + sys_pa),
            Pd_sigma=np.sqrt(P_pd + sys_pd),
            Pa_sigma_noise=np.sqrt(P_pa) if estimate.Pa_sigma_noise is not None else None,
            Pd_sigma_noise=np.sqrt(P_pd) if estimate.Pd_sigma_noise is not None else None,
            sun_visible=bool(visible),
            reason=f"{estimate.reason}; temporal filter: Pa {st_a}, Pd {st_d}",
        )
        self._last = out
        return out
