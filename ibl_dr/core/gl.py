"""A small headless OpenGL layer: the offscreen context and the float framebuffer.

Plain PyOpenGL (OpenGL ≥ 3.3 core, GLSL 3.30) on an offscreen context made through pyrender's
platform classes (EGL; OSMesa if ``PYOPENGL_PLATFORM=osmesa``); pyrender's scene graph is not
needed, and a ``pyrender.Renderer`` can still be created while a :class:`GLContext` is current.
Shader programs and mesh vertex arrays: :mod:`ibl_dr.core.gl_draw`.

* :class:`GLContext` destroys only its own EGL context and terminates the display (shared by
  every pyrender ``EGLPlatform`` on a device) when the last context it made closes; do not mix
  it with a ``pyrender.OffscreenRenderer`` in one process.
* Everything draws into :class:`FloatFramebuffer` (RGBA32F colour texture +
  ``GL_DEPTH24_STENCIL8``), read back unclamped as float32 ``(H, W, C)``, row 0 at the top;
  :meth:`FloatFramebuffer.clear` re-enables the write masks first.

Why (Mesa 22.3 llvmpipe, pyrender2 0.2.2, PyOpenGL 3.1.10): docs/RENDER.md, "The GL layer".
GL objects belong to the context current when they were made; make that context current before
using or deleting them.
"""

from __future__ import annotations

import os
import re
import sys

import numpy as np

from ibl_dr.core.backend import BackendError

#: What to install when no EGL/GL is available (Debian/Ubuntu package names).
EGL_INSTALL_HINT = (
    "install Mesa's EGL and GL drivers, e.g. `apt-get install -y libegl1 libegl-mesa0 "
    "libgl1-mesa-dri libgl1` (Debian 12 / Ubuntu), and run with PYOPENGL_PLATFORM=egl "
    "(set automatically by `import ibl_dr` when there is no display)"
)
OSMESA_INSTALL_HINT = "install OSMesa, e.g. `apt-get install -y libosmesa6`"
#: Oldest OpenGL version the shaders here need (GLSL 3.30 core).
MIN_GL_VERSION = (3, 3)

_GL_IMPORT_ERROR: BaseException | None = None
try:  # the platform (EGL) library is loaded here; a missing libEGL fails on this import
    from OpenGL import GL
except Exception as _exc:  # reported by GLContext, with what to install
    GL = None  # type: ignore[assignment]
    _GL_IMPORT_ERROR = _exc


def require_gl() -> None:
    """Raise :class:`~ibl_dr.core.backend.BackendError` (what to install) if PyOpenGL could not
    load its platform."""
    if GL is None:
        raise BackendError(f"OpenGL is unavailable: {_GL_IMPORT_ERROR}; {EGL_INSTALL_HINT}")


# --------------------------------------------------------------------------- context

#: Live EGL contexts made by GLContext, per device index (see the module docstring).
_EGL_LIVE: dict[int, int] = {}


def _platform_name() -> str:
    """The PyOpenGL platform in force, choosing EGL if none was chosen and GL is not loaded."""
    name = os.environ.get("PYOPENGL_PLATFORM")
    if not name:
        if "OpenGL" in sys.modules:
            raise BackendError(
                "PYOPENGL_PLATFORM is not set and PyOpenGL is already imported (with its "
                "default, display-bound platform); set PYOPENGL_PLATFORM=egl before importing "
                "OpenGL/pyrender, or import ibl_dr first"
            )
        os.environ["PYOPENGL_PLATFORM"] = name = "egl"
    return name.lower()


def _gl_version(s: str) -> tuple[int, int]:
    m = re.match(r"\s*(?:OpenGL(?: ES)?\s*)?(\d+)\.(\d+)", s)
    return (int(m.group(1)), int(m.group(2))) if m else (0, 0)


class GLContext:
    """An offscreen OpenGL (≥ 3.3 core; 4.1 core is requested) context, current after creation.

    ``device_id``: EGL device index (default ``$EGL_DEVICE_ID`` or 0). Raises
    :class:`~ibl_dr.core.backend.BackendError` naming what to install when EGL/GL is missing or no
    context can be made. Use as a context manager (``with GLContext() as ctx:``; made current
    on entry, closed on exit) or call :meth:`close` yourself."""

    def __init__(self, *, device_id: int | None = None):
        self.platform = _platform_name()
        hint = OSMESA_INSTALL_HINT if self.platform == "osmesa" else EGL_INSTALL_HINT
        if self.platform not in ("egl", "osmesa"):
            raise BackendError(
                f"PYOPENGL_PLATFORM={self.platform!r} cannot make an offscreen context "
                f"(supported: egl, osmesa); {EGL_INSTALL_HINT}"
            )
        if _GL_IMPORT_ERROR is not None:
            raise BackendError(
                f"PyOpenGL could not load the {self.platform} platform "
                f"({type(_GL_IMPORT_ERROR).__name__}: {_GL_IMPORT_ERROR}); {hint}"
            ) from _GL_IMPORT_ERROR
        self.device_id = int(
            os.environ.get("EGL_DEVICE_ID", "0") if device_id is None else device_id
        )
        self._closed = False
        try:
            if self.platform == "egl":
                from pyrender.platforms import egl as pegl

                devices = pegl.query_devices() if pegl._eglQueryDevicesEXT else [None]
                if not devices:
                    raise BackendError(f"EGL reports no devices; {EGL_INSTALL_HINT}")
                if self.device_id >= len(devices):
                    raise BackendError(
                        f"EGL device {self.device_id} requested, {len(devices)} available"
                    )
                device = devices[self.device_id] or pegl.EGLDevice(None)
                self._platform = pegl.EGLPlatform(1, 1, device=device)
            else:
                from pyrender.platforms.osmesa import OSMesaPlatform

                self._platform = OSMesaPlatform(1, 1)
            self._platform.init_context()
            if self.platform == "egl":
                _EGL_LIVE[self.device_id] = _EGL_LIVE.get(self.device_id, 0) + 1
            self._platform.make_current()
            self.version = GL.glGetString(GL.GL_VERSION).decode()
            self.renderer = GL.glGetString(GL.GL_RENDERER).decode()
            self.vendor = GL.glGetString(GL.GL_VENDOR).decode()
            self.glsl_version = GL.glGetString(GL.GL_SHADING_LANGUAGE_VERSION).decode()
        except BackendError:
            raise
        except Exception as exc:  # pyrender asserts, EGLError, OSError, ImportError, ...
            detail = f"{type(exc).__name__}: {exc}".strip().rstrip(":")
            raise BackendError(
                f"no offscreen OpenGL context via {self.platform} ({detail}); {hint}"
            ) from exc
        if _gl_version(self.version) < MIN_GL_VERSION:
            version = self.version
            self.close()
            raise BackendError(
                f"OpenGL {version} is too old: need {MIN_GL_VERSION[0]}.{MIN_GL_VERSION[1]} core "
                f"(Mesa llvmpipe gives 4.5); {hint}"
            )

    # -- state
    @property
    def closed(self) -> bool:
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("GLContext is closed")

    def make_current(self) -> GLContext:
        """Make this context current on the calling thread; returns self."""
        self._check_open()
        self._platform.make_current()
        return self

    def release(self) -> None:
        """Make no context current on this thread (EGL; a no-op on OSMesa). The context lives
        on: :meth:`make_current` brings it back."""
        self._check_open()
        if self.platform == "egl":
            from OpenGL import EGL

            p = self._platform
            EGL.eglMakeCurrent(
                p._egl_display, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, EGL.EGL_NO_CONTEXT
            )

    def close(self) -> None:
        """Destroy the context (idempotent). The EGL display is terminated only when the last
        context this module made on it closes."""
        if self._closed:
            return
        self._closed = True
        if self.platform != "egl":
            self._platform.delete_context()
            return
        from OpenGL import EGL

        p = self._platform
        display, context = p._egl_display, p._egl_context
        p._egl_display = p._egl_context = None  # so pyrender never terminates it behind us
        if display is None:
            return
        EGL.eglMakeCurrent(display, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, EGL.EGL_NO_CONTEXT)
        if context is not None:
            EGL.eglDestroyContext(display, context)
        _EGL_LIVE[self.device_id] = _EGL_LIVE.get(self.device_id, 1) - 1
        if _EGL_LIVE[self.device_id] <= 0:
            del _EGL_LIVE[self.device_id]
            EGL.eglTerminate(display)

    def __enter__(self) -> GLContext:
        return self.make_current()

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else f"{self.version}, {self.renderer}"
        return f"GLContext({self.platform}, {state})"


# --------------------------------------------------------------------------- matrices


def perspective(fov_y_deg: float, aspect: float, near: float, far: float) -> np.ndarray:
    """OpenGL ``clip_from_camera`` (4×4 float64) of a symmetric frustum: camera looks down −Z,
    depth maps ``[near, far]`` to NDC ``[−1, 1]``."""
    if not (0 < near < far) or not (0 < fov_y_deg < 180) or aspect <= 0:
        raise ValueError(
            f"perspective: need 0 < near < far, 0 < fov < 180°, aspect > 0; got "
            f"fov={fov_y_deg}, aspect={aspect}, near={near}, far={far}"
        )
    f = 1.0 / np.tan(np.radians(fov_y_deg) / 2)
    m = np.zeros((4, 4))
    m[0, 0], m[1, 1] = f / aspect, f
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


# --------------------------------------------------------------------------- framebuffer

_FB_STATUS = {
    0x8CD6: "GL_FRAMEBUFFER_INCOMPLETE_ATTACHMENT",
    0x8CD7: "GL_FRAMEBUFFER_INCOMPLETE_MISSING_ATTACHMENT",
    0x8CDB: "GL_FRAMEBUFFER_INCOMPLETE_DRAW_BUFFER",
    0x8CDC: "GL_FRAMEBUFFER_INCOMPLETE_READ_BUFFER",
    0x8CDD: "GL_FRAMEBUFFER_UNSUPPORTED",
    0x8D56: "GL_FRAMEBUFFER_INCOMPLETE_MULTISAMPLE",
    0x8219: "GL_FRAMEBUFFER_UNDEFINED",
}


class FloatFramebuffer:
    """An offscreen render target: RGBA32F colour texture (unclamped, no 8-bit anywhere) and a
    ``GL_DEPTH24_STENCIL8`` renderbuffer (8 stencil bits for shadow volumes).

    Needs a current context. Images come back as numpy arrays with row 0 at the *top* (GL's
    bottom-up rows flipped)."""

    def __init__(self, width: int, height: int):
        require_gl()
        width, height = int(width), int(height)
        limit = int(GL.glGetIntegerv(GL.GL_MAX_RENDERBUFFER_SIZE))
        if not (0 < width <= limit and 0 < height <= limit):
            raise ValueError(f"FloatFramebuffer: size {width}×{height} outside [1, {limit}]")
        self.width, self.height = width, height
        self.fbo = int(GL.glGenFramebuffers(1))
        self.color_texture = int(GL.glGenTextures(1))
        self.depth_stencil = int(GL.glGenRenderbuffers(1))
        GL.glBindTexture(GL.GL_TEXTURE_2D, self.color_texture)
        GL.glTexImage2D(
            GL.GL_TEXTURE_2D, 0, GL.GL_RGBA32F, width, height, 0, GL.GL_RGBA, GL.GL_FLOAT, None
        )
        for key in (GL.GL_TEXTURE_MIN_FILTER, GL.GL_TEXTURE_MAG_FILTER):
            GL.glTexParameteri(GL.GL_TEXTURE_2D, key, GL.GL_NEAREST)
        for key in (GL.GL_TEXTURE_WRAP_S, GL.GL_TEXTURE_WRAP_T):
            GL.glTexParameteri(GL.GL_TEXTURE_2D, key, GL.GL_CLAMP_TO_EDGE)
        GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, self.depth_stencil)
        GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_DEPTH24_STENCIL8, width, height)
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, 0)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo)
        GL.glFramebufferTexture2D(
            GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_TEXTURE_2D, self.color_texture, 0
        )
        GL.glFramebufferRenderbuffer(
            GL.GL_FRAMEBUFFER,
            GL.GL_DEPTH_STENCIL_ATTACHMENT,
            GL.GL_RENDERBUFFER,
            self.depth_stencil,
        )
        GL.glDrawBuffers(1, [GL.GL_COLOR_ATTACHMENT0])
        GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT0)
        status = int(GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER))
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
        if status != GL.GL_FRAMEBUFFER_COMPLETE:
            self.delete()
            raise BackendError(
                f"framebuffer RGBA32F + DEPTH24_STENCIL8 ({width}×{height}) is incomplete: "
                f"{_FB_STATUS.get(status, hex(status))}; this GL driver cannot render to float "
                f"targets; {EGL_INSTALL_HINT}"
            )

    def bind(self) -> None:
        """Draw (and read) into this framebuffer, with the viewport covering it."""
        self._check()
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo)
        GL.glViewport(0, 0, self.width, self.height)

    @staticmethod
    def unbind() -> None:
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)

    def clear(self, color=(0.0, 0.0, 0.0, 0.0), depth: float = 1.0, stencil: int = 0) -> None:
        """Bind and clear colour (any float values, e.g. > 1), depth and stencil. Write masks are
        enabled first (``glClear`` honours them)."""
        c = np.broadcast_to(np.asarray(color, dtype=np.float64), (4,))
        self.bind()
        GL.glColorMask(GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE)
        GL.glDepthMask(GL.GL_TRUE)
        GL.glStencilMask(0xFF)
        GL.glClearColor(*(float(x) for x in c))
        GL.glClearDepth(float(depth))
        GL.glClearStencil(int(stencil))
        GL.glClear(GL.GL_COLOR_BUFFER_BIT | GL.GL_DEPTH_BUFFER_BIT | GL.GL_STENCIL_BUFFER_BIT)

    def _read(self, fmt, gltype, dtype, channels: int) -> np.ndarray:
        self._check()
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self.fbo)
        if fmt in (GL.GL_RGBA, GL.GL_RGB, GL.GL_RED):
            GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT0)
            GL.glClampColor(GL.GL_CLAMP_READ_COLOR, GL.GL_FALSE)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
        shape = (self.height, self.width) + ((channels,) if channels > 1 else ())
        out = np.empty(shape, dtype=dtype)
        GL.glReadPixels(0, 0, self.width, self.height, fmt, gltype, out)
        return np.ascontiguousarray(out[::-1])

    def read_rgba(self) -> np.ndarray:
        """``(H, W, 4)`` float32 colour, row 0 at the top."""
        return self._read(GL.GL_RGBA, GL.GL_FLOAT, np.float32, 4)

    def read_red(self) -> np.ndarray:
        """``(H, W)`` float32 red channel, row 0 at the top."""
        return self._read(GL.GL_RED, GL.GL_FLOAT, np.float32, 1)

    def read_color(self) -> np.ndarray:
        """``(H, W, 3)`` float32 colour (RGB), row 0 at the top."""
        return np.ascontiguousarray(self.read_rgba()[..., :3])

    def read_depth(self) -> np.ndarray:
        """``(H, W)`` float32 window depth in [0, 1] (1 = far plane / cleared), row 0 at the top."""
        return self._read(GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT, np.float32, 1)

    def read_stencil(self) -> np.ndarray:
        """``(H, W)`` uint8 stencil values, row 0 at the top."""
        return self._read(GL.GL_STENCIL_INDEX, GL.GL_UNSIGNED_BYTE, np.uint8, 1)

    def _check(self) -> None:
        if self.fbo is None:
            raise RuntimeError("FloatFramebuffer was deleted")

    def delete(self) -> None:
        """Free the GL objects (idempotent); the context that made them must be current."""
        if self.fbo is None:
            return
        GL.glDeleteFramebuffers(1, [self.fbo])
        GL.glDeleteTextures(1, [self.color_texture])
        GL.glDeleteRenderbuffers(1, [self.depth_stencil])
        self.fbo = self.color_texture = self.depth_stencil = None

    def __enter__(self) -> FloatFramebuffer:
        return self

    def __exit__(self, *exc) -> None:
        self.delete()
