"""``ibl-dr bench``: per-stage timings on the embedded scenes, each the median of repeated runs
after a warm-up (wall clock, ``time.perf_counter``), each comparison run side by side in the same
process; what each figure measures and its goal: docs/BENCH.md.

Every figure is a :class:`Figure` (``name``, ``value``, ``unit``, ``goal``, ``meets_goal``: a
bool, or None without a goal); the JSON output is their list with the machine described.

- ``per_frame_update`` / ``probe_update_ratio``: the estimate of ``Pa``, ``Pd`` and the probe
  update at 512, 4096 and 32768 probes, ours (linear basis) against the paper's relight +
  re-gather (Jensen, Andersen & Madsen 2006); goals ≤ 1 ms and ≥ 100× at 4096 probes.
- ``env_relight``: the env-map relight against a copy of the same bytes; goal ≤ 2×.
- ``sun_move``: the per-sun maps rebuilt for a moved sun (s).
- ``object_ambient``: the irradiance-volume lookup at 1e3…1e5 vertices (ms).
- ``render``: fps at the camera's resolution with shadows against pyrender's
  ``SHADOWS_DIRECTIONAL``; goals ≥ 30 fps and ≥ 2×.
- ``mitsuba_wrapper_overhead``: our Mitsuba render wrapper against raw ``mi.render``; ≤ 10 %.
- offline: inverse GI to ≤ 2 % albedo error, sky weight timings (from ``offline.json``).

:func:`write` also draws ``bench_scaling.png`` (per-frame cost against probes and vertices).
"""

from __future__ import annotations

import dataclasses
import json
import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ibl_dr.augment.augmenter import Augmenter
from ibl_dr.cli.demo import DEFAULTS as DEMO
from ibl_dr.cli.offline import ensure_offline
from ibl_dr.core import gl as G
from ibl_dr.core.io import json_safe, write_figure, write_json_atomic, write_text_atomic
from ibl_dr.core.machine import describe, one_line
from ibl_dr.core.paths import cache_dir, default_offline_dir
from ibl_dr.evaluate.frames import SkyState, add_sensor_noise, render_frame
from ibl_dr.lighting import relight as RL
from ibl_dr.lighting import volume as V
from ibl_dr.mitsuba import build as MS
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.offline import transport as O
from ibl_dr.offline.folder import check_offline_dir, read_offline
from ibl_dr.perframe.estimator import FrameEstimator
from ibl_dr.render.composite import composite
from ibl_dr.render.frame import Lighting
from ibl_dr.render.realtime import RealtimeRenderer
from ibl_dr.scene.spec import load_scene, surface_mesh, virtual_mesh
from ibl_dr.scene.sun import sun_position

#: The repository: its ``scenes/`` and ``results/``.
ROOT = Path(__file__).resolve().parents[2]
#: A sunny frame's lighting (RGB irradiance) for the figures that need one.
_PA, _PD = np.array([0.15, 0.24, 0.42]), np.array([1.48, 1.23, 0.93])


@dataclass(frozen=True)
class Figure:
    name: str
    value: float
    unit: str
    goal: str = ""
    meets_goal: bool | None = None
    detail: dict = dataclasses.field(default_factory=dict)

    def to_json(self) -> dict:

        return json_safe(dataclasses.asdict(self))

    @classmethod
    def held(cls, name, value, unit, goal: str, meets: bool, *, held: bool, detail=None):
        """A figure held against ``goal`` (``meets`` says whether it does) when ``held``, else
        one reported without a goal."""
        return cls(name, value, unit, goal if held else "", meets if held else None, detail or {})


def median_time(fn, *, repeats: int, warmup: int = 2) -> float:
    """Median wall time of ``fn()`` in seconds over ``repeats`` runs after ``warmup`` runs."""
    for _ in range(warmup):
        fn()
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return float(np.median(t))


def paired_times(a, b, *, repeats: int, warmup: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Wall times ``(repeats,)`` of ``a()`` and ``b()`` in seconds, run alternately (the order
    swapped every pair) after ``warmup`` runs of each, so that drift of the machine (frequency,
    other load, cache state) falls on both alike; a ratio is then the median of the pairs'."""
    for _ in range(warmup):
        a(), b()
    ta, tb = np.empty(repeats), np.empty(repeats)
    for i in range(repeats):
        for fn, t in ((a, ta), (b, tb)) if i % 2 == 0 else ((b, tb), (a, ta)):
            t0 = time.perf_counter()
            fn()
            t[i] = time.perf_counter() - t0
    return ta, tb


def _ratio_detail(ta: np.ndarray, tb: np.ndarray) -> dict:
    r = ta / tb
    q1, q3 = np.percentile(r, [25, 75])
    return {"pairs": len(r), "ratio_quartiles": [float(q1), float(q3)]}


def offline_maps(scene, *, quick: bool) -> Path:
    """An offline folder for ``scene``: ``results/offline/<name>`` when it holds a current run of
    this scene, else a quick-profile run cached in ``$IBL_DR_CACHE/bench/<name>``."""

    d = ROOT / default_offline_dir(scene.name)
    try:
        check_offline_dir(scene, d)
        return d
    except (FileNotFoundError, ValueError):
        return ensure_offline(scene, cache_dir("bench", scene.name), profile="quick")


def _grid_region(region, n: int):
    """The scene's probe region resampled to an ``n × n × n`` grid."""
    lo, hi = np.asarray(region.min_m), np.asarray(region.max_m)
    return dataclasses.replace(region, spacing_m=tuple((hi - lo) / (n - 1)))


def _model_frame(fe: FrameEstimator, sun) -> np.ndarray:
    """A frame ``(H, W, 3)`` that the 3-term model explains: each footprint group's pixels at
    ``ρ/π (c·Pa + Pd (s·max(n·l, 0) + b))`` for :data:`_PA`, :data:`_PD`, 1 % sensor noise."""
    B, _ = fe.basis(sun.direction)
    Pa0, Pd0 = _PA, _PD
    value = (
        B.rho / np.pi * (B.c_shape * Pa0 + Pd0 * ((B.s * np.maximum(B.n_dot_l, 0))[:, None] + B.b))
    )
    I = np.zeros((*fe.hw, 3))
    flat = I.reshape(-1, 3)
    for k, px in enumerate(fe.groups.pixels):
        flat[px[px >= 0]] = value[k]
    return add_sensor_noise(I, rel_sigma=0.01, seed=1)


def per_frame_update(scene, off: Path, *, probes=(512, 4096, 32768), repeats=50) -> list[Figure]:
    """The per-frame estimate + probe update at ``probes`` probe counts, ours (linear basis)
    against relight + re-gather, and the probe update alone (docs/BENCH.md)."""
    fe = FrameEstimator(scene, off)
    sun = fe.sun_at(scene.capture.time)
    I = _model_frame(fe, sun)
    t_est = median_time(lambda: fe.estimate(I, sun), repeats=repeats)
    maps = RL.load_envmaps(off)
    H, W = maps.surface.shape
    ms = O.real_scene(scene)
    _, far = O.footprint_distance_range(scene, height=H, width=W, mscene=ms)
    basis = RL.capture_basis(maps)
    out = []
    for P in probes:
        n = round(P ** (1 / 3))
        lay = V.probe_layout(
            scene, maps.surface_id, far, region=_grid_region(scene.probes, n), mscene=ms
        )
        vol = V.IrradianceVolume(lay, basis)

        def ours(vol=vol):
            e = fe.estimate(I, sun).estimate
            vol.update(e.Pa, e.Pd)

        def paper(vol=vol):
            e = fe.estimate(I, sun).estimate
            vol.regather(e.Pa, e.Pd)

        e = fe.estimate(I, sun).estimate
        t_ours = median_time(ours, repeats=repeats)
        t_paper = median_time(paper, repeats=max(5, repeats // 10), warmup=1)
        t_update = median_time(lambda vol=vol, e=e: vol.update(e.Pa, e.Pd), repeats=repeats)
        t_regather = median_time(
            lambda vol=vol, e=e: vol.regather(e.Pa, e.Pd), repeats=max(5, repeats // 10), warmup=1
        )
        at_goal = P == 4096
        out.append(
            Figure.held(
                f"per_frame_update_ours_{P}_probes",
                1e3 * t_ours,
                "ms",
                "≤ 1 ms at 4096 probes",
                t_ours <= 1e-3,
                held=at_goal,
                detail={
                    "estimate_ms": 1e3 * t_est,
                    "probes": lay.n_probes,
                    "M": lay.index.shape[1],
                },
            )
        )
        out.append(Figure(f"per_frame_update_paper_{P}_probes", 1e3 * t_paper, "ms"))
        out.append(Figure(f"per_frame_update_ratio_{P}_probes", t_paper / t_ours, "×"))
        out.append(
            Figure.held(
                f"probe_update_ratio_{P}_probes",
                t_regather / t_update,
                "×",
                "≥ 100× at 4096 probes (relight + re-gather vs linear basis)",
                t_regather / t_update >= 100,
                held=at_goal,
                detail={"update_ms": 1e3 * t_update, "relight_regather_ms": 1e3 * t_regather},
            )
        )
    return out


def env_relight(sizes=((256, 512), (512, 1024), (1024, 2048)), *, repeats=20) -> list[Figure]:

    out = []
    rng = np.random.default_rng(0)
    Pa, Pd = _PA, _PD
    for H, W in sizes:
        surface = rng.random((H, W)) < 0.5
        basis = RL.RelightBasis(
            a=rng.random((H, W, 3)),
            d=rng.random((H, W, 3)),
            sky=rng.random((H, W, 3)),
            surface=surface,
            l=np.array([0.0, 1.0, 0.0]),
            model="3term",
        )
        buf = np.empty((H, W, 3))
        src = basis.a.copy()
        ta, tb = paired_times(
            lambda b=basis, o=buf: RL.relight(b, Pa, Pd, out=o),
            lambda s=src, o=buf: np.copyto(o, s),
            repeats=repeats,
        )
        ratio = float(np.median(ta / tb))
        out.append(Figure(f"env_relight_{W}x{H}", 1e3 * float(np.median(ta)), "ms"))
        out.append(Figure(f"env_copy_{W}x{H}", 1e3 * float(np.median(tb)), "ms"))
        out.append(
            Figure(
                f"env_relight_over_copy_{W}x{H}",
                ratio,
                "×",
                "≤ 2× a copy of the same bytes",
                ratio <= 2.0,
                detail=_ratio_detail(ta, tb),
            )
        )
    return out


def sun_move(scene, off: Path) -> list[Figure]:

    maps = RL.load_envmaps(off)
    rl = RL.SunRelighter(scene, maps)
    when = pd.Timestamp(scene.capture.time) + pd.Timedelta(hours=2)  # tz-aware: no ambiguity
    l = sun_position(scene.site, when.isoformat()).direction
    t0 = time.perf_counter()
    rl.basis(l)
    t_env = time.perf_counter() - t0
    fe = FrameEstimator(scene, off)
    t0 = time.perf_counter()
    fe.basis(l)
    t_samples = time.perf_counter() - t0
    return [
        Figure(
            "sun_move_envmap_relight_basis", t_env, "s", detail={"envmap": list(maps.surface.shape)}
        ),
        Figure("sun_move_sample_basis", t_samples, "s", detail={"candidates": len(fe.rows)}),
    ]


def _sun_switches(aug: Augmenter, t0, frame_s: float, switches: int, *, paced: bool):
    """Frames every ``frame_s`` seconds of the sun's path from ``t0`` until ``switches`` frames
    switched the sharp per-sun maps without a smooth rebuild: ``(frame times at a switch, the
    frame before each, smooth rebuilds left out, switches the look-ahead made)``. ``paced``:
    each frame starts with the look-ahead worker idle (what a live camera's pace leaves it)."""
    scene = aug.scene
    smooth = (aug.estimator.smooth_cache, aug.relighter.smooth_cache)
    sharp = aug.estimator.cache
    k, moved, before, rebuilt, prev = 0, [], [], 0, None
    frame = _model_frame(aug.estimator, sun_position(scene.site, t0.isoformat()))
    while len(moved) < switches and k < 100_000:
        s = sun_position(scene.site, (t0 + pd.Timedelta(seconds=k * frame_s)).isoformat())
        if paced and aug.ahead is not None:
            aug.ahead.wait()
        misses = [c.misses for c in smooth], sharp.misses
        t = time.perf_counter()
        aug.frame(frame, s)
        dt = time.perf_counter() - t
        k += 1
        if k > 1 and sharp.misses > misses[1]:
            if [c.misses for c in smooth] != misses[0]:
                rebuilt += 1
            else:
                moved.append(dt)
                before.append(prev)
        prev = dt
    return np.array(moved), np.array(before), rebuilt, sharp.ahead_used


def sun_step(scene, off: Path, *, switches: int = 6, frame_s: float = 5.0) -> list[Figure]:
    """The per-sun update an :class:`~ibl_dr.augment.augmenter.Augmenter` pays in a sequence:
    frames ``frame_s`` seconds of the sun's path apart; at each frame that switches the sharp
    per-sun maps (the sun ~0.5° past the last ones': the estimate's inputs, the relight and
    probe bases, the light exchange's sun terms, the sun fill, the planner's shadow tests, the
    shadow volumes) its time less the frame before's, paired; switches that rebuilt the smooth
    terms are left out and counted. With the look-ahead, each frame started with its worker idle
    (a live camera at 1 fps leaves it ~10 s between switches; goal ≤ 50 ms median) and back to
    back (~1 s: it may still be on the smooth terms), against no look-ahead, side by side."""
    t0 = pd.Timestamp(scene.capture.time) + pd.Timedelta(hours=1)
    out = []
    runs = (("", True, True), ("_back_to_back", True, False), ("_no_look_ahead", False, False))
    for name, ahead, paced in runs:
        with Augmenter(scene, off, look_ahead=ahead) as aug:
            moved, before, rebuilt, used = _sun_switches(aug, t0, frame_s, switches, paced=paced)
        update = float(np.median(moved - before)) * 1e3 if len(moved) else float("nan")
        detail = {"switches": len(moved), "frame_s": frame_s, "smooth_rebuilds_left_out": rebuilt,
                  "made_ahead": used}  # fmt: skip
        goal = ("≤ 50 ms", update <= 50.0) if name == "" else ("", None)
        out += [
            Figure(f"sun_step_update{name}", update, "ms", *goal, detail=detail),
            Figure(f"sun_step_frame_switched{name}", float(np.median(moved)) * 1e3, "ms"),
            Figure(f"sun_step_frame_before{name}", float(np.median(before)) * 1e3, "ms"),
        ]
    return out


def wrapper_overhead(scene, *, spp: int = 8, repeats: int = 7) -> list[Figure]:
    """A Mitsuba render of the scene's camera view through :func:`ibl_dr.mitsuba.wrappers.render`
    against raw ``mi.render`` + the same conversion to numpy; goal ≤ 10 % overhead."""

    mi = R.mi()
    l = sun_position(scene.site, scene.capture.time).direction
    ms = MS.build(
        scene,
        emitter=SkyState(tuple(l)).emitter(),
        sensors={"camera": MS.perspective_sensor_dict(scene.camera, spp=spp)},
    )

    def raw():
        np.asarray(mi.render(ms, spp=spp, seed=1), dtype=np.float32)

    ta, tb = paired_times(lambda: R.render(ms, spp=spp, seed=1), raw, repeats=repeats, warmup=1)
    over = float(np.median(ta / tb)) - 1
    w, h = scene.camera.resolution
    return [
        Figure(
            "mitsuba_render_ours", float(np.median(ta)), "s", detail={"spp": spp, "size": [w, h]}
        ),
        Figure("mitsuba_render_raw", float(np.median(tb)), "s"),
        Figure(
            "mitsuba_wrapper_overhead",
            100 * over,
            "%",
            "≤ 10 %",
            over <= 0.10,
            detail=_ratio_detail(ta, tb),
        ),
    ]


def sequence_frame(scene, *, spp: int = DEMO["spp"], repeats: int = 3) -> list[Figure]:
    """A sequence frame (the camera view, path depth 8) at the demo's ``spp``: ``sunsky`` baked
    into an ``envmap`` and a sun disc, rendered light by light with stratified pixel samples
    (what the frames use, :func:`ibl_dr.evaluate.frames.render_frame`), against Mitsuba's
    ``sunsky`` emitter in one render at twice the samples, independent (the demo's frames before:
    the same noise, results/sampling.md), alternated; goal ≤ 4 s a frame on 2 cores."""

    when = pd.Timestamp(scene.capture.time) + pd.Timedelta(hours=1)
    state = SkyState(tuple(sun_position(scene.site, when.isoformat()).direction))
    sensor = MS.perspective_sensor_dict(scene.camera, spp=2 * spp)
    ms = MS.build(scene, emitter=state.sunsky_emitter(), sensors={"camera": sensor})
    ta, tb = paired_times(
        lambda: render_frame(scene, state, spp=spp, seed=1),
        lambda: R.render(ms, spp=2 * spp, seed=1),
        repeats=repeats,
        warmup=1,
    )
    w, h = scene.camera.resolution
    t = float(np.median(ta))
    return [
        Figure(
            "sequence_frame_baked", t, "s", "≤ 4 s", t <= 4.0, detail={"spp": spp, "size": [w, h]}
        ),
        Figure("sequence_frame_sunsky", float(np.median(tb)), "s"),
        Figure(
            "sequence_frame_speedup", float(np.median(tb / ta)), "×", detail=_ratio_detail(tb, ta)
        ),
    ]


def offline_figures(off: Path) -> list[Figure]:
    """The offline stage's own timings (``offline.json`` of the run in ``off``): inverse GI to
    ≤ 2 % albedo error, sky weight path-traced vs fast."""
    rep = read_offline(off)
    out = []
    hist = rep.albedo.history if rep.albedo is not None else ()
    reach = [h["seconds"] for h in hist if (h.get("mean_abs_rel_error") or 1.0) <= 0.02]
    if reach:
        out.append(
            Figure("albedo_inverse_gi_seconds_to_2pct", reach[0], "s", "≤ 60 s", reach[0] <= 60)
        )
    for name, st in rep.sky_weight.items():
        if isinstance(st, dict):
            out.append(Figure(f"sky_weight_{name}_path_traced", st["gt_seconds"], "s"))
            out.append(Figure(f"sky_weight_{name}_fast", st["fast_seconds"], "s"))
    return out


def _capture_volume(scene, off: Path):
    """The scene's irradiance volume (its probe region, M = 512) on the capture sun's relight
    basis, updated for :data:`_PA`, :data:`_PD`; and that sun direction."""

    maps = RL.load_envmaps(off)
    H, W = maps.surface.shape
    ms = O.real_scene(scene)
    _, far = O.footprint_distance_range(scene, height=H, width=W, mscene=ms)
    vol = V.IrradianceVolume(
        V.probe_layout(scene, maps.surface_id, far, mscene=ms), RL.capture_basis(maps)
    )
    vol.update(_PA, _PD)
    return vol, maps.l_capture


def object_ambient(scene, off: Path, *, vertices=(1000, 10000, 100000), repeats=20):
    """Irradiance-volume lookup (trilinear SH9 + irradiance) at ``V`` random points in the probe
    region, per frame: the object-ambient cost against the vertex count."""
    vol, _ = _capture_volume(scene, off)
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(scene.probes.min_m), np.asarray(scene.probes.max_m)
    out = []
    for n in vertices:
        p = rng.uniform(lo, hi, (n, 3))
        nrm = rng.normal(size=(n, 3))
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        t = median_time(lambda p=p, nrm=nrm: vol.irradiance(p, nrm), repeats=repeats)
        out.append(Figure(f"object_ambient_{n}_vertices", 1e3 * t, "ms"))
    return out


def _pyrender_scene(scene, l, Pd):
    """The same scene for pyrender: real surfaces and virtual objects as meshes, the scene camera
    (intrinsics), one directional light of irradiance ``Pd`` from ``l``."""
    import pyrender
    import trimesh

    ps = pyrender.Scene(ambient_light=[0.2, 0.2, 0.2], bg_color=[0, 0, 0, 0])
    meshes = [surface_mesh(s) for s in scene.surfaces]
    meshes += [virtual_mesh(v) for v in scene.virtual_objects]
    for m in meshes:
        tm = trimesh.Trimesh(m.vertices, m.faces, vertex_normals=m.normals, process=False)
        ps.add(pyrender.Mesh.from_trimesh(tm, smooth=m.normals is not None))
    cam = scene.camera
    ps.add(
        pyrender.IntrinsicsCamera(cam.fx, cam.fy, cam.cx, cam.cy, znear=0.05, zfar=500.0),
        pose=np.asarray(cam.world_from_camera),
    )
    l = np.asarray(l, dtype=np.float64) / np.linalg.norm(l)
    z = l  # pyrender's directional light shines along its −Z
    x = np.cross([0.0, 1.0, 0.0] if abs(z[1]) < 0.9 else [1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    ps.add(pyrender.DirectionalLight(intensity=float(np.mean(Pd))), pose=pose)
    return ps


def _sun_turns(l, lit):
    """Lightings whose sun turns 0.2° about the vertical each frame (every frame a sun move)."""
    k = 0
    while True:
        k += 1
        a = np.radians(0.2 * k)
        R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        yield dataclasses.replace(lit, l=R @ l)


def realtime_render(scene, off: Path, *, repeats: int = 30) -> list[Figure]:
    """Frames per second at the camera's resolution with shadows on: ours
    (:class:`ibl_dr.render.realtime.RealtimeRenderer`: render + float read-back + composite over
    the frame), per-vertex and per-pixel probe lookup, sun fixed and sun moving every frame
    (volumes rebuilt), against pyrender's own ``SHADOWS_DIRECTIONAL`` render of the same meshes
    (8-bit read-back), in the same GL context."""
    import pyrender

    vol, l = _capture_volume(scene, off)
    Pa, Pd = _PA, _PD
    w, h = scene.camera.resolution
    bg = np.full((h, w, 3), 0.2, np.float32)
    out = []
    with G.GLContext() as ctx:
        pr = pyrender.Renderer(w, h)
        ps = _pyrender_scene(scene, l, Pd)
        flags = pyrender.RenderFlags.SHADOWS_DIRECTIONAL | pyrender.RenderFlags.OFFSCREEN
        t_py = median_time(lambda: pr.render(ps, flags), repeats=repeats)
        pr.delete()
        n_tri = sum(len(n.mesh.primitives[0].indices) for n in ps.mesh_nodes)
        out.append(
            Figure("render_pyrender_shadows_fps", 1 / t_py, "fps", detail={"triangles": n_tri})
        )
        for lookup in ("vertex", "pixel"):
            r = RealtimeRenderer(scene, vol.layout, lookup=lookup, context=ctx)
            lit = Lighting(Pa=Pa, Pd=Pd, l=l, coeffs=vol.coeffs)

            def frame(r=r, lit=lit):
                composite(r.render(lit).layer, bg)

            t = median_time(frame, repeats=repeats)
            parts = r.render(lit).ms
            main = lookup == "vertex"
            out.append(
                Figure.held(
                    f"render_ours_{lookup}_fps",
                    1 / t,
                    "fps",
                    "≥ 30 fps",
                    1 / t >= 30,
                    held=main,
                    detail={"ms": 1e3 * t, "passes_ms": parts, "casters": r.caster_log},
                )
            )
            out.append(
                Figure.held(
                    f"render_ratio_{lookup}",
                    t_py / t,
                    "×",
                    "≥ 2× pyrender",
                    t_py / t >= 2,
                    held=main,
                )
            )
            if main:
                turn = _sun_turns(l, lit)

                def moving(r=r, turn=turn):
                    composite(r.render(next(turn)).layer, bg)

                t_m = median_time(moving, repeats=repeats)
                out.append(Figure("render_ours_vertex_sun_moving_fps", 1 / t_m, "fps"))
            r.close()
    return out


def run(*, quick: bool = False, scenes=("courtyard", "parking")) -> list[Figure]:
    """Every figure (``quick``: the courtyard only, fewer repeats)."""

    figs: list[Figure] = []
    for name in scenes[:1] if quick else scenes:
        scene = load_scene(ROOT / "scenes" / name)
        off = offline_maps(scene, quick=quick)
        for f in per_frame_update(scene, off, repeats=20 if quick else 50):
            figs.append(dataclasses.replace(f, name=f"{name}.{f.name}"))
        extra = object_ambient(scene, off, repeats=5 if quick else 20)
        extra += realtime_render(scene, off, repeats=10 if quick else 30)
        if not quick:
            extra += sun_move(scene, off) + wrapper_overhead(scene) + offline_figures(off)
        extra += sun_step(scene, off, switches=3 if quick else 6)
        extra += sequence_frame(scene, repeats=1 if quick else 3)
        figs += [dataclasses.replace(f, name=f"{name}.{f.name}") for f in extra]
    figs += env_relight(repeats=5 if quick else 20)
    return figs


def markdown(figs: list[Figure], *, command: str = "ibl-dr bench", seconds: float = 0.0) -> str:
    """The figures as a Markdown table, with the machine and the command."""

    L = [
        "# Benchmarks",
        "",
        f"`{command}` on {one_line()}" + (f" ({seconds / 60:.1f} min)." if seconds else "."),
        "Each figure: median of repeated runs after a warm-up; comparisons side by side in one "
        "process.",
        "",
        "| figure | value | goal | meets goal |",
        "|---|---|---|---|",
    ]
    for f in figs:
        ok = {True: "yes", False: "**no**", None: ""}[f.meets_goal]
        L.append(f"| {f.name} | {f.value:.4g} {f.unit} | {f.goal} | {ok} |")
    return "\n".join(L) + "\n"


def write(figs: list[Figure], out: Path, *, quick: bool, seconds: float) -> None:
    """``bench.json`` (machine + figures) and ``bench.md`` in ``out``, atomically."""

    out.mkdir(parents=True, exist_ok=True)
    cmd = "ibl-dr bench" + (" --quick" if quick else "")
    write_json_atomic(
        out / "bench.json",
        {"command": cmd, "machine": describe(), "figures": [f.to_json() for f in figs]},
    )
    write_text_atomic(out / "bench.md", markdown(figs, command=cmd, seconds=seconds))
    scaling_plot(figs, out / "bench_scaling.png")


def scaling_plot(figs: list[Figure], path: Path) -> None:
    """Log-log plot of the per-frame cost against the probe count (ours and the paper's) and
    of the object ambient against the vertex count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series: dict[str, list[tuple[int, float]]] = {}
    pats = {
        r"per_frame_update_ours_(\d+)_probes": "update, linear basis (vs probes)",
        r"per_frame_update_paper_(\d+)_probes": "update, relight + re-gather (vs probes)",
        r"object_ambient_(\d+)_vertices": "object ambient lookup (vs vertices)",
    }
    for f in figs:
        scene, _, short = f.name.rpartition(".")
        for pat, label in pats.items():
            m = re.fullmatch(pat, short)
            if m:
                series.setdefault(f"{scene}: {label}", []).append((int(m.group(1)), f.value))
    if not series:
        return
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for label, pts in sorted(series.items()):
        x, y = zip(*sorted(pts), strict=True)
        ax.loglog(x, y, "o-", label=label)
    ax.axhline(1.0, color="grey", ls="--", lw=1)
    ax.set_xlabel("probes or vertices")
    ax.set_ylabel("ms per frame")
    ax.legend(fontsize=6)
    ax.set_title(f"per-frame cost — {one_line()}", fontsize=7)
    fig.tight_layout()
    write_figure(path, fig)


def command(args) -> int:
    """``ibl-dr bench``: run the figures; print them (Markdown, or ``--json``), ``--out``: write."""
    t0 = time.perf_counter()
    figs = run(quick=args.quick)
    if args.out:
        write(figs, Path(args.out), quick=args.quick, seconds=time.perf_counter() - t0)
    if args.json:
        print(json.dumps([f.to_json() for f in figs], indent=1, allow_nan=False))
    else:
        print(markdown(figs))
    return 0
