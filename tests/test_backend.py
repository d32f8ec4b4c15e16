"""libLLVM discovery, variant choice and the GL platform: each branch that can run here."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from ibl_dr.core import backend as B
from ibl_dr.core.machine import describe, one_line, simd_level


def _touch(p: Path) -> Path:
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(b"\x7fELF")
    return p


def test_find_libllvm_prefers_newest_usable(tmp_path):
    _touch(tmp_path / "libLLVM-14.so")
    _touch(tmp_path / "libLLVM-15.so.1")
    _touch(tmp_path / "libLLVM-18.so")
    _touch(tmp_path / "libLLVM.so.19.1")
    _touch(tmp_path / "llvm-20" / "lib" / "libLLVM.so")
    libs = B.find_libllvm((str(tmp_path),))
    assert [lib.major for lib in libs] == [20, 19, 18]


def test_configure_llvm_sets_path_unless_user_set(tmp_path):
    lib = _touch(tmp_path / "libLLVM-19.so")
    env: dict = {}
    assert B.configure_llvm(env, (str(tmp_path),)) == str(lib.resolve())
    assert env["DRJIT_LIBLLVM_PATH"] == str(lib.resolve())
    user = _touch(tmp_path / "custom" / "libLLVM-17.so")
    env = {"DRJIT_LIBLLVM_PATH": str(user)}
    assert B.configure_llvm(env, (str(tmp_path),)) == str(user)


def test_configure_llvm_without_a_usable_library_names_the_package(tmp_path):
    _touch(tmp_path / "libLLVM-14.so")
    _touch(tmp_path / "libLLVM-15.so")
    with pytest.raises(B.BackendError, match="libllvm19"):
        B.configure_llvm({}, (str(tmp_path),))


def test_configure_llvm_rejects_bad_user_paths(tmp_path):
    with pytest.raises(B.BackendError, match="does not exist"):
        B.configure_llvm({"DRJIT_LIBLLVM_PATH": str(tmp_path / "nope.so")}, ())
    old = _touch(tmp_path / "libLLVM-15.so")
    with pytest.raises(B.BackendError, match="aborts"):
        B.configure_llvm({"DRJIT_LIBLLVM_PATH": str(old)}, ())


def test_this_machine_has_a_usable_libllvm():
    assert B.find_libllvm(), "setup (scripts/setup.sh) installs libllvm19 when none is found"


def test_variant_choice():
    assert B.choose_variant(cuda_usable=False) == "llvm_ad_rgb"
    assert B.choose_variant(cuda_usable=True) == "cuda_ad_rgb"
    assert B.choose_variant(cuda_usable=True, requested="llvm_ad_rgb") == "llvm_ad_rgb"
    with pytest.raises(B.BackendError, match="no CUDA device"):
        B.choose_variant(cuda_usable=False, requested="cuda_ad_rgb")


def test_variant_override_env_and_flag():
    assert B.requested_variant(None, {B.VARIANT_ENV: "scalar_rgb"}) == "scalar_rgb"
    assert B.requested_variant("llvm_ad_rgb", {B.VARIANT_ENV: "scalar_rgb"}) == "llvm_ad_rgb"
    assert B.requested_variant(None, {}) is None
    with pytest.raises(B.BackendError, match="IBL_DR_VARIANT"):
        B.requested_variant(None, {B.VARIANT_ENV: "llvm_rgb_typo"})


def test_gl_platform_selection():
    env: dict = {}
    assert B.configure_gl(env) == "egl" and env["PYOPENGL_PLATFORM"] == "egl"
    assert B.configure_gl({"DISPLAY": ":0"}) is None
    assert B.configure_gl({"WAYLAND_DISPLAY": "wayland-0"}) is None
    assert B.configure_gl({"PYOPENGL_PLATFORM": "osmesa"}) == "osmesa"


def _run(code: str, **env) -> subprocess.CompletedProcess:
    e = {
        k: v
        for k, v in os.environ.items()
        if k
        not in (
            "DRJIT_LIBLLVM_PATH",
            "DISPLAY",
            "WAYLAND_DISPLAY",
            "PYOPENGL_PLATFORM",
            B.VARIANT_ENV,
        )
    }
    e.update(env)
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=e, timeout=120
    )


def test_import_sets_environment_before_drjit():
    r = _run(
        "import os, sys, ibl_dr; assert 'drjit' not in sys.modules; "
        "print(os.environ['DRJIT_LIBLLVM_PATH']); print(os.environ['PYOPENGL_PLATFORM'])"
    )
    assert r.returncode == 0, r.stderr
    path, platform = r.stdout.split()
    assert B._major_from_name(path) >= B.MIN_LLVM_MAJOR and platform == "egl"


@pytest.mark.mitsuba
def test_mitsuba_gateway_picks_llvm_without_gpu_and_renders():
    r = _run(
        "from ibl_dr.core import backend; mi = backend.mitsuba(); "
        "import drjit as dr; print(backend.active_variant(), "
        "dr.has_backend(dr.JitBackend.CUDA)); "
        "s = mi.load_dict({'type': 'scene', 'e': {'type': 'constant'}, "
        "'i': {'type': 'path'}, 'c': {'type': 'perspective', "
        "'film': {'type': 'hdrfilm', 'width': 8, 'height': 8}}}); "
        "img = mi.render(s, spp=4); import numpy as np; print(float(np.array(img).mean()))"
    )
    assert r.returncode == 0, r.stderr
    variant, cuda, mean = r.stdout.split()
    expected = "cuda_ad_rgb" if cuda == "True" else "llvm_ad_rgb"
    assert variant == expected and abs(float(mean) - 1.0) < 1e-5


@pytest.mark.mitsuba
def test_variant_override_reaches_mitsuba():
    r = _run(
        "from ibl_dr.core import backend; backend.mitsuba(); print(backend.active_variant())",
        IBL_DR_VARIANT="scalar_rgb",
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "scalar_rgb"


@pytest.mark.gpu
def test_cuda_variant_on_a_gpu():
    r = _run("import drjit as dr; print(dr.has_backend(dr.JitBackend.CUDA))")
    if r.stdout.strip() != "True":
        pytest.skip("no CUDA device usable here")
    r = _run("from ibl_dr.core import backend; backend.mitsuba(); print(backend.active_variant())")
    assert r.stdout.strip() == "cuda_ad_rgb", r.stderr


def test_machine_names_its_widest_vector_instruction_set():

    assert simd_level(["sse4_2", "avx", "avx2", "avx512f", "avx512vl"]) == "AVX-512"
    assert simd_level(["sse4_2", "avx", "avx2", "fma"]) == "AVX2"
    assert simd_level(["sse4_2"]) == "SSE4.2" and simd_level([]) == "other"
    d = describe()
    assert f"{d['cpu']} ({d['simd']}), {d['cores']} cores" in one_line()
