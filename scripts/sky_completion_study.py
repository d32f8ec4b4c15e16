#!/usr/bin/env python3
"""How well the sky hidden from a capture point is completed, on real skies.

    python scripts/sky_completion_study.py

The three real skies in ``scenes/plaza/sky`` and ``../shared/data/hdri`` (park.exr: a clear low
sun; venice.exr: dusk behind thin cloud; city.exr: overcast), each with its sun taken out
(``ibl_dr.evaluate.skies.hdri_sky_map``), are seen through the sky masks of the three embedded
scenes' captures (the env-map G-buffers of ``results/offline/<scene>``: what each capture point sees
of the sky), at four headings each (36 cases). The hidden part is completed by the Hosek–Wilkie fit
alone and by the fit corrected per elevation (``ibl_dr.offline.sky.fit_sky`` / ``complete_sky``,
what the offline step does); the completed sky's ``Pa`` is compared with the real sky's. The
predicted error ``(1 − seen) · (e^{log_rms} − 1)`` (the estimate's hidden-sky sigma,
``ibl_dr.perframe.estimator.FrameEstimator``) is checked against the error it should bound.

Writes ``results/sky_completion.md`` and ``results/sky_completion.json``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from ibl_dr.core.envmap import rotate_azimuth
from ibl_dr.core.exr import read_exr
from ibl_dr.evaluate.skies import hdri_sky_map
from ibl_dr.offline.sky import SkyFit, complete_sky, fit_sky, horizontal_sky_irradiance
from ibl_dr.scene.sun import direction_from_angles

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ibl_dr.core.io import write_json_atomic, write_text_atomic  # noqa: E402
from ibl_dr.core.machine import one_line  # noqa: E402

SKIES = {
    "park": ROOT / "scenes" / "plaza" / "sky" / "park.exr",
    "venice": ROOT.parent / "shared" / "data" / "hdri" / "venice.exr",
    "city": ROOT / "scenes" / "plaza" / "sky" / "city.exr",
}
SCENES = ("plaza", "courtyard", "parking")
HEADINGS = (0.0, 90.0, 180.0, 270.0)


def _mask(scene: str) -> np.ndarray:

    f = ROOT / "results" / "offline" / scene / "envmap_surface_id.exr"
    if not f.is_file():
        raise SystemExit(f"{f}: run `ibl-dr offline scenes/{scene}` first")
    sid = read_exr(f, negative="keep")
    return np.round(sid if sid.ndim == 2 else sid[..., 0]) < 0


def main() -> int:

    t0 = time.perf_counter()
    rows = []
    for sky_name, f in SKIES.items():
        m = hdri_sky_map(f)
        det = m.detection
        for scene in SCENES:
            seen = _mask(scene)
            for h in HEADINGS:
                T = rotate_azimuth(m.sky, h)
                if det.sun_visible:
                    l = direction_from_angles(det.elevation_deg, det.azimuth_deg + h)
                else:  # an overcast sky: the fit needs a sun; any daylight one will do
                    l = direction_from_angles(30.0, 180.0 + h)
                L = np.where(seen[..., None], T, 0.0)
                fit = fit_sky(L, seen, l)
                Pa = horizontal_sky_irradiance(T)
                row = {"sky": sky_name, "scene": scene, "heading_deg": h}
                for name, ff in (
                    (
                        "model",
                        SkyFit(fit.turbidity, fit.scale, fit.log_rms, fit.n_texels, fit.model),
                    ),
                    ("per-elevation", fit),
                ):
                    Lc = complete_sky(L, seen, ff)
                    hidden = 1 - float(
                        np.sum(horizontal_sky_irradiance(Lc, exclude=~seen))
                        / np.sum(horizontal_sky_irradiance(Lc))
                    )
                    rms = fit.log_rms if name == "model" else fit.completion_log_rms
                    row[name] = {
                        "Pa_rel_error": (horizontal_sky_irradiance(Lc) / Pa - 1).tolist(),
                        "predicted": hidden * float(np.expm1(rms)),
                        "hidden_share": hidden,
                    }
                rows.append(row)
                print(sky_name, scene, h, np.round(100 * np.array(row["per-elevation"]
                      ["Pa_rel_error"]), 1), flush=True)  # fmt: skip
    write_json_atomic(ROOT / "results" / "sky_completion.json",
                      {"machine": one_line(), "rows": rows})  # fmt: skip
    write_text_atomic(
        ROOT / "results" / "sky_completion.md", _markdown(rows, time.perf_counter() - t0)
    )
    return 0


def _markdown(rows, seconds: float) -> str:
    L = [
        "# Completing the sky a capture point does not see",
        "",
        f"Made by `python scripts/sky_completion_study.py` ({seconds:.0f} s) on {one_line()}.",
        "Three real skies (sun taken out) × the sky masks of the three embedded captures × 4 "
        "headings; the hidden sky completed by the Hosek–Wilkie fit alone (`model`) or corrected "
        "per elevation (`per-elevation`, what `ibl-dr offline` does); the completed sky's `Pa` "
        "against the real one's, and how often the hidden-sky sigma "
        "`(1 − seen)·(e^{log_rms} − 1)` holds the error within 1 and 2 of itself.",
        "",
        "| completion | mean \\|Pa error\\| R G B (%) | worst R G B (%) | within 1σ / 2σ |",
        "|---|---|---|---|",
    ]
    for name in ("model", "per-elevation"):
        E = np.abs(np.array([r[name]["Pa_rel_error"] for r in rows]))
        P = np.array([r[name]["predicted"] for r in rows])[:, None]
        L.append(
            f"| {name} | {' '.join(f'{100 * x:.1f}' for x in E.mean(0))} | "
            f"{' '.join(f'{100 * x:.1f}' for x in E.max(0))} | "
            f"{np.mean(E <= P):.2f} / {np.mean(E <= 2 * P):.2f} |"
        )
    L += ["", "| sky | scene | heading | hidden share | model Pa error (%) | per-elevation (%) |",
          "|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        L.append(
            f"| {r['sky']} | {r['scene']} | {r['heading_deg']:.0f}° | "
            f"{r['per-elevation']['hidden_share']:.2f} | "
            f"{' '.join(f'{100 * x:+.1f}' for x in r['model']['Pa_rel_error'])} | "
            f"{' '.join(f'{100 * x:+.1f}' for x in r['per-elevation']['Pa_rel_error'])} |"
        )
    return "\n".join(L) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
