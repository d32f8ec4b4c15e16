"""Image sequences under changing light: the folder format, its reader, and a generator.

Format (``docs/SEQUENCE.md``), a folder ``SEQ``:

- ``sequence.json``: ``format`` (1), ``scene`` (name), ``camera`` (``resolution`` [W, H],
  ``vfov_deg``, ``world_from_camera`` 4×4), ``encoding`` (``"exr"``: linear radiance in the
  scene's unit; ``"png"``: 8-bit sRGB through a camera response ``v = sRGB(min(k·L, 1))`` with
  ``exposure`` ``k``), and what made it (``generator``);
- ``frames.csv``: ``index,file,time_utc`` — one row per frame, the file relative to ``SEQ``,
  the time ISO 8601 **with** a zone (``Z`` or ``+hh:mm``), strictly increasing;
- ``truth.csv`` (optional; the generator writes it): ``index,time_utc,l_x,l_y,l_z,sun_scale,
  sky_scale,Pa_r,Pa_g,Pa_b,Pd_r,Pd_g,Pd_b`` — the true lighting of each frame, ``Pa``/``Pd`` in
  the frames' unit (``exposure``·W·m⁻² for PNG frames);
- the frames (``frames/000000.exr`` …).

The generator (:func:`generate`) makes a day at the scene's site: frame times between two
clock times, the sun path from the sun model (:func:`ibl_dr.scene.sun.sun_position`), sun and sky
intensities from real weather (:mod:`ibl_dr.scene.weather`: the clearness of a pvlib TMY3 day),
frames path-traced by Mitsuba (``sunsky`` with ``sun_scale``/``sky_scale``), 1 % sensor noise
and optionally the 8-bit camera response. Frames are independent tasks: serially, or on a Dask
distributed cluster (``workers`` local processes, or an existing ``scheduler``), with the same
result either way (each frame's sampler and noise seeds are its index).
"""

from __future__ import annotations

import csv
import functools
import io
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ibl_dr.core.exr import write_exr
from ibl_dr.core.io import write_json_atomic, write_png, write_text_atomic
from ibl_dr.evaluate.frames import add_sensor_noise, render_frame, true_lighting
from ibl_dr.evaluate.skies import sky_state
from ibl_dr.perframe.frame_io import read_frame
from ibl_dr.scene import weather as WX
from ibl_dr.scene.spec import load_scene
from ibl_dr.scene.sun import parse_time, sun_position

FORMAT = 1
TRUTH_COLUMNS = ["index", "time_utc", "l_x", "l_y", "l_z", "sun_scale", "sky_scale",
                 "Pa_r", "Pa_g", "Pa_b", "Pd_r", "Pd_g", "Pd_b"]  # fmt: skip


# --------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class FrameEntry:
    """One row of ``frames.csv``: ``index``, ``path`` (absolute), ``time`` (UTC)."""

    index: int
    path: Path
    time: pd.Timestamp


@dataclass(frozen=True)
class Sequence:
    """A sequence folder read by :func:`read_sequence`: ``root``, ``meta`` (``sequence.json``),
    ``frames`` (:class:`FrameEntry`, in time order), ``truth`` (index → the row's floats, empty
    when there is no ``truth.csv``)."""

    root: Path
    meta: dict
    frames: tuple[FrameEntry, ...]
    truth: dict

    @property
    def encoding(self) -> str:
        return self.meta["encoding"]

    @property
    def resolution(self) -> tuple[int, int]:
        w, h = self.meta["camera"]["resolution"]
        return int(w), int(h)

    def __len__(self) -> int:
        return len(self.frames)


def _parse_utc(text: str, where: str) -> pd.Timestamp:
    if not text or not text.strip():
        raise ValueError(f"{where}: time_utc is missing")
    try:
        t = pd.Timestamp(text.strip())
    except ValueError as exc:
        raise ValueError(f"{where}: time_utc {text!r} is not an ISO 8601 date-time") from exc
    if t is pd.NaT or pd.isna(t):
        raise ValueError(f"{where}: time_utc {text!r} is not a valid time")
    if t.tzinfo is None:
        raise ValueError(
            f"{where}: time_utc {text!r} has no time zone; write it as UTC, e.g. "
            f"{t.isoformat()}Z or {t.isoformat()}+00:00"
        )
    return t.tz_convert("UTC")


def read_sequence(path, *, scene=None) -> Sequence:
    """Read and check a sequence folder (module docstring). Errors name the file and row:
    a missing ``sequence.json`` / ``frames.csv``, an unknown format, a missing column, a
    missing or zone-less time, times not strictly increasing, a camera unlike ``scene``'s
    (resolution, field of view, pose). Frame files are not opened here (a frame that is
    missing or unreadable is a per-frame problem, reported by the replay)."""
    root = Path(path)
    meta_f = root / "sequence.json"
    if not meta_f.is_file():
        raise FileNotFoundError(f"{meta_f}: missing; not a sequence folder")
    try:
        meta = json.loads(meta_f.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{meta_f}: not valid JSON ({exc})") from exc
    if meta.get("format") != FORMAT:
        raise ValueError(f"{meta_f}: format {meta.get('format')!r}, this reader knows {FORMAT}")
    for key in ("camera", "encoding"):
        if key not in meta:
            raise ValueError(f"{meta_f}: missing key {key!r}")
    if meta["encoding"] not in ("exr", "png"):
        raise ValueError(f"{meta_f}: encoding must be 'exr' or 'png', got {meta['encoding']!r}")
    if meta["encoding"] == "png" and not (
        isinstance(meta.get("exposure"), (int, float)) and meta["exposure"] > 0
    ):
        raise ValueError(f"{meta_f}: a png sequence needs its exposure (> 0)")
    if scene is not None:
        _check_camera(meta_f, meta["camera"], scene)
    frames_f = root / "frames.csv"
    if not frames_f.is_file():
        raise FileNotFoundError(f"{frames_f}: missing; a sequence lists its frames there")
    frames = []
    with open(frames_f, newline="") as f:
        rd = csv.DictReader(f)
        missing = {"index", "file", "time_utc"} - set(rd.fieldnames or [])
        if missing:
            raise ValueError(f"{frames_f}: missing columns {sorted(missing)}")
        for n, row in enumerate(rd, start=2):
            where = f"{frames_f}, line {n}"
            t = _parse_utc(row["time_utc"], where)
            if frames and t <= frames[-1].time:
                raise ValueError(
                    f"{where}: time_utc {row['time_utc']} is not after the previous frame's "
                    f"({frames[-1].time.isoformat()}); frames must be in increasing time order"
                )
            if not row["file"]:
                raise ValueError(f"{where}: file is missing")
            try:
                index = int(row["index"])
            except ValueError as exc:
                raise ValueError(f"{where}: index {row['index']!r} is not an integer") from exc
            frames.append(FrameEntry(index, root / row["file"], t))
    if not frames:
        raise ValueError(f"{frames_f}: no frames")
    seen = set()
    for e in frames:
        if e.index in seen:
            raise ValueError(f"{frames_f}: index {e.index} appears twice")
        seen.add(e.index)
    return Sequence(root, meta, tuple(frames), _read_truth(root / "truth.csv"))


def _read_truth(truth_f: Path) -> dict:
    """``truth.csv`` (optional) as index → row of floats; errors name the file and line."""
    truth = {}
    if not truth_f.is_file():
        return truth
    with open(truth_f, newline="") as f:
        rd = csv.DictReader(f)
        missing = set(TRUTH_COLUMNS) - set(rd.fieldnames or [])
        if missing:
            raise ValueError(f"{truth_f}: missing columns {sorted(missing)}")
        for n, row in enumerate(rd, start=2):
            try:
                k = int(row["index"])
                vals = {c: float(row[c]) for c in TRUTH_COLUMNS[2:]}
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{truth_f}, line {n}: {exc}") from exc
            if not all(math.isfinite(v) for v in vals.values()):
                raise ValueError(f"{truth_f}, line {n}: a value is not finite")
            truth[k] = vals
    return truth


def _check_camera(where: Path, cam: dict, scene) -> None:
    c = scene.camera
    if tuple(cam.get("resolution", ())) != tuple(c.resolution):
        raise ValueError(
            f"{where}: camera resolution {cam.get('resolution')} differs from scene "
            f"{scene.name!r}'s {list(c.resolution)}"
        )
    W = np.asarray(cam.get("world_from_camera", np.full((4, 4), np.nan)), dtype=np.float64)
    if W.shape != (4, 4) or not np.allclose(W, c.world_from_camera, atol=1e-6):
        raise ValueError(f"{where}: camera pose differs from scene {scene.name!r}'s camera")
    if not math.isclose(float(cam.get("vfov_deg", np.nan)), float(c.vfov_deg), abs_tol=1e-6):
        raise ValueError(
            f"{where}: camera vfov_deg {cam.get('vfov_deg')} differs from scene "
            f"{scene.name!r}'s {c.vfov_deg}"
        )


def truth_of(seq: Sequence, index: int) -> dict | None:
    """``{"Pa": (3,), "Pd": (3,), "l": (3,), "sun_scale", "sky_scale"}`` of frame ``index``
    from ``truth.csv`` (the frames' unit), or None."""
    f = seq.truth.get(int(index))
    if f is None:
        return None
    return {
        "Pa": np.array([f["Pa_r"], f["Pa_g"], f["Pa_b"]]),
        "Pd": np.array([f["Pd_r"], f["Pd_g"], f["Pd_b"]]),
        "l": np.array([f["l_x"], f["l_y"], f["l_z"]]),
        "sun_scale": f["sun_scale"],
        "sky_scale": f["sky_scale"],
    }


def read_or_error(entry: FrameEntry, expect_hw=None):
    """The :class:`~ibl_dr.perframe.frame_io.Frame` of ``entry``, or the exception that stopped it
    (a missing, unreadable or wrong-size file: a per-frame problem the caller reports)."""

    try:
        return read_frame(entry.path, expect_hw=expect_hw)
    except (OSError, ValueError) as exc:
        return exc


def iter_frames(seq: Sequence, *, expect_hw=None) -> Iterator[tuple[FrameEntry, object]]:
    """``(entry, Frame or the exception that stopped it)`` for each frame, read one at a time
    (streamed: a sequence of any length holds one frame in memory)."""
    for e in seq.frames:
        yield e, read_or_error(e, expect_hw)


# --------------------------------------------------------------------------- generating


@dataclass(frozen=True)
class FrameSpec:
    """What the generator renders for one frame: ``index``, ``time`` (UTC), the ``state``
    (:class:`ibl_dr.evaluate.frames.SkyState`)."""

    index: int
    time: pd.Timestamp
    state: object


def plan_day(scene, *, date=None, start="09:00", end="18:00", frames=24, weather=None,
             day=None) -> tuple[list[FrameSpec], dict]:  # fmt: skip
    """The frames of a day at ``scene``'s site (module docstring): ``frames`` times evenly from
    ``start`` to ``end`` local clock time on ``date`` (default the capture's date); the sun from
    the sun model; ``sun_scale``/``sky_scale`` from the clearness of TMY3 ``weather`` (default
    pvlib's Sand Point file) on solar day ``day`` (default :func:`ibl_dr.scene.weather.
    passing_cloud_day`). Returns the specs and a description for ``sequence.json``. Frames with
    the sun below the horizon are refused (the generator makes daylight sequences)."""

    if int(frames) < 1:
        raise ValueError(f"frames must be ≥ 1, got {frames}")
    date = date or scene.capture.time.date().isoformat()
    t0 = parse_time(f"{date}T{start}", scene.site)
    t1 = parse_time(f"{date}T{end}", scene.site)
    if t1 < t0 or (t1 == t0 and frames > 1):
        raise ValueError(f"end {end} must be after start {start}")
    times = pd.DatetimeIndex([t0 + (t1 - t0) * (k / max(frames - 1, 1)) for k in range(frames)])
    c = WX.clearness(weather or WX.PVLIB_TMY[0])
    day = int(day) if day is not None else WX.passing_cloud_day(c)
    kb, kd = WX.scales_at(c, day, times, scene.site.longitude_deg)
    specs = []
    for k, (t, b, d) in enumerate(zip(times, kb, kd, strict=True)):
        sp = sun_position(scene.site, t)
        if not sp.above_horizon:
            raise ValueError(f"frame {k} at {t.isoformat()}: the sun is below the horizon")
        state = sky_state(scene, sp.direction, sun_scale=float(b), sky_scale=float(d))
        specs.append(FrameSpec(k, t, state))
    desc = {"weather_file": c.file.name, "weather_site": c.name, "weather_day_of_year": day,
            "date": date, "start": start, "end": end, "frames": int(frames)}  # fmt: skip
    return specs, desc


def render_task(scene_path: str, spec: FrameSpec, *, spp: int, encoding: str, exposure: float,
                out_dir: str) -> dict:  # fmt: skip
    """Render, add noise to and write one frame (atomically); return its ``frames.csv`` and
    ``truth.csv`` rows. Runs anywhere (a Dask worker): it loads the scene itself."""

    scene = load_scene(scene_path)
    I = render_frame(scene, spec.state, spp=spp, seed=spec.index)
    I = add_sensor_noise(I, rel_sigma=0.01, seed=10_000 + spec.index)
    name = f"frames/{spec.index:06d}.{encoding}"
    out = Path(out_dir) / name
    out.parent.mkdir(parents=True, exist_ok=True)
    scale = 1.0
    if encoding == "exr":
        write_exr(out, I.astype(np.float32), compression="none")  # read every replayed frame
    else:
        write_png(out, srgb8(I, exposure))
        scale = exposure
    truth = true_lighting(spec.state)
    l = np.asarray(spec.state.l)
    return {
        "frame": {"index": spec.index, "file": name, "time_utc": _iso(spec.time)},
        "truth": dict(
            zip(
                TRUTH_COLUMNS,
                [
                    spec.index,
                    _iso(spec.time),
                    *l,
                    spec.state.sun_scale,
                    spec.state.sky_scale,
                    *(scale * truth["Pa"]),
                    *(scale * truth["Pd"]),
                ],
                strict=True,
            )
        ),
    }


def srgb8(I: np.ndarray, exposure: float) -> np.ndarray:
    """The 8-bit camera response: ``round(255·sRGB(clip(k·I, 0, 1)))`` (colour-science's sRGB
    encoding), uint8 ``(H, W, 3)``."""
    import colour

    v = colour.cctf_encoding(np.clip(exposure * I, 0.0, 1.0), function="sRGB")
    return np.round(255.0 * v).astype(np.uint8)


def _iso(t: pd.Timestamp) -> str:
    return t.tz_convert("UTC").strftime("%Y-%m-%dT%H:%M:%S.%fZ").replace(".000000Z", "Z")


def png_exposure(specs: list[FrameSpec], scene) -> float:
    """The sequence's fixed exposure for 8-bit frames: a white horizontal surface under the
    brightest frame's light (``Pa + Pd·sin(elevation)``)/π maps to 1, so lit surfaces of
    albedo ≲ 1 stay below clipping and the sun-lit frames keep their range."""

    best = 0.0
    for s in specs:
        t = true_lighting(s.state)
        E = t["Pa"] + t["Pd"] * max(float(s.state.l[1]), 0.0)
        best = max(best, float(np.max(E)) / np.pi)
    return 1.0 / best if best > 0 else 1.0


def _client(workers, scheduler):
    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler), None
    cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                           dashboard_address=None)  # fmt: skip
    try:
        return Client(cluster), cluster
    except BaseException:
        cluster.close()
        raise


def run_tasks(fn, items, *, workers=None, scheduler=None, progress=True, desc="frames", **kw):
    """``[fn(item, **kw) for item in items]`` in order: serially, or as Dask tasks on
    ``workers`` local processes or the cluster at ``scheduler`` (``tcp://HOST:PORT``)."""
    from tqdm import tqdm

    if not workers and not scheduler:
        return [fn(it, **kw) for it in tqdm(items, disable=not progress, desc=desc)]
    from distributed import as_completed

    client, cluster = _client(workers, scheduler)
    try:
        task = functools.partial(fn, **kw)  # kw for fn, never for submit
        futs = [client.submit(task, it, pure=False) for it in items]
        bar = tqdm(total=len(futs), disable=not progress, desc=desc)
        for _ in as_completed(futs):
            bar.update()
        bar.close()
        return client.gather(futs)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _frame_task(spec, *, scene_path, **kw):
    return render_task(scene_path, spec, **kw)


def generate(scene_path, out, *, date=None, start="09:00", end="18:00", frames=24, weather=None,
             day=None, spp=64, encoding="exr", workers=None, scheduler=None,
             progress=True) -> Sequence:  # fmt: skip
    """Generate a sequence folder ``out`` for the scene at ``scene_path`` (module docstring);
    returns it as read back by :func:`read_sequence`."""

    if encoding not in ("exr", "png"):
        raise ValueError(f"encoding must be 'exr' or 'png', got {encoding!r}")
    if int(spp) < 1:
        raise ValueError(f"spp must be ≥ 1, got {spp}")
    scene = load_scene(scene_path)
    specs, desc = plan_day(scene, date=date, start=start, end=end, frames=frames,
                           weather=weather, day=day)  # fmt: skip
    exposure = png_exposure(specs, scene) if encoding == "png" else None
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sequence.json").unlink(missing_ok=True)  # the folder is incomplete until the end
    rows = run_tasks(
        _frame_task, specs, workers=workers, scheduler=scheduler, progress=progress,
        scene_path=str(Path(scene_path).resolve()), spp=int(spp), encoding=encoding,
        exposure=exposure or 1.0, out_dir=str(out.resolve()),
    )  # fmt: skip
    c = scene.camera
    meta = {
        "format": FORMAT,
        "scene": scene.name,
        "camera": {
            "resolution": list(c.resolution),
            "vfov_deg": float(c.vfov_deg),
            "world_from_camera": np.asarray(c.world_from_camera).tolist(),
        },
        "encoding": encoding,
        "exposure": exposure,
        "unit": "W m^-2 sr^-1 (Mitsuba sunsky)"
        if encoding == "exr"
        else "exposure × W m^-2 sr^-1, through the sRGB response, clipped at 1",
        "generator": {
            **desc,
            "spp": int(spp),
            "sensor_noise_rel_sigma": 0.01,
            "seeds": "sampler: frame index; noise: 10000 + index",
        },
    }
    lost = [r["frame"]["file"] for r in rows if not (out / r["frame"]["file"]).is_file()]
    if lost:
        raise FileNotFoundError(
            f"{out}: {len(lost)} frames the workers wrote are not here (first {lost[0]}); with "
            f"--scheduler, {out.resolve()} must be on a filesystem the workers share"
        )
    frame_cols = ["index", "file", "time_utc"]
    write_text_atomic(out / "frames.csv", _csv([r["frame"] for r in rows], frame_cols))
    write_text_atomic(out / "truth.csv", _csv([r["truth"] for r in rows], TRUTH_COLUMNS))
    write_json_atomic(out / "sequence.json", meta)  # last: its presence marks a complete folder
    return read_sequence(out, scene=scene)


def _csv(rows: list[dict], cols: list[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (repr(float(v)) if isinstance(v, (float, np.floating)) else v)
                    for k, v in r.items()})  # fmt: skip
    return buf.getvalue()
