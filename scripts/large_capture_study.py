"""A user's large capture: the albedo from a 4096 × 2048 Radiance ``.hdr`` resampled to the
working 512 × 256, against the native 512 × 256 capture (docs/OWN_DATA.md).

    python scripts/large_capture_study.py [--scene courtyard] [--spp 64] [--out results/own_data]

Path-traces the embedded scene's capture at 4096 × 2048 under its own sky (as
``scripts/build_scenes.py`` does at 512 × 256, with ``spp`` samples per texel: at 64 that is
4096 per working texel, the native capture's count), stores it as ``.hdr`` with its columns
rolled by 1000/4096 of a turn (u = 0 at azimuth 87.89°), reads it through ``north_deg = "sun"`` and
``resolution = [512, 256]``, runs ``ibl-dr offline`` (full profile) and compares the
inverse-GI albedo's mean error against the truth with the native capture's (``results/offline``).
Writes ``large_capture_<format>.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ibl_dr.cli.offline import run_offline  # noqa: E402
from ibl_dr.core.exr import write_exr  # noqa: E402
from ibl_dr.core.hdr import write_rgbe  # noqa: E402
from ibl_dr.core.io import write_json_atomic, write_text_atomic  # noqa: E402
from ibl_dr.core.machine import describe, one_line  # noqa: E402
from ibl_dr.evaluate.skies import sky_state  # noqa: E402
from ibl_dr.mitsuba import build as MS  # noqa: E402
from ibl_dr.mitsuba import wrappers as R  # noqa: E402
from ibl_dr.scene.spec import load_scene  # noqa: E402
from ibl_dr.scene.sun import sun_position  # noqa: E402

#: The stored capture's columns are rolled by this share of a turn (1000 of 4096 columns).
ROLL_TURN = 1000 / 4096

#: Samples per render pass (the embedded captures': 512 × 256 texels × 1024).
PASS_SAMPLES = 512 * 256 * 1024


def render_large(scene, W: int, spp: int) -> np.ndarray:
    """The capture at ``W × W/2`` under the scene's true sky (path depth 12, as the embedded)."""
    truth = scene.capture.truth
    sp = sun_position(scene.site, scene.capture.time)
    emitter = sky_state(scene, sp.direction, sun_scale=truth.get("sun_scale", 1.0),
                        sky_scale=truth.get("sky_scale", 1.0)).emitter()  # fmt: skip
    # passes of at most 512·256·1024 samples, as scripts/build_scenes.py renders the embedded
    per_pass = max(1, min(spp, PASS_SAMPLES // (W * (W // 2))))
    sensor = R.equirect_sensor_dict(scene.capture.position_m, W // 2, W, spp=per_pass)
    ms = MS.build(scene, emitter=emitter, sensors={"capture": sensor},
                  integrator={"type": "path", "max_depth": 12})  # fmt: skip
    return R.render(ms, spp=per_pass, seed=11, passes=max(1, spp // per_pass))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="courtyard")
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--width", type=int, default=4096)
    ap.add_argument("--format", choices=("hdr", "exr"), default="hdr",
                    help="store the large capture as Radiance RGBE or float EXR")  # fmt: skip
    ap.add_argument("--out", default=str(ROOT / "results" / "own_data"))
    a = ap.parse_args(argv)
    src = ROOT / "scenes" / a.scene
    scene = load_scene(src)
    t0 = time.perf_counter()
    big = render_large(scene, a.width, a.spp)
    t_render = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp) / a.scene
        shutil.copytree(src, d, ignore=shutil.ignore_patterns("capture.exr"))
        name = f"capture_large.{a.format}"
        stored = np.roll(big, -round(ROLL_TURN * a.width), axis=1)
        (write_rgbe if a.format == "hdr" else write_exr)(d / name, stored)
        text = (d / "scene.toml").read_text()
        text = text.replace('file = "capture.exr"', f'file = "{name}"\nnorth_deg = "sun"')
        (d / "scene.toml").write_text(text)
        t0 = time.perf_counter()
        rep = run_offline(d, Path(tmp) / "maps", profile="full", progress=False)
        t_off = time.perf_counter() - t0
    native = json.loads((ROOT / "results" / f"offline_{a.scene}.json").read_text())
    heading = 360.0 * round(ROLL_TURN * a.width) / a.width
    out = {
        "scene": a.scene, "format": a.format, "file_size": [a.width, a.width // 2], "spp": a.spp,
        "render_seconds": round(t_render, 1), "offline_seconds": round(t_off, 1),
        "true_north_deg": heading, "fitted_north_deg": rep["capture"]["north_deg"],
        "albedo_mean_abs_rel_error": rep["albedo"]["inverse_gi"]["mean_abs_rel_error"],
        "native_albedo_mean_abs_rel_error": native["albedo"]["inverse_gi"]["mean_abs_rel_error"],
        "machine": describe(),
    }  # fmt: skip
    o = Path(a.out)
    o.mkdir(parents=True, exist_ok=True)
    tag = f"{a.format}_{a.width}"
    write_json_atomic(o / f"large_capture_{tag}.json", out)
    cmd = (f"python scripts/large_capture_study.py --scene {a.scene} --format {a.format} "
           f"--width {a.width} --spp {a.spp}")  # fmt: skip
    md = (f"# A large capture resampled to the working size\n\nMade by `{cmd}` "
          f"({out['render_seconds']:.0f} s render, {out['offline_seconds']:.0f} s offline) on "
          f"{one_line()}.\n\n"
          f"| capture | heading | inverse-GI albedo, mean abs. rel. error |\n|---|---|---|\n"
          f"| native 512 × 256 EXR (`results/offline_{a.scene}.json`) | given (0) | "
          f"{100 * out['native_albedo_mean_abs_rel_error']:.2f} % |\n"
          f"| {a.width} × {a.width // 2} `.{a.format}`, {a.spp} spp, resampled | from the sun: "
          f"{out['fitted_north_deg']:.2f}° (true {heading:.2f}°) | "
          f"{100 * out['albedo_mean_abs_rel_error']:.2f} % |\n")  # fmt: skip
    write_text_atomic(o / f"large_capture_{tag}.md", md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
