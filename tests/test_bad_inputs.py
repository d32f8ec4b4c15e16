"""The bad-input corpus (grows with the pipeline): each case makes one bad input in a temporary
folder, runs one ``ibl-dr`` entry point in-process, and checks the documented outcome — a clear
error (exit status 2, one line on stderr naming the file, key or shape, no traceback) or a
correct fallback (exit 0 and the documented, finite result).

Other bad-input tests live beside their modules (``test_scene.py``, ``test_io.py``,
``test_frame_estimate.py``, ``test_estimate.py``); this file is the cross-entry-point table."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from ibl_dr.cli.main import main
from ibl_dr.core.exr import read_exr, write_exr
from ibl_dr.offline import transport as O
from ibl_dr.scene.spec import load_scene

ROOT = Path(__file__).resolve().parents[1]
HDRI = ROOT / "tests" / "data" / "hdri"


@dataclass(frozen=True)
class Case:
    """``make(tmp) -> argv`` (``make(tmp, offline)`` with ``offline``: the quick offline maps of
    the parking scene); ``expect``: ``"error"`` (status 2 naming ``names``) or ``"fallback"``
    (status 0; ``check(stdout, tmp)`` asserts the documented result)."""

    id: str
    entry: str
    make: object
    expect: str
    names: tuple[str, ...] = ()
    check: object = None
    offline: bool = False


def _sequence(tmp: Path, times, *, camera=None) -> Path:
    """A parking sequence folder with one row per time in ``times`` (its frame files are not
    read: the folder is refused first)."""

    c = load_scene(ROOT / "scenes" / "parking").camera
    d = tmp / "seq"
    d.mkdir()
    cam = camera or {"resolution": list(c.resolution), "vfov_deg": c.vfov_deg,
                     "world_from_camera": np.asarray(c.world_from_camera).tolist()}  # fmt: skip
    meta = {"format": 1, "scene": "parking", "encoding": "exr", "camera": cam}
    (d / "sequence.json").write_text(json.dumps(meta))
    rows = "".join(f"{k},frames/{k:06d}.exr,{t}\n" for k, t in enumerate(times))
    (d / "frames.csv").write_text("index,file,time_utc\n" + rows)
    return d


def _replay_argv(t: Path, seq: Path) -> list[str]:
    return ["replay", "scenes/parking", str(seq), "--out", str(t / "out")]


def _scene_copy(tmp: Path, edit=None) -> Path:
    """A copy of ``scenes/parking``'s scene.toml (+ its files), ``edit(text) -> text`` (which
    must change it: an edit that no longer applies would test nothing)."""
    src = ROOT / "scenes" / "parking"
    dst = tmp / "parking"
    shutil.copytree(src, dst)
    if edit:
        f = dst / "scene.toml"
        text = f.read_text()
        edited = edit(text)
        assert edited != text, "the case's edit of scene.toml did not apply"
        f.write_text(edited)
    return dst


def _edit(old: str, new: str):
    return lambda s: s.replace(old, new)


#: Drop the first surface's albedo_truth (the parking's tarmac).
_NO_TRUTH = _edit(
    'albedo_truth = { texture = "textures/tarmac.png", texture_size_m = [1.0, 1.0] }\n', ""
)


def _LATE_STATE(text: str) -> str:
    return text + '[[evaluate.states]]\nlabel = "late"\ntime = "23:40"\n'


def _evaluate_argv(t: Path, edit) -> list[str]:
    return ["evaluate", str(_scene_copy(t, edit)), "--out", str(t / "ev")]


def _depth_only_exr(t: Path) -> Path:
    import OpenEXR

    h = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage, "name": "d"}
    part = OpenEXR.Part(h, {"Z": OpenEXR.Channel(np.ones((8, 16), np.float32))})
    h2 = dict(h, name="e")
    OpenEXR.File(
        [part, OpenEXR.Part(h2, {"Y": OpenEXR.Channel(np.ones((8, 16), np.float32))})]
    ).write(str(t / "depth.exr"))
    return t / "depth.exr"


def _offline_argv(scene: Path, t: Path, *extra: str) -> list[str]:
    return ["offline", str(scene), "--out", str(t / "off"), "--quick", "--quiet", *extra]


def _capture_copy(tmp: Path, change) -> Path:
    """The parking scene with its capture replaced by ``change(L, g)`` (``L`` ``(H, W, 3)``
    float64, ``g`` its env-map g-buffer)."""

    d = _scene_copy(tmp)
    scene = load_scene(d)
    L = read_exr(scene.capture.file).astype(np.float64)
    g = O.envmap_gbuffer(scene, height=L.shape[0], width=L.shape[1])
    write_exr(scene.capture.file, change(L, g).astype(np.float32))
    return d


def _surface(g, name: str) -> np.ndarray:
    return g.surface_id == g.surface_names.index(name)


def _black_and_too_bright(L, g):
    """The low wall black (albedo 0) and the building 8× brighter than its brick (> 1)."""
    L = L.copy()
    L[_surface(g, "low_wall")] = 0.0
    L[_surface(g, "building")] *= 8.0
    return L


def _capture_nan_exr(tmp: Path) -> Path:
    import OpenEXR

    d = _scene_copy(tmp)
    a = read_exr(d / "capture.exr").astype(np.float32)
    a[10, 20, 0] = np.nan
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION}, {"RGB": a}).write(str(d / "capture.exr"))
    return d


def _albedo_0_and_1(out: str, t: Path) -> bool:
    """The documented result: finite maps, ρ in [0, 1]; ρ = 0 inside the black wall, ρ = 1
    (clamped, and counted) on the building; the naive division's unreliable texels counted."""

    inv = json.loads(out)["albedo"]["inverse_gi"]
    rho = read_exr(t / "off" / "albedo_inverse_gi.exr", negative="keep")
    scene = load_scene(t / "parking")
    g = O.envmap_gbuffer(scene, height=rho.shape[0], width=rho.shape[1])
    inner = O.non_edge_mask(np.where(g.sky, -1, g.surface_id))
    wall, building = _surface(g, "low_wall") & inner, _surface(g, "building") & inner
    return (
        np.all(np.isfinite(rho))
        and rho.min() >= 0.0
        and rho.max() <= 1.0
        and wall.sum() > 20
        and rho[wall].max() < 0.01
        and np.mean(rho[building] == 1.0) > 0.9
        and inv["clipped_at_1_texels"] >= building.sum()
        and "unreliable_texels" in json.loads(out)["albedo"]["naive"]
    )


def _model_frame(tmp: Path, off: Path, *, sun: bool, shadows: bool, name: str) -> Path:
    """A parking frame made from the offline camera maps at the capture's ``Pa``, ``Pd``:
    ``ρ/π·(c·Pa + Pd·(s·max(n·l, 0) + b))``; ``sun=False``: the sky alone (every pixel in
    shadow); ``shadows=False``: ``s = 1`` everywhere (no shadow where the model casts one)."""

    rep = json.loads((off / "offline.json").read_text())
    Pa, Pd = np.array(rep["sky"]["Pa"]), np.array(rep["sun"]["Pd"])
    l = np.array(rep["sun"]["model_direction"])

    def m(f):
        return read_exr(off / f, negative="keep").astype(np.float64)

    rho, c, n, b = (m(f"camera_{k}.exr") for k in ("albedo", "sky_weight_shape", "normal",
                                                   "sun_bounce"))  # fmt: skip
    s = m("camera_shadow_fractional.exr") if shadows else np.ones(rho.shape[:2])
    s = s[..., 0] if s.ndim == 3 else s
    direct = (s * np.maximum(n @ l, 0.0))[..., None] + b
    I = rho / np.pi * (c * Pa + (Pd * direct if sun else 0.0))
    f = tmp / name
    write_exr(f, I.astype(np.float32))
    (tmp / "Pa.json").write_text(json.dumps(Pa.tolist()))  # the frame's truth, for the check
    return f


def _estimate_argv(frame: Path, off: Path, *extra: str) -> list[str]:
    return ["estimate", "scenes/parking", str(frame), "--offline", str(off), "--json", *extra]


def _frame_Pa(t: Path) -> np.ndarray:
    return np.array(json.loads((t / "Pa.json").read_text()))


#: A time at which the parking site's sun is within 1e−7° of the horizon (true elevation, above
#: it by bisection with pvlib; a later pvlib may put it just below: the outcome is the same)
AT_HORIZON = "2026-10-15T16:11:29.142476Z"


#: OBJ bodies for the mesh cases: a tetrahedron, plus a duplicate and a degenerate face
_TETRA = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 3 1 4\n"
_OBJ = {
    "empty.obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\n",
    "flat.obj": "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n",
    "messy.obj": _TETRA + "f 1 3 2\nf 1 1 2\n",
}


def _scene_with_mesh(tmp: Path, name: str) -> Path:
    """The parking scene with its virtual object's mesh replaced by ``_OBJ[name]`` (or by a
    file of that name, for the unsupported-format case)."""
    d = _scene_copy(tmp, lambda s: s.replace('mesh = "models/suzi.glb"', f'mesh = "models/{name}"'))
    (d / "models" / name).write_text(_OBJ.get(name, "not a mesh"))
    return d


def _info(out: str) -> dict:
    return json.loads(out)["virtual_objects"][0]


def _frame_exr(tmp: Path, shape, value=0.1, name="frame.exr") -> Path:
    f = tmp / name
    write_exr(f, np.full(shape, value, np.float32))
    return f


def _png(tmp: Path, a: np.ndarray, name: str) -> Path:
    import imageio.v3 as iio

    f = tmp / name
    iio.imwrite(f, a)
    return f


def _nan_exr(tmp: Path) -> Path:
    a = np.ones((16, 32, 3), np.float32)
    a[3, 4, 1] = np.nan
    f = tmp / "nan.exr"
    import OpenEXR

    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION}, {"RGB": a}).write(str(f))
    return f


def _nan_inf_frame(tmp: Path) -> Path:
    import OpenEXR

    a = np.full((480, 640, 3), 0.05, np.float32)
    a[10, 10, 0], a[20, 20, 1] = np.nan, np.inf
    f = tmp / "naninf.exr"
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION}, {"RGB": a}).write(str(f))
    return f


def _truncated_exr(tmp: Path) -> Path:
    good = _frame_exr(tmp, (16, 32, 3), name="good.exr")
    f = tmp / "truncated.exr"
    f.write_bytes(good.read_bytes()[:200])
    return f


CASES = [
    # ---- scene loading (ibl-dr info)
    Case(
        "scene: unknown key",
        "info",
        lambda t: [
            "info",
            str(_scene_copy(t, lambda s: s.replace("[site]", "[site]\nlatitud = 1"))),
        ],
        "error",
        ("scene.toml", "latitud"),
    ),
    Case(
        "scene: probe spacing ≤ 0 (wrong units)",
        "info",
        lambda t: [
            "info",
            str(_scene_copy(t, lambda s: s.replace("spacing_m = 0.25", "spacing_m = -0.25"))),
        ],
        "error",
        ("scene.toml", "spacing_m"),
    ),
    Case(
        "scene: TOML syntax error",
        "info",
        lambda t: ["info", str(_scene_copy(t, lambda s: s + "\n[[surfaces]\n"))],
        "error",
        ("scene.toml",),
    ),
    Case(
        "scene: no such folder",
        "info",
        lambda t: ["info", str(t / "nowhere")],
        "error",
        ("nowhere",),
    ),
    Case(
        "scene: capture file missing",
        "info",
        lambda t: ["info", str(_scene_copy(t, lambda s: s.replace("capture.exr", "gone.exr")))],
        "error",
        ("gone.exr",),
    ),
    # ---- HDR env maps (ibl-dr sun)
    Case(
        "EXR: truncated", "sun", lambda t: ["sun", str(_truncated_exr(t))], "error", ("truncated",)
    ),
    Case("EXR: NaN pixel", "sun", lambda t: ["sun", str(_nan_exr(t))], "error", ("nan.exr",)),
    Case(
        "EXR: wrong aspect (3:1)",
        "sun",
        lambda t: ["sun", str(_frame_exr(t, (16, 48, 3), name="wide.exr"))],
        "error",
        ("wide.exr",),
    ),
    Case(
        "HDR required, 8-bit PNG given",
        "sun",
        lambda t: ["sun", str(_png(t, np.full((16, 32, 3), 200, np.uint8), "ldr.png"))],
        "error",
        ("ldr.png", "8-bit", "HDR"),
    ),
    Case("EXR: missing file", "sun", lambda t: ["sun", str(t / "no.exr")], "error", ("no.exr",)),
    Case(
        "HDRI with a clipped sun (park.exr): documented fallback",
        "sun",
        lambda t: ["sun", str(HDRI / "park.exr"), "--json"],
        "fallback",
        check=lambda out, t: json.loads(out)["clipped"] is True,
    ),
    # ---- sun model (ibl-dr solar)
    Case(
        "solar: latitude out of range",
        "solar",
        lambda t: ["solar", "--lat", "95", "--lon", "9.9", "--time", "2026-06-21T12:00+02:00"],
        "error",
        ("latitude",),
    ),
    Case(
        "solar: unreadable time",
        "solar",
        lambda t: ["solar", "--lat", "57", "--lon", "9.9", "--time", "noon-ish"],
        "error",
        ("noon-ish",),
    ),
    Case(
        "solar: polar night (sun below the horizon at noon): no direction",
        "solar",
        lambda t: ["solar", "--lat", "80", "--lon", "0", "--time", "2026-12-21T12:00+00:00"],
        "fallback",
        check=lambda out, t: json.loads(out)["direction"] is None,
    ),
    # ---- per-frame estimate (ibl-dr estimate): input errors found before the offline maps
    Case(
        "frame: wrong size",
        "estimate",
        lambda t: ["estimate", "scenes/parking", str(_frame_exr(t, (48, 64, 3), name="s.exr"))],
        "error",
        ("s.exr", "640×480"),
    ),
    Case(
        "frame: grey 8-bit PNG",
        "estimate",
        lambda t: [
            "estimate",
            "scenes/parking",
            str(_png(t, np.full((480, 640), 90, np.uint8), "grey.png")),
        ],
        "error",
        ("grey.png", "grey"),
    ),
    Case(
        "frame: unknown format",
        "estimate",
        lambda t: ["estimate", "scenes/parking", str(_frame_exr(t, (4, 4, 3), name="f.tif"))],
        "error",
        ("f.tif",),
    ),
    Case(
        "frame: corrupt PNG",
        "estimate",
        lambda t: ["estimate", "scenes/parking", str(_bytes(t, "bad.png", b"\x89PNG\r\n junk"))],
        "error",
        ("bad.png",),
    ),
    Case(
        "frame: offline maps missing",
        "estimate",
        lambda t: [
            "estimate",
            "scenes/parking",
            str(_frame_exr(t, (480, 640, 3))),
            "--offline",
            str(t / "no_offline"),
        ],
        "error",
        ("no_offline", "ibl-dr offline"),
    ),
    Case(
        "frame: unreadable --time",
        "estimate",
        lambda t: [
            "estimate",
            "scenes/parking",
            str(_frame_exr(t, (480, 640, 3))),
            "--time",
            "yesterday",
        ],
        "error",
        ("yesterday",),
    ),
    # ---- evaluation (ibl-dr evaluate)
    Case(
        "evaluate: a surface without albedo_truth",
        "evaluate",
        lambda t: _evaluate_argv(t, _NO_TRUTH),
        "error",
        ("scene.toml", "albedo_truth", "tarmac"),
    ),
    Case(
        "evaluate: an [[evaluate.states]] entry with the sun below the horizon",
        "evaluate",
        lambda t: _evaluate_argv(t, _LATE_STATE),
        "error",
        ("scene.toml", "evaluate.states[0].time", "below the horizon"),
    ),
    Case(
        "evaluate: a real-sky capture.truth without its sky file",
        "evaluate",
        lambda t: _evaluate_argv(t, _edit('sky = "sunsky"', 'sky = "hdri"\nheading_deg = 10.0')),
        "error",
        ("scene.toml", "capture.truth.file", "missing"),
    ),
    Case(
        "evaluate: an unknown sky kind in capture.truth",
        "evaluate",
        lambda t: _evaluate_argv(t, _edit('sky = "sunsky"', 'sky = "clouds"')),
        "error",
        ("capture.truth.sky", "clouds"),
    ),
    Case(
        "study: a surface without albedo_truth",
        "study",
        lambda t: ["study", "--scene", str(_scene_copy(t, _NO_TRUTH)), "--out", str(t / "st")],
        "error",
        ("scene.toml", "albedo_truth", "tarmac"),
    ),
    # ---- a user's own capture (ibl-dr init, the capture's heading and layers)
    Case(
        "init: a capture time at night",
        "init",
        lambda t: [
            "init",
            str(t / "new"),
            "--capture",
            "scenes/parking/capture.exr",
            "--model",
            "scenes/parking/models/bunny.glb",
            "--site",
            "57.05,9.92",
            "--time",
            "2026-06-21T23:50:00",
            "--timezone",
            "Europe/Copenhagen",
        ],
        "error",
        ("--time", "below the horizon", "--timezone"),
    ),
    Case(
        "capture: a multi-part EXR with no RGB layer",
        "sun",
        lambda t: ["sun", str(_depth_only_exr(t))],
        "error",
        ("depth.exr", "no RGB layer", "part 0: Z"),
    ),
    Case(
        "capture: a heading the capture's sun contradicts",
        "offline",
        lambda t: _offline_argv(
            _scene_copy(t, _edit("[capture]\n", "[capture]\nnorth_deg = 30\n")), t
        ),
        "error",
        ("scene.toml", "north_deg = 30", "fits the sun"),
    ),
    # ---- meshes (ibl-dr info loads every virtual object's mesh)
    Case(
        "mesh: no faces",
        "info",
        lambda t: ["info", str(_scene_with_mesh(t, "empty.obj"))],
        "error",
        ("empty.obj", "0 faces"),
    ),
    Case(
        "mesh: only degenerate faces",
        "info",
        lambda t: ["info", str(_scene_with_mesh(t, "flat.obj"))],
        "error",
        ("flat.obj", "degenerate"),
    ),
    Case(
        "mesh: degenerate and duplicate faces among good ones: documented fallback",
        "info",
        lambda t: ["info", str(_scene_with_mesh(t, "messy.obj"))],
        "fallback",
        check=lambda out, t: (
            (_info(out)["degenerate_faces"], _info(out)["duplicate_faces"], _info(out)["faces"])
            == (1, 1, 6)
        ),
    ),
    Case(
        "mesh: a caster that is not watertight (suzi.glb): documented fallback",
        "info",
        lambda t: ["info", "scenes/parking"],
        "fallback",
        check=lambda out, t: not _info(out)["watertight"] and "shadow map" in _info(out)["shadows"],
    ),
    Case(
        "mesh: unsupported format",
        "info",
        lambda t: ["info", str(_scene_with_mesh(t, "statue.fbx"))],
        "error",
        ("statue.fbx",),
    ),
    # ---- sequences (ibl-dr sequence, ibl-dr replay)
    Case(
        "sequence: frames with the sun below the horizon",
        "sequence",
        lambda t: [
            "sequence",
            "scenes/parking",
            "--out",
            str(t / "s"),
            "--start",
            "22:00",
            "--end",
            "23:00",
            "--frames",
            "2",
        ],
        "error",
        ("below the horizon",),
    ),
    Case(
        "sequence: no such weather file",
        "sequence",
        lambda t: [
            "sequence",
            "scenes/parking",
            "--out",
            str(t / "s"),
            "--weather",
            str(t / "nowhere.csv"),
        ],
        "error",
        ("nowhere.csv", "TMY3"),
    ),
    Case(
        "replay: timestamps out of order",
        "replay",
        lambda t: _replay_argv(t, _sequence(t, ["2026-10-15T10:00:00Z", "2026-10-15T09:00:00Z"])),
        "error",
        ("frames.csv", "line 3", "increasing time order"),
    ),
    Case(
        "replay: a timestamp missing",
        "replay",
        lambda t: _replay_argv(t, _sequence(t, ["2026-10-15T10:00:00Z", ""])),
        "error",
        ("frames.csv", "line 3", "time_utc is missing"),
    ),
    Case(
        "replay: timestamps without a time zone",
        "replay",
        lambda t: _replay_argv(t, _sequence(t, ["2026-10-15T10:00:00"])),
        "error",
        ("frames.csv", "line 2", "no time zone"),
    ),
    Case(
        "replay: frames of the wrong size (sequence camera)",
        "replay",
        lambda t: _replay_argv(
            t, _sequence(t, ["2026-10-15T10:00:00Z"], camera={"resolution": [320, 240]})
        ),
        "error",
        ("sequence.json", "[320, 240]", "[640, 480]"),
    ),
    Case(
        "replay: not a sequence folder",
        "replay",
        lambda t: _replay_argv(t, t),
        "error",
        ("sequence.json", "not a sequence folder"),
    ),
    # ---- per-frame estimate on frames that are hard, not malformed (the quick offline maps)
    Case(
        "frame: black (every pixel 0): documented fallback",
        "estimate",
        lambda t, off: _estimate_argv(_frame_exr(t, (480, 640, 3), 0.0, "black.exr"), off),
        "fallback",
        check=lambda out, t: (
            json.loads(out)["Pa"] == [0.0] * 3
            and json.loads(out)["Pd"] == [0.0] * 3
            and "no light in RGB" in json.loads(out)["reason"]
        ),
        offline=True,
    ),
    Case(
        "frame: saturated (8-bit, every pixel 255)",
        "estimate",
        lambda t, off: _estimate_argv(
            _png(t, np.full((480, 640, 3), 255, np.uint8), "sat.png"), off
        ),
        "error",
        ("sat.png", "saturated"),
        offline=True,
    ),
    Case(
        "frame: all in shadow (sky light only): documented fallback",
        "estimate",
        lambda t, off: _estimate_argv(
            _model_frame(t, off, sun=False, shadows=True, name="shade.exr"), off
        ),
        "fallback",
        # the estimator's own sample basis (footprint means, its own rays) differs from the
        # per-pixel maps the frame is made of by ≈ 0.5 %: Pa to 2 %
        check=lambda out, t: (
            json.loads(out)["sun_visible"] is False
            and np.allclose(json.loads(out)["Pa"], _frame_Pa(t), rtol=0.02)
        ),
        offline=True,
    ),
    Case(
        "frame: all lit (no shadow where the model casts one): read as an overcast sky",
        "estimate",
        lambda t, off: _estimate_argv(
            _model_frame(t, off, sun=True, shadows=False, name="lit.exr"), off
        ),
        "fallback",
        check=lambda out, t: (
            json.loads(out)["sun_visible"] is False
            and json.loads(out)["Pd"] == [0.0] * 3
            and all(np.isfinite(json.loads(out)["Pa"]))
        ),
        offline=True,
    ),
    Case(
        "frame: sun exactly at the horizon: documented fallback",
        "estimate",
        lambda t, off: _estimate_argv(
            _model_frame(t, off, sun=False, shadows=True, name="dusk.exr"),
            off,
            "--time",
            AT_HORIZON,
        ),
        "fallback",
        check=lambda out, t: (
            abs(json.loads(out)["sun"]["elevation_deg"]) < 1e-5
            and json.loads(out)["sun_visible"] is False
            and all(np.isfinite(json.loads(out)["Pa"] + json.loads(out)["Pd"]))
        ),
        offline=True,
    ),
    Case(
        "frame: sun below the horizon (night): documented fallback",
        "estimate",
        lambda t, off: _estimate_argv(
            _model_frame(t, off, sun=False, shadows=True, name="night.exr"),
            off,
            "--time",
            "2026-10-15T23:00:00+02:00",
        ),
        "fallback",
        check=lambda out, t: (
            "sun below the horizon" in json.loads(out)["reason"]
            and json.loads(out)["Pd"] == [0.0] * 3
        ),
        offline=True,
    ),
    Case(
        "frame: NaN and inf pixels",
        "estimate",
        lambda t, off: _estimate_argv(_nan_inf_frame(t), off),
        "error",
        ("naninf.exr", "non-finite"),
        offline=True,
    ),
    Case(
        "frame: negative pixels",
        "estimate",
        lambda t, off: _estimate_argv(_frame_exr(t, (480, 640, 3), -0.01, "neg.exr"), off),
        "error",
        ("neg.exr", "negative"),
        offline=True,
    ),
    # ---- offline maps (ibl-dr offline)
    Case(
        "offline: the camera's eye inside geometry (in the car)",
        "offline",
        lambda t: _offline_argv(
            _scene_copy(t, _edit("eye_m = [-3.0, 1.7, -5.0]", "eye_m = [1.6, 0.8, 2.4]")), t
        ),
        "error",
        ("scene.toml", "[camera]'s eye", "inside the model"),
    ),
    Case(
        "offline: the capture point inside geometry (in the car)",
        "offline",
        lambda t: _offline_argv(
            _scene_copy(t, _edit("position_m = [0.0, 1.5, 0.0]", "position_m = [1.6, 0.8, 2.4]")),
            t,
        ),
        "error",
        ("scene.toml", "capture.position_m", "inside the model"),
    ),
    Case(
        "offline: the sun below the horizon at the capture time",
        "offline",
        lambda t: _offline_argv(
            _scene_copy(t, _edit("2026-10-15T11:00:00+02:00", "2026-10-15T23:00:00+02:00")), t
        ),
        "error",
        ("scene.toml", "below the horizon"),
    ),
    Case(
        "offline: a black capture (zero radiance)",
        "offline",
        lambda t: _offline_argv(_capture_copy(t, lambda L, g: 0 * L), t),
        "error",
        ("capture.exr", "every sky texel"),
    ),
    Case(
        "offline: a capture with a NaN pixel",
        "offline",
        lambda t: _offline_argv(_capture_nan_exr(t), t),
        "error",
        ("capture.exr", "NaN"),
    ),
    Case(
        "offline: --out is a file",
        "offline",
        lambda t: (
            [
                "offline",
                "scenes/parking",
                "--out",
                str(_bytes(t, "taken", b"x")),
                "--quick",
                "--quiet",
            ]
        ),
        "error",
        ("taken", "not a folder"),
    ),
    Case(
        "offline: a virtual object outside the probe grid",
        "offline",
        lambda t: _offline_argv(
            _scene_copy(
                t,
                lambda s: s.replace(
                    "min_m = [-1.5, 0.05, -1.5]", "min_m = [10.0, 0.05, 10.0]"
                ).replace("max_m = [1.5, 1.55, 1.5]", "max_m = [12.0, 1.55, 12.0]"),
            ),
            t,
        ),
        "error",
        ("scene.toml", "[probes]", "suzanne"),
    ),
    Case(
        "offline: albedo 0 and 1 regions (a black wall, a building brighter than white): "
        "documented fallback",
        "offline",
        lambda t: _offline_argv(_capture_copy(t, _black_and_too_bright), t),
        "fallback",
        check=_albedo_0_and_1,
    ),
    Case(
        "scene: a virtual object partly below the probe grid: documented fallback",
        "info",
        lambda t: [
            "info",
            str(_scene_copy(t, _edit("max_m = [1.5, 1.55, 1.5]", "max_m = [1.5, 0.3, 1.5]"))),
        ],
        "fallback",
        # the grid's top probes at 0.30 m; Suzanne reaches 0.602 m
        check=lambda out, t: (
            _info(out)["vertices_outside_probe_grid"]["vertices"] > 1000
            and abs(_info(out)["vertices_outside_probe_grid"]["max_distance_m"] - 0.302) < 2e-3
        ),
    ),
    # ---- augmented frame (ibl-dr render)
    Case(
        "render: frame of the wrong size",
        "render",
        lambda t: [
            "render",
            "scenes/parking",
            str(_frame_exr(t, (480, 320, 3), name="half.exr")),
            "--out",
            str(t / "out"),
        ],
        "error",
        ("half.exr", "640×480"),
    ),
    Case(
        "render: offline maps missing",
        "render",
        lambda t: [
            "render",
            "scenes/parking",
            str(_frame_exr(t, (480, 640, 3))),
            "--offline",
            str(t / "no_offline"),
            "--out",
            str(t / "out"),
        ],
        "error",
        ("no_offline", "ibl-dr offline"),
    ),
]


def _bytes(tmp: Path, name: str, data: bytes) -> Path:
    f = tmp / name
    f.write_bytes(data)
    return f


def _assert_finite_outputs(stdout: str, written: set[Path]) -> None:
    """No NaN/inf in what a command printed as JSON or wrote as EXR/JSON (the maps' NaN-free
    encoding: sky texels are 0 in the files)."""

    def strict(x):
        raise AssertionError(f"non-finite JSON value {x}")

    if stdout.lstrip().startswith("{"):
        json.loads(stdout, parse_constant=strict)
    for f in written:
        if f.suffix == ".exr":
            assert np.all(np.isfinite(read_exr(f, negative="keep"))), f
        elif f.suffix == ".json":
            json.loads(f.read_text(), parse_constant=strict)


def _param(c: Case):
    heavy = c.offline or c.entry in ("offline", "render", "evaluate", "study", "replay")
    return pytest.param(c, id=c.id, marks=[pytest.mark.mitsuba, pytest.mark.gl] if heavy else [])


@pytest.mark.parametrize("case", [_param(c) for c in CASES])
def test_bad_input(case: Case, tmp_path, capsys, request):
    if case.offline:
        argv = case.make(tmp_path, request.getfixturevalue("offline_quick_parking"))
    else:
        argv = case.make(tmp_path)
    capsys.readouterr()
    before = set(tmp_path.rglob("*"))
    rc = main(argv)
    out, err = capsys.readouterr()
    _assert_finite_outputs(out, set(tmp_path.rglob("*")) - before)
    if case.expect == "error":
        assert rc == 2, (rc, out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in err, err
        for name in case.names:
            assert name in err, (name, err)
    else:
        assert rc == 0, err
        assert case.check(out, tmp_path), out


def test_corpus_covers_every_entry_point_so_far():
    entries = {c.entry for c in CASES}
    assert {"init", "info", "sun", "solar", "offline", "estimate", "render", "evaluate",
            "study", "sequence", "replay"} <= entries  # fmt: skip
    assert len(CASES) >= 30


def test_readme_robustness_table_lists_every_case():
    readme = (ROOT / "README.md").read_text()
    section = readme[readme.index("## Robustness") :]
    for c in CASES:
        assert f"| {c.id} |" in section, c.id
