"""A small headless OpenGL layer: context, float framebuffer, shader program, mesh buffers.

Plain PyOpenGL on an offscreen context made through pyrender's platform classes (EGL; OSMesa if
``PYOPENGL_PLATFORM=osmesa``). pyrender's scene graph is not needed; a ``pyrender.Renderer`` can
still be created while a :class:`GLContext` is current.

Facts this module is built around (Mesa 22.3 llvmpipe, pyrender2 0.2.2, PyOpenGL 3.1.10):

* pyrender's EGL context is *surfaceless* (``EGL_NO_SURFACE``): there is no default framebuffer
  worth drawing into, and pyrender's own framebuffers have no stencil and read back 8-bit.
  Everything here draws into :class:`FloatFramebuffer` (RGBA32F colour texture +
  ``GL_DEPTH24_STENCIL8`` renderbuffer), read back as float32, unclamped.
* Every pyrender ``EGLPlatform`` on a device shares one ``EGLDisplay``, and pyrender's
  ``delete_context`` calls ``eglTerminate`` on it — which kills *every* other context on that
  display (``EGL_BAD_DISPLAY`` on the next ``make_current``). :class:`GLContext` therefore
  destroys only its own context and terminates the display when the last one it made closes.
  Deleting a ``pyrender.OffscreenRenderer`` (or letting it be garbage collected) still
  terminates the display under our contexts: do not mix the two in one process.
* PyOpenGL's ``glReadPixels`` returns an array shaped ``(width, height, C)`` for row-major
  ``(height, width, C)`` memory; we read into a preallocated ``(H, W, C)`` array instead.
* pyrender's ``ShaderProgram.set_uniform`` swallows every error (a misspelt uniform is silently
  ignored); :class:`ShaderProgram` here raises, naming the active uniforms.
* ``glClear`` honours the colour/depth/stencil write masks; :meth:`FloatFramebuffer.clear`
  re-enables them first, so a pass that left ``glDepthMask(False)`` cannot break the next clear.

GL objects (framebuffers, vertex arrays) belong to the context current when they were made;
make that context current before using or deleting them. Attribute locations of
:class:`MeshBuffers` match pyrender's defines for a mesh with normals: position 0, normal 1.
"""

from __future__ import annotations

import ctypes
import os
import re
import sys
from dataclasses import dataclass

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
POSITION_LOCATION = 0
NORMAL_LOCATION = 1
EXTRA_LOCATION = 2

_GL_IMPORT_ERROR: BaseException | None = None
try:  # the platform (EGL) library is loaded here; a missing libEGL fails on this import
    from OpenGL import GL
except Exception as _exc:  # reported by GLContext, with what to install
    GL = None  # type: ignore[assignment]
    _GL_IMPORT_ERROR = _exc


#: Vertex shader passing world position and normal on (``v_world``, ``v_normal``) for meshes
#: already in world space (:class:`MeshBuffers` locations); ``clip_from_world`` 4×4.
WORLD_VERTEX_SHADER = """#version 330 core
layout(location = 0) in vec3 position;
layout(location = 1) in vec3 normal;
uniform mat4 clip_from_world;
out vec3 v_world;
out vec3 v_normal;
void main() {
    v_world = position;
    v_normal = normal;
    gl_Position = clip_from_world * vec4(position, 1.0);
}
"""


class ShaderError(RuntimeError):
    """A GLSL shader failed to compile or a program failed to link; the message holds the
    driver's log and the offending source lines."""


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
        if GL is None:
            raise BackendError(f"OpenGL is unavailable: {_GL_IMPORT_ERROR}; {EGL_INSTALL_HINT}")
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


# --------------------------------------------------------------------------- shaders


@dataclass(frozen=True)
class Uniform:
    location: int
    gl_type: int
    size: int  # array length (1 for a non-array)


def _annotate(source: str, log: str) -> str:
    """The driver's log followed by the source lines it names (Mesa: ``0:LINE(COL): error``;
    NVIDIA: ``0(LINE) : error``), numbered."""
    lines = source.splitlines()
    named = sorted({int(m.group(1)) for m in re.finditer(r"^\s*\d+[:(](\d+)[()]", log, flags=re.M)})
    shown = [f"{n:4d} | {lines[n - 1]}" for n in named if 1 <= n <= len(lines)]
    if not shown:  # no line numbers understood: show the whole source, numbered
        shown = [f"{n:4d} | {s}" for n, s in enumerate(lines, 1)]
    return log.strip() + "\n" + "\n".join(shown)


class ShaderProgram:
    """A linked GLSL program from vertex + fragment (+ optional geometry) sources.

    Raises :class:`ShaderError` with the driver's log and the source lines it points at. Needs a
    current context. :meth:`set_uniform` checks names and types against the program's active
    uniforms (a uniform the compiler removed as unused is *not* active)."""

    def __init__(
        self, vertex: str, fragment: str, *, geometry: str | None = None, name: str = "program"
    ):
        if GL is None:
            raise BackendError(f"OpenGL is unavailable: {_GL_IMPORT_ERROR}; {EGL_INSTALL_HINT}")
        self.name = name
        stages = [("vertex", GL.GL_VERTEX_SHADER, vertex)]
        if geometry is not None:
            stages.append(("geometry", GL.GL_GEOMETRY_SHADER, geometry))
        stages.append(("fragment", GL.GL_FRAGMENT_SHADER, fragment))
        shaders = []
        try:
            for stage, kind, src in stages:
                shaders.append(self._compile(stage, kind, src))
            self.program = int(GL.glCreateProgram())
            for s in shaders:
                GL.glAttachShader(self.program, s)
            GL.glLinkProgram(self.program)
            if not GL.glGetProgramiv(self.program, GL.GL_LINK_STATUS):
                log = GL.glGetProgramInfoLog(self.program)
                log = log.decode(errors="replace") if isinstance(log, bytes) else str(log)
                GL.glDeleteProgram(self.program)
                self.program = None
                raise ShaderError(f"{name}: link failed:\n{log.strip()}")
        finally:
            for s in shaders:
                GL.glDeleteShader(s)  # flagged; freed with the program
        self.uniforms: dict[str, Uniform] = {}
        for i in range(int(GL.glGetProgramiv(self.program, GL.GL_ACTIVE_UNIFORMS))):
            raw, size, gl_type = GL.glGetActiveUniform(self.program, i)
            uname = raw.decode() if isinstance(raw, bytes) else str(raw)
            loc = int(GL.glGetUniformLocation(self.program, uname))
            u = Uniform(loc, int(gl_type), int(size))
            self.uniforms[uname] = u
            if uname.endswith("[0]"):
                self.uniforms[uname[:-3]] = u

    def _compile(self, stage: str, kind, source: str) -> int:
        s = int(GL.glCreateShader(kind))
        GL.glShaderSource(s, source)
        GL.glCompileShader(s)
        if not GL.glGetShaderiv(s, GL.GL_COMPILE_STATUS):
            log = GL.glGetShaderInfoLog(s)
            log = log.decode(errors="replace") if isinstance(log, bytes) else str(log)
            GL.glDeleteShader(s)
            msg = f"{self.name}: {stage} shader failed to compile:\n" + _annotate(source, log)
            raise ShaderError(msg)
        return s

    def use(self) -> None:
        if self.program is None:
            raise RuntimeError(f"{self.name}: program was deleted")
        GL.glUseProgram(self.program)

    def set_uniform(self, name: str, value) -> None:
        """Set an active uniform of the program (which is made current): float/int/bool
        scalars, vec2–4 / ivec / uvec (arrays: ``(N, k)``), mat3/mat4 (row-major numpy, e.g. a
        ``clip_from_world``; uploaded transposed), samplers (texture unit as int)."""
        u = self.uniforms.get(name)
        if u is None:
            active = ", ".join(sorted(k for k in self.uniforms if not k.endswith("]"))) or "none"
            raise KeyError(
                f"{self.name}: no active uniform {name!r} (unused uniforms are removed by the "
                f"compiler); active: {active}"
            )
        self.use()
        setter, dtype, comps = _uniform_setter(u.gl_type)
        a = np.asarray(value, dtype=dtype)
        if setter is None:
            raise TypeError(f"{self.name}: uniform {name!r} has unsupported GL type {u.gl_type}")
        if a.size % comps:
            raise ValueError(f"{self.name}: uniform {name!r} needs a multiple of {comps} values")
        count = a.size // comps
        if count > u.size:
            raise ValueError(f"{self.name}: {count} values for uniform {name!r}[{u.size}]")
        flat = np.ascontiguousarray(a.reshape(count, comps))
        if comps in (9, 16):
            setter(u.location, count, GL.GL_TRUE, flat)
        else:
            setter(u.location, count, flat)

    def delete(self) -> None:
        if self.program is not None:
            GL.glDeleteProgram(self.program)
            self.program = None


def _uniform_setter(gl_type: int):
    """(glUniform*v function, numpy dtype, components) for a GL uniform type."""
    table = {
        GL.GL_FLOAT: (GL.glUniform1fv, np.float32, 1),
        GL.GL_FLOAT_VEC2: (GL.glUniform2fv, np.float32, 2),
        GL.GL_FLOAT_VEC3: (GL.glUniform3fv, np.float32, 3),
        GL.GL_FLOAT_VEC4: (GL.glUniform4fv, np.float32, 4),
        GL.GL_INT: (GL.glUniform1iv, np.int32, 1),
        GL.GL_INT_VEC2: (GL.glUniform2iv, np.int32, 2),
        GL.GL_INT_VEC3: (GL.glUniform3iv, np.int32, 3),
        GL.GL_INT_VEC4: (GL.glUniform4iv, np.int32, 4),
        GL.GL_BOOL: (GL.glUniform1iv, np.int32, 1),
        GL.GL_UNSIGNED_INT: (GL.glUniform1uiv, np.uint32, 1),
        GL.GL_FLOAT_MAT3: (GL.glUniformMatrix3fv, np.float32, 9),
        GL.GL_FLOAT_MAT4: (GL.glUniformMatrix4fv, np.float32, 16),
    }
    if gl_type in table:
        return table[gl_type]
    samplers = {
        GL.GL_SAMPLER_2D,
        GL.GL_SAMPLER_CUBE,
        GL.GL_SAMPLER_2D_SHADOW,
        GL.GL_SAMPLER_3D,
        GL.GL_SAMPLER_2D_ARRAY,
    }
    if gl_type in samplers:
        return GL.glUniform1iv, np.int32, 1
    return None, np.float32, 1


# --------------------------------------------------------------------------- meshes


class MeshBuffers:
    """A vertex array: float32 positions at location 0, float32 normals at location 1 and a
    float32 attribute of ``k`` ≤ 12 components at location 2 (its components 4–7 and 8–11,
    where there are, at locations 3 and 4; each if given) and uint32 triangle indices. Needs a
    current context.

    ``positions`` ``(V, 3)``, ``indices`` ``(F, 3)``, ``normals`` ``(V, 3)`` or None, ``extra``
    ``(V, k)`` or None (:meth:`update_extra` replaces it)."""

    def __init__(self, positions, indices, normals=None, extra=None):
        if GL is None:
            raise BackendError(f"OpenGL is unavailable: {_GL_IMPORT_ERROR}; {EGL_INSTALL_HINT}")
        pos = np.ascontiguousarray(positions, dtype=np.float32)
        idx = np.ascontiguousarray(indices, dtype=np.uint32)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ValueError(f"MeshBuffers: positions must be (V, 3), got {pos.shape}")
        if idx.ndim != 2 or idx.shape[1] != 3:
            raise ValueError(f"MeshBuffers: indices must be (F, 3), got {idx.shape}")
        if idx.size and int(idx.max()) >= len(pos):
            raise ValueError(f"MeshBuffers: indices reach {int(idx.max())} ≥ {len(pos)} vertices")
        nrm = None
        if normals is not None:
            nrm = np.ascontiguousarray(normals, dtype=np.float32)
            if nrm.shape != pos.shape:
                raise ValueError(f"MeshBuffers: normals {nrm.shape} ≠ positions {pos.shape}")
        ext = None
        if extra is not None:
            ext = np.ascontiguousarray(extra, dtype=np.float32)
            if ext.ndim != 2 or len(ext) != len(pos) or not 1 <= ext.shape[1] <= 12:
                raise ValueError(f"MeshBuffers: extra must be ({len(pos)}, 1–12), got {ext.shape}")
        self._extra_vbo, self._extra_shape = None, None if ext is None else ext.shape
        self._extra_index = None  # vertex order of the extra data (from_mesh may unshare)
        self.n_vertices, self.n_indices = len(pos), idx.size
        self.vao = int(GL.glGenVertexArrays(1))
        GL.glBindVertexArray(self.vao)
        self._buffers = []
        for loc, data in ((POSITION_LOCATION, pos), (NORMAL_LOCATION, nrm), (EXTRA_LOCATION, ext)):
            if data is None:
                continue
            vbo = int(GL.glGenBuffers(1))
            self._buffers.append(vbo)
            GL.glBindBuffer(GL.GL_ARRAY_BUFFER, vbo)
            GL.glBufferData(GL.GL_ARRAY_BUFFER, data.nbytes, data, GL.GL_STATIC_DRAW)
            k = data.shape[1]
            stride = 4 * k
            for at, first in ((loc + j, 4 * j) for j in range((k + 3) // 4)):
                GL.glEnableVertexAttribArray(at)
                n = min(k - first, 4)
                GL.glVertexAttribPointer(
                    at, n, GL.GL_FLOAT, GL.GL_FALSE, stride, ctypes.c_void_p(4 * first)
                )
            if loc == EXTRA_LOCATION:
                self._extra_vbo = vbo
        ebo = int(GL.glGenBuffers(1))
        self._buffers.append(ebo)
        GL.glBindBuffer(GL.GL_ELEMENT_ARRAY_BUFFER, ebo)
        GL.glBufferData(GL.GL_ELEMENT_ARRAY_BUFFER, idx.nbytes, idx, GL.GL_STATIC_DRAW)
        GL.glBindVertexArray(0)
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, 0)

    @classmethod
    def from_mesh(cls, mesh, extra=None) -> MeshBuffers:
        """From an :class:`ibl_dr.core.geometry.TriangleMesh` (``extra`` ``(V, 3)`` per vertex, or
        None); a mesh without normals gets flat (per-face) normals, its vertices unshared."""
        if mesh.normals is not None:
            return cls(mesh.vertices, mesh.faces, mesh.normals, extra)
        f = np.asarray(mesh.faces).reshape(-1)
        v = np.asarray(mesh.vertices)[f]
        a, b, c = v[0::3], v[1::3], v[2::3]
        n = np.cross(b - a, c - a)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
        ext = None if extra is None else np.asarray(extra)[f]
        out = cls(v, np.arange(len(v)).reshape(-1, 3), np.repeat(n, 3, axis=0), ext)
        out._extra_index = f
        return out

    def update_extra(self, extra) -> None:
        """Replace the location-2 attribute with ``extra`` (the mesh's ``(V, k)``, same shape as
        given at construction)."""
        a = np.asarray(extra, dtype=np.float32)
        if self._extra_index is not None:
            a = a[self._extra_index]
        a = np.ascontiguousarray(a)
        if self._extra_vbo is None or a.shape != self._extra_shape:
            raise ValueError(
                f"MeshBuffers.update_extra: expected {self._extra_shape}, got {a.shape}"
            )
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, self._extra_vbo)
        GL.glBufferSubData(GL.GL_ARRAY_BUFFER, 0, a.nbytes, a)
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, 0)

    def draw(self) -> None:
        """Draw the triangles with the current program."""
        if self.vao is None:
            raise RuntimeError("MeshBuffers was deleted")
        GL.glBindVertexArray(self.vao)
        GL.glDrawElements(GL.GL_TRIANGLES, self.n_indices, GL.GL_UNSIGNED_INT, ctypes.c_void_p(0))
        GL.glBindVertexArray(0)

    def delete(self) -> None:
        if self.vao is None:
            return
        GL.glDeleteBuffers(len(self._buffers), self._buffers)
        GL.glDeleteVertexArrays(1, [self.vao])
        self.vao, self._buffers = None, []
