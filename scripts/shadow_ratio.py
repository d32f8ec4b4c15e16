#!/usr/bin/env python3
"""Where the shadow error comes from: the compositor's background factor against the
reference's, per pixel of the shadow region.

    python scripts/shadow_ratio.py [--scenes courtyard parking] [--supersample 3] [--sun-samples 8]

On real pixels the augmented frame is ``k·B`` (:mod:`ibl_dr.render.realtime`) and the reference
in its ratio form is ``B·L_obj/L_noobj`` (:mod:`ibl_dr.evaluate.differential`), so ``k_true = R/B``
is the factor an exact compositor would apply. For each lighting state of ``ibl-dr evaluate``
(references from the study's cache, ``$IBL_DR_CACHE/references``: run ``ibl-dr study`` first or wait
for them to render), the shadow region (:func:`ibl_dr.evaluate.metrics.regions_of`) is split into
the pixels in the objects' sun shadow and the rest (the ring where they hide only sky and bounce
light); for each part: the pixel count, the mean ``k`` true and ours, their mean absolute
difference and correlation, and the mean ΔE2000. Prints the Markdown table and writes it to
``results/shadow_ratio.md`` (``--out``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ibl_dr.augment.augmenter import Augmenter
from ibl_dr.core.io import write_text_atomic
from ibl_dr.core.machine import one_line
from ibl_dr.core.paths import cache_dir
from ibl_dr.evaluate.frames import cached_frame
from ibl_dr.evaluate.metrics import regions_of
from ibl_dr.evaluate.references import FRAME_SPP, cached_reference
from ibl_dr.evaluate.score import score_frame
from ibl_dr.evaluate.states import states_of
from ibl_dr.scene.spec import load_scene

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def scene_rows(name: str, supersample: int, sun_samples: int) -> list[str]:

    scene = load_scene(ROOT / "scenes" / name)
    cache = cache_dir()
    rows = []
    with Augmenter(scene, ROOT / "results" / "offline" / name) as base:
        opts = {"supersample": supersample, "sun_samples": sun_samples}
        aug = base.variant(**opts) if (supersample, sun_samples) != (1, 1) else base
        for ls in states_of(scene, who="shadow_ratio"):
            label = ls.label
            when, state = ls.state(scene)
            B = cached_frame(scene, label, state, spp=FRAME_SPP, cache=cache / "frames")
            a0 = base.frame(B, when)  # the regions from the default render, as the study does
            ref = cached_reference(scene, state, B, spp=512, max_passes=8,
                                   cache=cache / "references")  # fmt: skip
            shade = regions_of(ref, a0.layer, ref.R, B)["shadow"]
            aug.frame(B, when)  # the per-sun maps
            aug.estimator.reset_draws()
            a = aug.frame(B, when)
            dE = score_frame(a.hdr, ref, {}, additive=False, noise=False).delta_e
            k_true = (ref.R[shade] / B[shade]).mean(-1)
            k_ours = (a.hdr[shade] / B[shade]).mean(-1)
            sun = ref.shadow_on_real[shade]
            for part, m in (("sun shadow", sun), ("ring", ~sun)):
                if m.sum() < 2:
                    continue
                d = k_true[m] - k_ours[m]
                rows.append(
                    f"| {name} | {label} | {part} | {m.sum()} | {k_true[m].mean():.3f} / "
                    f"{k_ours[m].mean():.3f} | {np.abs(d).mean():.3f} | "
                    f"{np.corrcoef(k_true[m], k_ours[m])[0, 1]:.2f} | {dE[shade][m].mean():.2f} |"
                )
        if aug is not base:
            aug.close()
    return rows


def main(argv=None) -> int:

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["courtyard", "parking"])
    ap.add_argument("--supersample", type=int, default=3)
    ap.add_argument("--sun-samples", type=int, default=8)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "shadow_ratio.md")
    args = ap.parse_args(argv)
    rows = [r for sc in args.scenes for r in scene_rows(sc, args.supersample, args.sun_samples)]
    lines = [
        "# The shadow region: background factor k, ours against the reference's",
        "",
        f"Command: `python scripts/shadow_ratio.py --supersample {args.supersample} "
        f"--sun-samples {args.sun_samples}`. "
        f"Machine: {one_line()}.",  # after the renders: it names Mitsuba's variant
        "",
        "| scene | state | pixels | n | mean k true / ours | mean abs diff | correlation "
        "| ΔE2000 |",
        "|---|---|---|---:|---|---:|---:|---:|",
        *rows,
    ]
    text = "\n".join(lines) + "\n"
    print(text, end="")
    write_text_atomic(args.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
