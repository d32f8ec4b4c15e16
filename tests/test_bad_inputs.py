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

from ibl_dr.cli import main
from ibl_dr.io import write_exr

ROOT = Path(__file__).resolve().parents[1]
HDRI = ROOT / "tests" / "data" / "hdri"


@dataclass(frozen=True)
class Case:
    """``make(tmp) -> argv``; ``expect``: ``"error"`` (status 2 naming ``names``) or
    ``"fallback"`` (status 0; ``check(stdout)`` asserts the documented result)."""

    id: str
    entry: str
    make: object
    expect: str
    names: tuple[str, ...] = ()
    check: object = None


def _sequence(tmp: Path, times, *, camera=None) -> Path:
    """A parking sequence folder with one row per time in ``times`` (its frame files are not
    read: the folder is refused first)."""
    from ibl_dr.scene import load_scene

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
    """A copy of ``scenes/parking``'s scene.toml (+ its files), ``edit(text) -> text``."""
    src = ROOT / "scenes" / "parking"
    dst = tmp / "parking"
    shutil.copytree(src, dst)
    if edit:
        f = dst / "scene.toml"
        f.write_text(edit(f.read_text()))
    return dst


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
        check=lambda out: json.loads(out)["clipped"] is True,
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
        check=lambda out: json.loads(out)["direction"] is None,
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
        "evaluate: a scene without lighting states",
        "evaluate",
        lambda t: [
            "evaluate",
            str(_scene_copy(t, lambda s: s.replace('name = "parking"', 'name = "elsewhere"'))),
            "--out",
            str(t / "ev"),
        ],
        "error",
        ("elsewhere", "lighting states"),
    ),
    Case(
        "study: a scene without lighting states",
        "study",
        lambda t: [
            "study",
            "--scene",
            str(_scene_copy(t, lambda s: s.replace('name = "parking"', 'name = "elsewhere"'))),
            "--out",
            str(t / "st"),
        ],
        "error",
        ("elsewhere", "lighting states"),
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
        check=lambda out: (
            (_info(out)["degenerate_faces"], _info(out)["duplicate_faces"], _info(out)["faces"])
            == (1, 1, 6)
        ),
    ),
    Case(
        "mesh: a caster that is not watertight (suzi.glb): documented fallback",
        "info",
        lambda t: ["info", "scenes/parking"],
        "fallback",
        check=lambda out: not _info(out)["watertight"] and "shadow map" in _info(out)["shadows"],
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


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: Case, tmp_path, capsys):
    argv = case.make(tmp_path)
    rc = main(argv)
    out, err = capsys.readouterr()
    if case.expect == "error":
        assert rc == 2, (rc, out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in err, err
        for name in case.names:
            assert name in err, (name, err)
    else:
        assert rc == 0, err
        assert case.check(out), out


def test_corpus_covers_every_entry_point_so_far():
    entries = {c.entry for c in CASES}
    assert {"info", "sun", "solar", "estimate", "render", "evaluate", "study", "sequence",
            "replay"} <= entries  # fmt: skip
    assert len(CASES) >= 20


def test_readme_robustness_table_lists_every_case():
    readme = (ROOT / "README.md").read_text()
    section = readme[readme.index("## Robustness") :]
    for c in CASES:
        assert f"| {c.id} |" in section, c.id
