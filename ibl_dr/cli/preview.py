"""The current main job: offline G-buffers and a path-traced preview of a scene.

``run_preview(scene, out)`` writes into ``out``:

* ``envmap_{position,normal,distance}.exr``, ``envmap_surface_id.png`` (index + 1, 0 = sky),
  ``envmap_sky.png`` — the env-map G-buffer at the capture's resolution;
* ``camera_{position,normal,distance}.exr``, ``camera_surface_id.png``, ``camera_sky.png``;
* ``camera_view.exr`` / ``.png`` — the camera view with the virtual objects, path-traced by
  Mitsuba under the capture's true lighting (``capture.truth``) or, without truth, lit by the
  capture itself as a distant environment;
* ``contact_sheet.png`` and ``preview.json`` (what was measured, timings).

Every file is written atomically.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ibl_dr.core import backend
from ibl_dr.core.display import contact_sheet, normals_to_display, to_display
from ibl_dr.core.exr import write_exr
from ibl_dr.core.io import write_json_atomic, write_png
from ibl_dr.mitsuba import build as MS
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.offline.capture import read_capture
from ibl_dr.offline.transport import GBuffer, camera_gbuffer, envmap_gbuffer, real_scene
from ibl_dr.scene.spec import Scene, load_scene
from ibl_dr.scene.sun import sun_position


def _write_gbuffer(out: Path, prefix: str, g: GBuffer) -> None:
    write_exr(out / f"{prefix}_position.exr", np.nan_to_num(g.position, nan=0.0))
    write_exr(out / f"{prefix}_normal.exr", g.normal)
    write_exr(out / f"{prefix}_distance.exr", np.where(g.sky, 0.0, g.distance).astype(np.float32))
    write_png(out / f"{prefix}_surface_id.png", (g.surface_id + 1).astype(np.uint8))
    write_png(out / f"{prefix}_sky.png", (g.sky * 255).astype(np.uint8))


def _coverage(g: GBuffer) -> dict:
    n = g.sky.size
    cov = {"sky": round(float(g.sky.sum()) / n, 5)}
    for k, name in enumerate(g.surface_names):
        cov[name] = round(float((g.surface_id == k).sum()) / n, 5)
    return cov


def _lighting(scene: Scene, L: np.ndarray, sun) -> tuple[dict, str]:
    truth = scene.capture.truth
    if truth.get("sky") == "sunsky" and sun.above_horizon:
        return MS.sunsky_dict(
            sun.direction,
            turbidity=truth.get("turbidity", 3.0),
            ground_albedo=truth.get("ground_albedo", 0.2),
            sun_scale=truth.get("sun_scale", 1.0),
            sky_scale=truth.get("sky_scale", 1.0),
        ), "sunsky (capture.truth)"
    return R.envmap_emitter_dict(L), "capture as distant environment"


def run_preview(scene_path: Path, out: Path, *, spp: int = 64, progress: bool = True) -> dict:
    """Run the preview job; returns the summary also written to ``out/preview.json``."""
    from tqdm import tqdm

    timings: dict[str, float] = {}
    steps = tqdm(total=6, desc="preview", disable=not progress, unit="step")

    def step(name, fn):
        steps.set_postfix_str(name)
        t0 = time.perf_counter()
        r = fn()
        timings[name] = round(time.perf_counter() - t0, 4)
        steps.update()
        return r

    scene = step("load_scene", lambda: load_scene(scene_path))
    scene.require("camera", "ibl-dr preview")
    out.mkdir(parents=True, exist_ok=True)
    cap = step("read_capture", lambda: read_capture(scene))
    L = cap.L
    sun = sun_position(scene.site, scene.capture.time)
    mscene = step("mitsuba_scene", lambda: real_scene(scene))
    H, W = L.shape[:2]
    g_env = step("envmap_gbuffer", lambda: envmap_gbuffer(scene, height=H, width=W, mscene=mscene))
    g_cam = step("camera_gbuffer", lambda: camera_gbuffer(scene, mscene=mscene))
    emitter, lighting = _lighting(scene, L, sun)

    def render_view():
        ms = MS.build(
            scene,
            emitter=emitter,
            sensors={"camera": MS.perspective_sensor_dict(scene.camera, spp=spp)},
            include_virtual=True,
            integrator={"type": "path", "max_depth": 8},
        )
        return R.render(ms, spp=spp, seed=3)

    view = step("render_camera_view", render_view)
    steps.close()

    _write_gbuffer(out, "envmap", g_env)
    _write_gbuffer(out, "camera", g_cam)
    write_exr(out / "camera_view.exr", view)
    write_png(out / "camera_view.png", to_display(view))
    contact_sheet(
        out / "contact_sheet.png",
        [
            ("capture (tone mapped)", to_display(L)),
            ("env-map normals", normals_to_display(g_env.normal)),
            ("env-map distance (m)", np.where(g_env.sky, np.nan, g_env.distance)),
            ("env-map surface id", np.where(g_env.sky, -1, g_env.surface_id).astype(float)),
            ("camera normals", normals_to_display(g_cam.normal)),
            (f"camera view, {spp} spp ({lighting})", to_display(view)),
        ],
        title=f"{scene.name}: sun el {sun.elevation_deg:.1f}°, az {sun.azimuth_deg:.1f}° "
        f"at {scene.capture.time.isoformat()} — Mitsuba {backend.active_variant()}",
    )
    summary = {
        "scene": scene.name,
        "variant": backend.active_variant(),
        "capture": {
            "file": str(scene.capture.file),
            **cap.to_json(),
            "max_radiance": float(L.max()),
        },
        "sun": {
            "elevation_deg": sun.elevation_deg,
            "azimuth_deg": sun.azimuth_deg,
            "above_horizon": sun.above_horizon,
            "direction": sun.direction.tolist(),
        },
        "envmap_coverage": _coverage(g_env),
        "camera_coverage": _coverage(g_cam),
        "camera_view": {"spp": spp, "lighting": lighting, "mean": view.mean(axis=(0, 1)).tolist()},
        "timings_s": timings,
        "outputs": sorted(p.name for p in out.iterdir() if not p.name.startswith(".")),
    }
    write_json_atomic(out / "preview.json", summary)
    return summary


def command(args) -> int:
    """``ibl-dr preview``: write the preview and print ``preview.json``."""
    summary = run_preview(Path(args.scene), Path(args.out), spp=args.spp, progress=not args.quiet)
    print(json.dumps(summary, indent=2))
    return 0
