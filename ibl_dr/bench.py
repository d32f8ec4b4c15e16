"""``ibl-dr bench``: per-stage timings, each the median of repeated runs after a warm-up, each
comparison run side by side in the same process, on the embedded scenes.

Every figure is a :class:`Figure` — ``name``, ``value``, ``unit``, ``goal`` (text),
``meets_goal`` (bool or None where the figure has no goal) — and the JSON output is the list of
them with the machine described. Figures so far:

- ``per_frame_update``: estimate ``Pa``, ``Pd`` from 500 samples of a frame (footprint means,
  :class:`ibl_dr.perframe.FrameEstimator`) + probe update, at 512, 4096 and 32768 probes — ours
  (linear basis, :meth:`ibl_dr.volume.IrradianceVolume.update`) against the paper's relight +
  re-gather of the same probes (:meth:`~ibl_dr.volume.IrradianceVolume.regather`); goal ≤ 1 ms
  at 4096 probes; ``probe_update_ratio``: the probe update alone, relight + re-gather over the
  linear basis, goal ≥ 100× at 4096 probes (the whole-frame ratio, with the estimate common to
  both, is reported beside it).
- ``env_relight``: :func:`ibl_dr.relight.relight` at 512×256, 1024×512 and 2048×1024 against a
  copy of the same bytes (the memory-bandwidth bound); goal ≤ 2× the copy.
- ``sun_move``: regeneration of the per-sun maps when the sun moved (env-map relight basis:
  footprint shadows, bounce basis, shaped-sky c; sample basis at the estimate's candidates).

The sun position of a frame is not part of the per-frame figure: replay computes the positions
of a whole sequence in one vectorised call.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Figure:
    name: str
    value: float
    unit: str
    goal: str = ""
    meets_goal: bool | None = None
    detail: dict = dataclasses.field(default_factory=dict)

    def to_json(self) -> dict:
        from ibl_dr.io import json_safe

        return json_safe(dataclasses.asdict(self))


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


def offline_maps(scene, *, quick: bool) -> Path:
    """An offline folder for ``scene``: ``results/offline/<name>`` when it holds a current run of
    this scene, else a quick-profile run cached in ``.cache/bench/<name>``."""
    from ibl_dr.offline_job import ensure_offline
    from ibl_dr.perframe import check_offline_dir

    d = ROOT / "results" / "offline" / scene.name
    try:
        check_offline_dir(scene, d)
        return d
    except (FileNotFoundError, ValueError):
        return ensure_offline(scene, ROOT / ".cache" / "bench" / scene.name, profile="quick")


def _grid_region(region, n: int):
    """The scene's probe region resampled to an ``n × n × n`` grid."""
    lo, hi = np.asarray(region.min_m), np.asarray(region.max_m)
    return dataclasses.replace(region, spacing_m=tuple((hi - lo) / (n - 1)))


def per_frame_update(scene, off: Path, *, probes=(512, 4096, 32768), repeats=50) -> list[Figure]:
    from ibl_dr import offline as O
    from ibl_dr import relight as RL
    from ibl_dr import volume as V
    from ibl_dr.frames import add_sensor_noise
    from ibl_dr.perframe import FrameEstimator

    fe = FrameEstimator(scene, off)
    sun = fe.sun_at(scene.capture.time)
    B, _ = fe.basis(sun.direction)
    Pa0, Pd0 = np.array([0.15, 0.24, 0.42]), np.array([1.48, 1.23, 0.93])
    value = (
        B.rho / np.pi * (B.c_shape * Pa0 + Pd0 * ((B.s * np.maximum(B.n_dot_l, 0))[:, None] + B.b))
    )
    I = np.zeros((*fe.hw, 3))
    flat = I.reshape(-1, 3)
    for k, px in enumerate(fe.groups.pixels):
        flat[px[px >= 0]] = value[k]
    I = add_sensor_noise(I, rel_sigma=0.01, seed=1)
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
            Figure(
                f"per_frame_update_ours_{P}_probes",
                1e3 * t_ours,
                "ms",
                "≤ 1 ms at 4096 probes" if at_goal else "",
                (t_ours <= 1e-3) if at_goal else None,
                {"estimate_ms": 1e3 * t_est, "probes": lay.n_probes, "M": lay.index.shape[1]},
            )
        )
        out.append(Figure(f"per_frame_update_paper_{P}_probes", 1e3 * t_paper, "ms"))
        out.append(Figure(f"per_frame_update_ratio_{P}_probes", t_paper / t_ours, "×"))
        out.append(
            Figure(
                f"probe_update_ratio_{P}_probes",
                t_regather / t_update,
                "×",
                "≥ 100× at 4096 probes (relight + re-gather vs linear basis)" if at_goal else "",
                (t_regather / t_update >= 100) if at_goal else None,
                {"update_ms": 1e3 * t_update, "relight_regather_ms": 1e3 * t_regather},
            )
        )
    return out


def env_relight(sizes=((256, 512), (512, 1024), (1024, 2048)), *, repeats=20) -> list[Figure]:
    from ibl_dr import relight as RL

    out = []
    rng = np.random.default_rng(0)
    Pa, Pd = np.array([0.15, 0.24, 0.42]), np.array([1.48, 1.23, 0.93])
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
        t_relight = median_time(
            lambda b=basis, o=buf: RL.relight(b, Pa, Pd, out=o), repeats=repeats
        )
        src = basis.a.copy()
        t_copy = median_time(lambda s=src, o=buf: np.copyto(o, s), repeats=repeats)
        out.append(Figure(f"env_relight_{W}x{H}", 1e3 * t_relight, "ms"))
        out.append(Figure(f"env_copy_{W}x{H}", 1e3 * t_copy, "ms"))
        out.append(
            Figure(
                f"env_relight_over_copy_{W}x{H}",
                t_relight / t_copy,
                "×",
                "≤ 2× a copy of the same bytes",
                t_relight / t_copy <= 2.0,
            )
        )
    return out


def sun_move(scene, off: Path) -> list[Figure]:
    from ibl_dr import relight as RL
    from ibl_dr.perframe import FrameEstimator
    from ibl_dr.sun import sun_position

    maps = RL.load_envmaps(off)
    rl = RL.SunRelighter(scene, maps)
    import pandas as pd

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


def run(*, quick: bool = False, scenes=("courtyard", "parking")) -> list[Figure]:
    """Every figure (``quick``: the courtyard only, fewer repeats)."""
    from ibl_dr.scene import load_scene

    figs: list[Figure] = []
    for name in scenes[:1] if quick else scenes:
        scene = load_scene(ROOT / "scenes" / name)
        off = offline_maps(scene, quick=quick)
        for f in per_frame_update(scene, off, repeats=20 if quick else 50):
            figs.append(dataclasses.replace(f, name=f"{name}.{f.name}"))
        if not quick:
            for f in sun_move(scene, off):
                figs.append(dataclasses.replace(f, name=f"{name}.{f.name}"))
    figs += env_relight(repeats=5 if quick else 20)
    return figs


def markdown(figs: list[Figure], *, command: str = "ibl-dr bench", seconds: float = 0.0) -> str:
    """The figures as a Markdown table, with the machine and the command."""
    from ibl_dr.machine import one_line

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
    from ibl_dr.io import write_json_atomic, write_text_atomic
    from ibl_dr.machine import describe

    out.mkdir(parents=True, exist_ok=True)
    cmd = "ibl-dr bench" + (" --quick" if quick else "")
    write_json_atomic(
        out / "bench.json",
        {"command": cmd, "machine": describe(), "figures": [f.to_json() for f in figs]},
    )
    write_text_atomic(out / "bench.md", markdown(figs, command=cmd, seconds=seconds))
