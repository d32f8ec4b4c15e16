"""Compute back ends: the libLLVM that Dr.Jit drives, the Mitsuba variant, headless OpenGL.

Everything here runs *before* ``drjit`` or ``OpenGL`` is imported, because both read their
configuration from the environment exactly once, at import time:

* ``DRJIT_LIBLLVM_PATH`` — Dr.Jit 1.5's LLVM back end aborts the whole process on libLLVM
  14–16 (``LLVM ERROR: Cannot select ... fminimum``); it needs ≥ 17 (19 is tested). We look for
  the newest usable libLLVM and set the variable unless the user already set it.
* ``PYOPENGL_PLATFORM`` — with no X11/Wayland display we select EGL (Mesa llvmpipe here).

The Mitsuba variant is ``cuda_ad_rgb`` when a CUDA device is usable, else ``llvm_ad_rgb``;
``IBL_DR_VARIANT`` (or the CLI's ``--variant``) overrides it. Nothing imports ``mitsuba`` except
through :func:`mitsuba`, so the numpy-only parts of the package work without any of this.
"""

from __future__ import annotations

import glob
import logging
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

#: Oldest libLLVM major version Dr.Jit 1.5 can drive here (14, 15, 16 abort the process).
MIN_LLVM_MAJOR = 17
VARIANT_ENV = "IBL_DR_VARIANT"
SUPPORTED_VARIANTS = ("llvm_ad_rgb", "cuda_ad_rgb", "scalar_rgb")
INSTALL_HINT = (
    "install a libLLVM >= 17 (tested: 19), e.g. `apt-get install -y libllvm19` on Debian 12 / "
    "Ubuntu 24.04, or set DRJIT_LIBLLVM_PATH to its libLLVM shared object"
)

_LIB_DIRS = (
    "/usr/lib/x86_64-linux-gnu",
    "/usr/lib/aarch64-linux-gnu",
    "/usr/lib64",
    "/usr/lib",
    "/usr/local/lib",
    "/opt/homebrew/opt/llvm/lib",
    "/usr/local/opt/llvm/lib",
)


class BackendError(RuntimeError):
    """A compute back end (libLLVM, CUDA, EGL) is missing or unusable; the message says what to
    install."""


@dataclass(frozen=True)
class LLVMLibrary:
    path: Path
    major: int


def _major_from_name(path: str) -> int | None:
    """Major version from a libLLVM file name or its llvm-N directory, e.g.
    ``libLLVM-19.so`` → 19, ``libLLVM.so.19.1`` → 19, ``/usr/lib/llvm-18/lib/libLLVM.so`` → 18."""
    name = os.path.basename(path)
    for pattern in (r"libLLVM-(\d+)", r"libLLVM\.so\.(\d+)", r"libLLVM\.(\d+)\.dylib"):
        m = re.search(pattern, name)
        if m:
            return int(m.group(1))
    m = re.search(r"llvm[-@]?(\d+)", path)
    return int(m.group(1)) if m else None


def find_libllvm(search_dirs: tuple[str, ...] | None = None) -> list[LLVMLibrary]:
    """All libLLVM shared objects with major ≥ :data:`MIN_LLVM_MAJOR`, newest first.

    ``search_dirs`` replaces the default system directories (for tests)."""
    dirs = _LIB_DIRS if search_dirs is None else search_dirs
    found: dict[Path, int] = {}
    for d in dirs:
        patterns = [
            os.path.join(d, "libLLVM-*.so*"),
            os.path.join(d, "libLLVM.so.*"),
            os.path.join(d, "llvm-*", "lib", "libLLVM*.so*"),
            os.path.join(d, "libLLVM*.dylib"),
        ]
        for pattern in patterns:
            for p in glob.glob(pattern):
                major = _major_from_name(p)
                if major is not None and major >= MIN_LLVM_MAJOR and os.path.isfile(p):
                    found.setdefault(Path(p).resolve(), major)
    libs = [LLVMLibrary(p, m) for p, m in found.items()]
    return sorted(libs, key=lambda lib: (-lib.major, str(lib.path)))


def configure_llvm(environ: dict | None = None, search_dirs: tuple[str, ...] | None = None) -> str:
    """Set ``DRJIT_LIBLLVM_PATH`` to the newest usable libLLVM unless already set.

    Returns the path in force. Raises :class:`BackendError` naming the package to install when
    none is found, or when a user-set path does not exist."""
    env = os.environ if environ is None else environ
    user = env.get("DRJIT_LIBLLVM_PATH")
    if user:
        if not os.path.isfile(user):
            raise BackendError(f"DRJIT_LIBLLVM_PATH={user!r} does not exist; {INSTALL_HINT}")
        major = _major_from_name(user)
        if major is not None and major < MIN_LLVM_MAJOR:
            raise BackendError(
                f"DRJIT_LIBLLVM_PATH={user!r} is libLLVM {major}; Dr.Jit 1.5 aborts on libLLVM "
                f"< {MIN_LLVM_MAJOR}: {INSTALL_HINT}"
            )
        return user
    libs = find_libllvm(search_dirs)
    if not libs:
        raise BackendError(f"no libLLVM >= {MIN_LLVM_MAJOR} found for Dr.Jit: {INSTALL_HINT}")
    env["DRJIT_LIBLLVM_PATH"] = str(libs[0].path)
    return str(libs[0].path)


def configure_gl(environ: dict | None = None) -> str | None:
    """Select EGL for PyOpenGL when there is no display and the user chose nothing.

    Returns the platform in force (``None``: PyOpenGL's default, a display exists)."""
    env = os.environ if environ is None else environ
    if env.get("PYOPENGL_PLATFORM"):
        return env["PYOPENGL_PLATFORM"]
    if not env.get("DISPLAY") and not env.get("WAYLAND_DISPLAY"):
        env["PYOPENGL_PLATFORM"] = "egl"
        return "egl"
    return None


def requested_variant(cli_variant: str | None = None, environ: dict | None = None) -> str | None:
    """The variant the user asked for (CLI flag over ``IBL_DR_VARIANT``), validated; or None."""
    env = os.environ if environ is None else environ
    v = cli_variant or env.get(VARIANT_ENV) or None
    if v is not None and v not in SUPPORTED_VARIANTS:
        raise BackendError(
            f"unknown Mitsuba variant {v!r} (from {'--variant' if cli_variant else VARIANT_ENV}); "
            f"choose one of {', '.join(SUPPORTED_VARIANTS)}"
        )
    return v


def choose_variant(cuda_usable: bool, requested: str | None = None) -> str:
    """``requested`` if given (``cuda_ad_rgb`` without a usable GPU is an error), else
    ``cuda_ad_rgb`` with a GPU and ``llvm_ad_rgb`` without."""
    if requested is not None:
        if requested.startswith("cuda") and not cuda_usable:
            raise BackendError(
                f"variant {requested!r} was requested but no CUDA device is usable "
                "(no NVIDIA driver / GPU visible to Dr.Jit)"
            )
        return requested
    return "cuda_ad_rgb" if cuda_usable else "llvm_ad_rgb"


_STATE: dict = {}


def mitsuba(variant: str | None = None):
    """Import Mitsuba with the chosen variant set and return the module.

    The first call decides the variant for the process; later calls with another variant
    raise (Mitsuba variants cannot be mixed in one set of kernels safely)."""
    if "mi" in _STATE:
        if variant is not None and variant != _STATE["variant"]:
            import mitsuba as mi_mod

            mi_mod.set_variant(variant)
            _STATE["variant"] = variant
        return _STATE["mi"]
    requested = requested_variant(variant)
    if requested is None or requested.startswith("llvm"):
        if "drjit" in sys.modules and not os.environ.get("DRJIT_LIBLLVM_PATH"):
            log.warning("drjit was imported before ibl_dr could set DRJIT_LIBLLVM_PATH")
        configure_llvm()
    import drjit as dr
    import mitsuba as mi_mod

    cuda = bool(dr.has_backend(dr.JitBackend.CUDA))
    chosen = choose_variant(cuda, requested)
    if chosen.startswith("llvm") and not dr.has_backend(dr.JitBackend.LLVM):
        raise BackendError(
            "Dr.Jit's LLVM back end is inactive with "
            f"DRJIT_LIBLLVM_PATH={os.environ.get('DRJIT_LIBLLVM_PATH')!r}; {INSTALL_HINT}"
        )
    mi_mod.set_variant(chosen)
    _STATE.update(mi=mi_mod, variant=chosen)
    log.info("Mitsuba %s, variant %s", mi_mod.__version__, chosen)
    return mi_mod


def active_variant() -> str | None:
    """The variant set by :func:`mitsuba`, or None before the first call."""
    return _STATE.get("variant")


def bootstrap() -> None:
    """Environment set-up done at ``import ibl_dr``: GL platform, and the libLLVM path when one
    exists (a missing one is reported when Mitsuba is first needed, see :func:`mitsuba`)."""
    configure_gl()
    try:
        if not (os.environ.get(VARIANT_ENV, "").startswith("cuda")):
            configure_llvm()
    except BackendError as exc:
        log.debug("libLLVM not configured at import: %s", exc)
