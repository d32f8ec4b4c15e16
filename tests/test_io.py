"""Tests for ibl_dr.core.io: atomic writes, EXR read/write and pixel policy, mesh
loading/cleaning."""

from __future__ import annotations

import json
import logging
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import OpenEXR
import pytest
import trimesh

from ibl_dr.core import exr, io, mesh_io

ROOT = Path(__file__).resolve().parents[1]
PARK = ROOT / "tests" / "data" / "hdri" / "park.exr"
BUNNY = ROOT / "scenes" / "courtyard" / "models" / "bunny.glb"
SUZI = ROOT / "scenes" / "parking" / "models" / "suzi.glb"


def _image(shape: tuple[int, ...], seed: int = 0) -> np.ndarray:
    """Positive float32 radiance-like values spanning several octaves."""
    rng = np.random.default_rng(seed)
    return (rng.random(shape) * 100.0 + 1e-3).astype(np.float32)


def _leftovers(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.endswith(".tmp"))


def _write_raw_exr(path: Path, channels: dict[str, np.ndarray]) -> None:
    """Write pixels with OpenEXR directly (bypassing write_exr's checks)."""
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    planes = {k: np.ascontiguousarray(v) for k, v in channels.items()}
    OpenEXR.File(header, planes).write(str(path))


# ------------------------------------------------------------------------------------------
# EXR round trips
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("shape", [(6, 9), (6, 9, 3), (6, 9, 4)])
def test_exr_round_trip_float_is_exact(tmp_path: Path, shape: tuple[int, ...]) -> None:
    img = _image(shape)
    path = tmp_path / "img.exr"
    exr.write_exr(path, img)
    out = exr.read_exr(path)
    assert out.dtype == np.float32
    assert out.shape == shape
    np.testing.assert_array_equal(out, img)
    info = exr.exr_info(path)
    assert (info["width"], info["height"], info["parts"]) == (9, 6, 1)
    assert set(info["pixel_types"].values()) == {"FLOAT"}
    assert info["compression"] == "ZIP_COMPRESSION"
    exr.write_exr(path, img, compression="none")  # how a sequence's camera frames are stored
    np.testing.assert_array_equal(exr.read_exr(path), img)
    assert exr.exr_info(path)["compression"] == "NO_COMPRESSION"
    with pytest.raises(ValueError, match="compression"):
        exr.write_exr(tmp_path / "x.exr", img, compression="lzw")
    assert not (tmp_path / "x.exr").exists()


@pytest.mark.parametrize("shape", [(6, 9), (6, 9, 3), (6, 9, 4)])
def test_exr_round_trip_half_within_half_precision(tmp_path: Path, shape: tuple[int, ...]) -> None:
    img = _image(shape, seed=1)
    path = tmp_path / "img.exr"
    exr.write_exr(path, img, half=True)
    out = exr.read_exr(path)
    assert out.dtype == np.float32
    assert out.shape == shape
    # exactly what rounding to half gives, which is within half's relative precision 2**-11
    np.testing.assert_array_equal(out, img.astype(np.float16).astype(np.float32))
    np.testing.assert_allclose(out, img, rtol=2.0**-11)
    assert set(exr.exr_info(path)["pixel_types"].values()) == {"HALF"}


def test_exr_float64_input_and_custom_single_channel_name(tmp_path: Path) -> None:
    img = _image((5, 7)).astype(np.float64)
    path = tmp_path / "depth.exr"
    exr.write_exr(path, img, channels=["Z"])
    assert exr.exr_info(path)["channels"] == ["Z"]
    out, report = exr.read_exr_with_report(path)
    assert out.shape == (5, 7)
    np.testing.assert_array_equal(out, img.astype(np.float32))
    assert report.channels == ("Z",)


def test_exr_non_contiguous_input_is_written_correctly(tmp_path: Path) -> None:
    # OpenEXR 3.5 ignores numpy strides; write_exr must copy to contiguous planes.
    base = _image((9, 6, 3))
    view = base.transpose(1, 0, 2)[:, ::-1]  # (6, 9, 3), non-contiguous
    assert not view.flags["C_CONTIGUOUS"]
    path = tmp_path / "view.exr"
    exr.write_exr(path, view)
    np.testing.assert_array_equal(exr.read_exr(path), view)


def test_exr_rgb_channel_order(tmp_path: Path) -> None:
    img = np.zeros((2, 3, 3), np.float32)
    img[..., 0], img[..., 1], img[..., 2] = 1.0, 2.0, 3.0
    path = tmp_path / "rgb.exr"
    exr.write_exr(path, img)
    out = exr.read_exr(path)
    assert out[0, 0].tolist() == [1.0, 2.0, 3.0]


# ------------------------------------------------------------------------------------------
# EXR file errors
# ------------------------------------------------------------------------------------------


def test_multi_part_exr_is_rejected(tmp_path: Path) -> None:
    path = tmp_path / "two_parts.exr"
    img = _image((4, 5, 3))
    # OpenEXR's Part() mutates the header dict it is given: use a fresh dict per part.
    parts = [
        OpenEXR.Part(
            {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
            {c: np.ascontiguousarray(img[..., i]) for i, c in enumerate("RGB")},
            "beauty",
        ),
        OpenEXR.Part(
            {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
            {"Z": np.ascontiguousarray(img[..., 0])},
            "depth",
        ),
    ]
    OpenEXR.File(parts).write(str(path))
    with pytest.raises(exr.ExrError, match="2 parts") as err:
        exr.read_exr(path)
    assert str(path) in str(err.value)
    info = exr.exr_info(path)
    assert info["parts"] == 2
    assert info["part_names"] == ["beauty", "depth"]


@pytest.mark.parametrize("keep_fraction", [0.02, 0.5, 0.98])
def test_truncated_exr_raises_exr_error_naming_file(tmp_path: Path, keep_fraction: float) -> None:
    good = tmp_path / "good.exr"
    exr.write_exr(good, _image((32, 32, 3)))
    data = good.read_bytes()
    bad = tmp_path / "truncated.exr"
    bad.write_bytes(data[: int(len(data) * keep_fraction)])
    with pytest.raises(exr.ExrError, match=r"truncated or corrupt|not a readable OpenEXR") as err:
        exr.read_exr(bad)
    assert str(bad) in str(err.value)


def test_non_exr_and_missing_files_raise_exr_error(tmp_path: Path) -> None:
    junk = tmp_path / "junk.exr"
    junk.write_text("this is not an OpenEXR file\n")
    for path in (junk, tmp_path / "missing.exr"):
        with pytest.raises(exr.ExrError) as err:
            exr.read_exr(path)
        assert str(path) in str(err.value)
        with pytest.raises(exr.ExrError):
            exr.exr_info(path)
    assert issubclass(exr.ExrError, ValueError)


def test_unsupported_channel_set_is_rejected(tmp_path: Path) -> None:
    path = tmp_path / "xy.exr"
    _write_raw_exr(path, {"X": _image((3, 3)), "Y": _image((3, 3))})
    with pytest.raises(exr.ExrError, match="unsupported channel set"):
        exr.read_exr(path)


def test_bad_policy_value_is_value_error(tmp_path: Path) -> None:
    path = tmp_path / "a.exr"
    exr.write_exr(path, _image((2, 2)))
    with pytest.raises(ValueError, match="negative"):
        exr.read_exr(path, negative="clip")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="nonfinite"):
        exr.read_exr(path, nonfinite="keep")  # type: ignore[arg-type]


# ------------------------------------------------------------------------------------------
# Pixel policy
# ------------------------------------------------------------------------------------------


def _nonfinite_file(tmp_path: Path) -> tuple[Path, np.ndarray]:
    img = _image((4, 6, 3))
    img[1, 2, 1] = np.nan
    img[3, 0, 2] = np.inf
    img[3, 5, 0] = -np.inf
    path = tmp_path / "nonfinite.exr"
    _write_raw_exr(path, {c: img[..., i] for i, c in enumerate("RGB")})
    return path, img


def test_nonfinite_raise_gives_count_and_positions(tmp_path: Path) -> None:
    path, _ = _nonfinite_file(tmp_path)
    with pytest.raises(exr.ExrError) as err:
        exr.read_exr(path)
    msg = str(err.value)
    assert str(path) in msg
    assert "3 non-finite values (1 NaN, 2 inf)" in msg
    assert "(1, 2, 'G')" in msg and "(3, 0, 'B')" in msg and "(3, 5, 'R')" in msg


def test_nonfinite_repair_zeroes_and_logs(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path, img = _nonfinite_file(tmp_path)
    with caplog.at_level(logging.WARNING, logger="ibl_dr.core.exr"):
        out, report = exr.read_exr_with_report(path, nonfinite="repair")
    assert (report.n_nan, report.n_inf, report.n_negative) == (1, 2, 0)
    assert report.repaired
    assert out[1, 2, 1] == 0.0 and out[3, 0, 2] == 0.0 and out[3, 5, 0] == 0.0
    finite = np.isfinite(img)
    np.testing.assert_array_equal(out[finite], img[finite])
    assert report.min == pytest.approx(float(img[finite].min()))
    assert report.max == pytest.approx(float(img[finite].max()))
    assert any("1 NaN and 2 inf" in r.getMessage() for r in caplog.records)


def test_clean_file_report(tmp_path: Path) -> None:
    path = tmp_path / "clean.exr"
    img = _image((3, 4, 4))
    exr.write_exr(path, img)
    _, report = exr.read_exr_with_report(path)
    assert report == exr.PixelReport(
        0, 0, 0, False, float(img.min()), float(img.max()), ("R", "G", "B", "A")
    )


def test_negative_policy_synthetic(tmp_path: Path) -> None:
    img = _image((3, 4))
    img[2, 1] = -0.5
    path = tmp_path / "neg.exr"
    exr.write_exr(path, img)  # negatives are legal to write
    with pytest.raises(exr.ExrError, match=r"1 negative values .*\(2, 1, 'Y'\)"):
        exr.read_exr(path)
    kept = exr.read_exr(path, negative="keep")
    assert kept[2, 1] == -0.5
    fixed, report = exr.read_exr_with_report(path, negative="repair")
    assert fixed[2, 1] == 0.0 and report.n_negative == 1 and report.repaired
    assert report.min == -0.5


def test_real_hdri_negative_pixels_detected_and_repaired(caplog: pytest.LogCaptureFixture) -> None:
    kept, kept_report = exr.read_exr_with_report(PARK, negative="keep")
    expected = int((kept < 0).sum())
    assert expected > 0  # DWAB ringing: the data README documents negatives in park.exr
    assert kept_report.n_negative == expected
    assert not kept_report.repaired
    assert kept.shape == (256, 512, 3)

    with pytest.raises(exr.ExrError) as err:
        exr.read_exr(PARK)
    assert f"{expected} negative values" in str(err.value)
    assert str(PARK) in str(err.value)

    with caplog.at_level(logging.WARNING, logger="ibl_dr.core.exr"):
        fixed, report = exr.read_exr_with_report(PARK, negative="repair")
    assert report.n_negative == expected and report.repaired
    assert report.min == float(kept.min()) < 0
    assert fixed.min() >= 0.0
    neg = kept < 0
    np.testing.assert_array_equal(fixed[neg], 0.0)
    np.testing.assert_array_equal(fixed[~neg], kept[~neg])
    assert any(f"clamped {expected} negative" in r.getMessage() for r in caplog.records)


def test_real_hdri_info_without_pixels() -> None:
    info = exr.exr_info(PARK)
    assert (info["width"], info["height"], info["parts"]) == (512, 256, 1)
    assert sorted(info["channels"]) == ["B", "G", "R"]
    assert set(info["pixel_types"].values()) == {"HALF"}
    assert info["compression"] == "DWAB_COMPRESSION"


# ------------------------------------------------------------------------------------------
# write_exr refusals
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_write_exr_refuses_nonfinite(tmp_path: Path, bad: float) -> None:
    img = _image((4, 4, 3))
    img[0, 1, 2] = bad
    path = tmp_path / "bad.exr"
    with pytest.raises(ValueError, match="non-finite") as err:
        exr.write_exr(path, img)
    assert str(path) in str(err.value)
    assert not path.exists()
    assert _leftovers(tmp_path) == []


def test_write_exr_refuses_half_overflow(tmp_path: Path) -> None:
    img = _image((4, 4))
    img[2, 2] = 70000.0
    path = tmp_path / "big.exr"
    with pytest.raises(ValueError, match="65504") as err:
        exr.write_exr(path, img, half=True)
    assert "70000" in str(err.value) and str(path) in str(err.value)
    assert not path.exists()
    exr.write_exr(path, img, half=False)  # FLOAT holds it
    assert exr.read_exr(path)[2, 2] == 70000.0
    img[2, 2] = exr.HALF_MAX  # the max itself is representable
    exr.write_exr(path, img, half=True)
    assert exr.read_exr(path)[2, 2] == exr.HALF_MAX


@pytest.mark.parametrize("shape", [(5,), (4, 4, 2), (4, 4, 5), (2, 2, 2, 3)])
def test_write_exr_shape_errors(tmp_path: Path, shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match=str(shape).replace("(", r"\(").replace(")", r"\)")):
        exr.write_exr(tmp_path / "s.exr", np.ones(shape, np.float32))


def test_write_exr_rejects_bad_channels_and_dtype(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="channels"):
        exr.write_exr(tmp_path / "c.exr", _image((2, 2, 3)), channels=["R", "G"])
    with pytest.raises(ValueError, match="channels"):
        exr.write_exr(tmp_path / "c.exr", _image((2, 2, 3)), channels=["R", "R", "B"])
    with pytest.raises(ValueError, match="floating"):
        exr.write_exr(tmp_path / "c.exr", np.ones((2, 2, 3), np.uint8))
    assert list(tmp_path.iterdir()) == []


def test_write_exr_replaces_existing_file_atomically(tmp_path: Path) -> None:
    path = tmp_path / "img.exr"
    exr.write_exr(path, _image((3, 3), seed=1))
    new = _image((3, 3), seed=2)
    exr.write_exr(path, new)
    np.testing.assert_array_equal(exr.read_exr(path), new)
    assert [p.name for p in tmp_path.iterdir()] == ["img.exr"]


# ------------------------------------------------------------------------------------------
# Atomic writes
# ------------------------------------------------------------------------------------------


def test_atomic_write_success_leaves_no_temp_files(tmp_path: Path) -> None:
    target = tmp_path / "out.bin"
    with io.atomic_write(target) as fh:
        fh.write(b"abc")
        temps = _leftovers(tmp_path)
        assert len(temps) == 1 and temps[0].startswith(".out.bin.")
        assert not target.exists()
    assert target.read_bytes() == b"abc"
    assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]


def test_atomic_write_exception_keeps_old_file(tmp_path: Path) -> None:
    target = tmp_path / "keep.txt"
    io.write_text_atomic(target, "old\n")
    with pytest.raises(RuntimeError, match="boom"), io.atomic_write(target, "w") as fh:
        fh.write("new half-written")
        raise RuntimeError("boom")
    assert target.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["keep.txt"]


def test_atomic_write_keeps_permissions(tmp_path: Path) -> None:
    target = tmp_path / "perm.txt"
    target.write_text("x")
    target.chmod(0o640)
    io.write_text_atomic(target, "y")
    assert target.stat().st_mode & 0o777 == 0o640
    assert target.read_text() == "y"
    plain = tmp_path / "plain.txt"
    plain.write_text("z")
    io.write_text_atomic(tmp_path / "new.txt", "z")  # a new file gets what open() would give
    assert (tmp_path / "new.txt").stat().st_mode & 0o777 == plain.stat().st_mode & 0o777


def test_atomic_write_rejects_other_modes(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="mode"), io.atomic_write(tmp_path / "a", "ab"):
        pass


def test_write_bytes_and_json_atomic(tmp_path: Path) -> None:
    io.write_bytes_atomic(tmp_path / "b.bin", b"\x00\x01")
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\x01"
    obj = {"a": 1, "b": [1.5, 2], "c": np.float32(0.25), "d": np.arange(3)}
    io.write_json_atomic(tmp_path / "o.json", obj)
    text = (tmp_path / "o.json").read_text()
    assert json.loads(text) == {"a": 1, "b": [1.5, 2], "c": 0.25, "d": [0, 1, 2]}
    assert text.startswith('{\n  "a": 1') and text.endswith("\n")


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), np.float64("nan")])
def test_write_json_atomic_refuses_nan_and_keeps_old(tmp_path: Path, bad: float) -> None:
    target = tmp_path / "r.json"
    io.write_json_atomic(target, {"ok": True})
    with pytest.raises(ValueError, match=r"r\.json"):
        io.write_json_atomic(target, {"x": [1.0, bad]})
    assert json.loads(target.read_text()) == {"ok": True}
    assert _leftovers(tmp_path) == []


# ------------------------------------------------------------------------------------------
# Meshes
# ------------------------------------------------------------------------------------------


def test_load_real_meshes() -> None:
    bunny = mesh_io.load_mesh(BUNNY)
    assert isinstance(bunny, trimesh.Trimesh)
    report = mesh_io.mesh_report(bunny)
    assert report.n_faces == 5648 and report.watertight
    suzi = mesh_io.mesh_report(mesh_io.load_mesh(SUZI))
    assert suzi.n_faces == 14842 and not suzi.watertight


def test_glb_without_dracopy_is_mesh_error(monkeypatch: pytest.MonkeyPatch) -> None:
    # `import DracoPy` now raises ImportError inside trimesh's Draco handler, exactly as when
    # DracoPy is not installed: trimesh logs a warning and returns placeholder geometry.
    monkeypatch.setitem(sys.modules, "DracoPy", None)
    raw = trimesh.load(str(BUNNY), force="mesh", process=False)
    assert not np.asarray(raw.vertices).any()  # the silent failure this guards against
    with pytest.raises(mesh_io.MeshError, match="DracoPy") as err:
        mesh_io.load_mesh(BUNNY)
    assert str(BUNNY) in str(err.value)
    assert "NOT importable" in str(err.value)


def _minimal_glb(doc: dict) -> bytes:
    """A GLB container holding only a JSON chunk."""
    payload = json.dumps(doc).encode()
    payload += b" " * (-len(payload) % 4)
    chunk = struct.pack("<I4s", len(payload), b"JSON") + payload
    return struct.pack("<4sII", b"glTF", 2, 12 + len(chunk)) + chunk


def test_glb_with_no_geometry_is_mesh_error(tmp_path: Path) -> None:
    path = tmp_path / "empty.glb"
    path.write_bytes(_minimal_glb({"asset": {"version": "2.0"}, "scenes": [{"nodes": []}]}))
    with pytest.raises(mesh_io.MeshError, match="DracoPy") as err:
        mesh_io.load_mesh(path)
    assert str(path) in str(err.value)


@pytest.mark.parametrize(
    ("name", "text"),
    [
        ("empty.obj", ""),
        ("points_only.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n"),
        (
            "empty.ply",
            "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
            "property float z\nelement face 0\nproperty list uchar int vertex_indices\n"
            "end_header\n",
        ),
    ],
)
def test_empty_mesh_files_are_mesh_errors(tmp_path: Path, name: str, text: str) -> None:
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(mesh_io.MeshError) as err:
        mesh_io.load_mesh(path)
    assert str(path) in str(err.value)
    assert "DracoPy" not in str(err.value)


def test_missing_unreadable_and_unsupported_mesh_files(tmp_path: Path) -> None:
    junk = tmp_path / "junk.glb"
    junk.write_bytes(b"garbage" * 10)
    other = tmp_path / "mesh.xyz"
    other.write_text("1 2 3\n")
    for path in (tmp_path / "missing.obj", junk, other):
        with pytest.raises(mesh_io.MeshError) as err:
            mesh_io.load_mesh(path)
        assert str(path) in str(err.value)
    assert issubclass(mesh_io.MeshError, ValueError)


def test_scene_is_concatenated_with_node_transforms(tmp_path: Path) -> None:
    box = trimesh.creation.box()
    scene = trimesh.Scene()
    scene.add_geometry(box, node_name="a", geom_name="box")
    shift = np.eye(4)
    shift[:3, 3] = [10.0, 0.0, 0.0]
    scene.add_geometry(box, node_name="b", geom_name="box", transform=shift)
    path = tmp_path / "two.glb"
    scene.export(str(path))
    mesh = mesh_io.load_mesh(path)
    assert len(mesh.faces) == 24 and len(mesh.vertices) == 16  # nothing merged
    np.testing.assert_allclose(mesh.bounds, [[-0.5, -0.5, -0.5], [10.5, 0.5, 0.5]])


def _tetra_with_defects() -> trimesh.Trimesh:
    vertices = np.array(
        [
            [0, 0, 0],
            [1, 0, 0],
            [0, 1, 0],
            [0, 0, 1],
            [2, 0, 0],  # collinear with 0 and 1: makes a zero-area face without repeated index
            [5, 5, 5],  # unreferenced after cleaning
        ],
        dtype=np.float64,
    )
    faces = np.array(
        [
            [0, 2, 1],
            [0, 1, 3],
            [1, 2, 3],
            [0, 3, 2],
            [3, 1, 0],  # duplicate of face 1 (same vertices, other order)
            [0, 1, 4],  # degenerate
            [5, 5, 0],  # degenerate (repeated index); only user of vertex 5
        ]
    )
    return trimesh.Trimesh(vertices, faces, process=False)


def test_mesh_report_and_clean_mesh(caplog: pytest.LogCaptureFixture) -> None:
    mesh = _tetra_with_defects()
    report = mesh_io.mesh_report(mesh)
    assert (report.n_vertices, report.n_faces) == (6, 7)
    assert (report.n_degenerate, report.n_duplicate) == (2, 1)
    assert not report.watertight
    assert report.bounds == ((0.0, 0.0, 0.0), (5.0, 5.0, 5.0))

    with caplog.at_level(logging.INFO, logger="ibl_dr.core.mesh_io"):
        cleaned, removed = mesh_io.clean_mesh(mesh)
    assert removed == {"degenerate_faces": 2, "duplicate_faces": 1, "unreferenced_vertices": 2}
    assert len(mesh.faces) == 7  # input untouched
    after = mesh_io.mesh_report(cleaned)
    assert (after.n_vertices, after.n_faces, after.n_degenerate, after.n_duplicate) == (4, 4, 0, 0)
    assert after.watertight and after.winding_consistent
    assert any("2 degenerate faces" in r.getMessage() for r in caplog.records)


def test_load_mesh_keeps_defects_for_reporting(tmp_path: Path) -> None:
    path = tmp_path / "defects.obj"
    mesh = _tetra_with_defects()
    lines = [f"v {x:g} {y:g} {z:g}" for x, y, z in mesh.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    path.write_text("\n".join(lines) + "\n")
    report = mesh_io.mesh_report(mesh_io.load_mesh(path))
    assert (report.n_faces, report.n_degenerate, report.n_duplicate) == (7, 2, 1)


def test_all_degenerate_mesh_is_mesh_error(tmp_path: Path) -> None:
    path = tmp_path / "flat.ply"
    trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False).export(path)
    with pytest.raises(mesh_io.MeshError, match="degenerate"):
        mesh_io.load_mesh(path)


def test_io_does_not_import_renderers() -> None:
    code = (
        "import sys, ibl_dr.core.io; "
        "print(sorted(m for m in ('mitsuba', 'drjit', 'OpenGL', 'pyrender') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_compiled_display_transform_is_the_reference_to_the_code():
    """``to_display`` (one compiled pass) gives the 8-bit codes of the numpy + colour-science
    reference for every pixel: a wide HDR range, values about the sRGB knee and the ends of the
    tone curve, non-finite and negative values (shown as 0), float32 and float64, with a given
    and with the automatic exposure."""
    from ibl_dr.core.display import to_display, to_display_reference

    rng = np.random.default_rng(3)
    x = np.exp(rng.normal(-1.0, 2.5, (96, 128, 3)))
    x[0, :6, 0] = [np.nan, np.inf, -np.inf, -1.0, 0.0, 1e30]
    x[1, :, :] = rng.uniform(0.0025, 0.0040, (128, 3))  # about the knee at exposure 1
    for dtype in (np.float64, np.float32):
        for exposure in (None, 1.0, 0.37):
            a = to_display(x.astype(dtype), exposure=exposure)
            b = to_display_reference(x.astype(dtype), exposure=exposure)
            assert a.dtype == np.uint8 and a.shape == x.shape
            np.testing.assert_array_equal(a, b)
    assert to_display(x)[0, 0, 0] == 0 and to_display(x)[0, 5, 0] == 255


def test_display_step_table_gives_the_codes_at_every_step():
    """The compiled sRGB step (:func:`ibl_dr.core.display.srgb8_steps`) gives the reference's
    code on both sides of every one of the 255 steps, to the last bit of ``t``: at the least
    ``t`` of each code and at the float just below it, and on a dense grid of [0, 1]."""
    from ibl_dr.core import kernels
    from ibl_dr.core.display import _srgb8, srgb8_steps

    tau, start = srgb8_steps()
    steps = tau[:256]  # tau[256] is inf, past the last code
    t = np.concatenate([steps, np.nextafter(steps[1:], -np.inf), np.linspace(0.0, 1.0, 100_001)])
    out = np.empty(t.shape, np.uint8)
    kernels.srgb8_codes(t, tau, start, out)
    np.testing.assert_array_equal(out, _srgb8(t))
    np.testing.assert_array_equal(out[:256], np.arange(256))  # every code has its step
    np.testing.assert_array_equal(out[256:511], np.arange(255))
