"""``ibl-dr env``: the back ends in use (versions, the Mitsuba variant, Dr.Jit's CUDA and threads,
the LLVM and OpenGL platform settings) as JSON."""

from __future__ import annotations

import json
import os

from ibl_dr import __version__
from ibl_dr.core import backend


def command(args) -> int:
    """``ibl-dr env``: print the back ends in use."""
    mi = backend.mitsuba(args.variant)
    import drjit as dr  # after backend.mitsuba: it sets Dr.Jit's LLVM path and the variant

    info = {
        "ibl_dr": __version__,
        "mitsuba": mi.__version__,
        "drjit": dr.__version__,
        "variant": backend.active_variant(),
        "DRJIT_LIBLLVM_PATH": os.environ.get("DRJIT_LIBLLVM_PATH"),
        "PYOPENGL_PLATFORM": os.environ.get("PYOPENGL_PLATFORM"),
        "cuda_usable": bool(dr.has_backend(dr.JitBackend.CUDA)),
        "threads": dr.thread_count(),
    }
    print(json.dumps(info, indent=2))
    return 0
