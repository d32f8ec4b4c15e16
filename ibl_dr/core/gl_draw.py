"""What a GL pass draws with: GLSL programs (:class:`ShaderProgram`) and mesh vertex arrays
(:class:`MeshBuffers`), on the context of :mod:`ibl_dr.core.gl`.

:class:`ShaderProgram` raises :class:`ShaderError` with the driver's log and the source lines it
names, and :meth:`~ShaderProgram.set_uniform` checks names and types against the active uniforms
(pyrender's swallows every error). Matrices are row-major numpy (``a_from_b``), uploaded
transposed. Vertex attributes: float32 positions at location 0, normals at 1 (pyrender's
defines for a mesh with normals) and up to 12 extra components at 2–4. GL objects belong to the
context current when they were made.
"""

from __future__ import annotations

import ctypes
import functools
import re
from dataclasses import dataclass

import numpy as np

from ibl_dr.core.gl import GL, require_gl

POSITION_LOCATION = 0
NORMAL_LOCATION = 1
EXTRA_LOCATION = 2


class ShaderError(RuntimeError):
    """A GLSL shader failed to compile or a program failed to link; the message holds the
    driver's log and the offending source lines."""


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
        require_gl()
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
        self._values: dict[str, bytes] = {}  # what each uniform was last set to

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
        ``clip_from_world``; uploaded transposed), samplers (texture unit as int). A value equal
        to the one the uniform holds is not uploaded again (a program keeps its uniforms; each
        PyOpenGL upload costs ~0.1 ms)."""
        u = self.uniforms.get(name)
        if u is None:
            active = ", ".join(sorted(k for k in self.uniforms if not k.endswith("]"))) or "none"
            raise KeyError(
                f"{self.name}: no active uniform {name!r} (unused uniforms are removed by the "
                f"compiler); active: {active}"
            )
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
        key = flat.tobytes()
        if self._values.get(name) == key:
            return
        self.use()
        if comps in (9, 16):
            setter(u.location, count, GL.GL_TRUE, flat)
        else:
            setter(u.location, count, flat)
        self._values[name] = key

    def delete(self) -> None:
        if self.program is not None:
            GL.glDeleteProgram(self.program)
            self.program = None


@functools.cache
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
    float32 attribute of ``k`` ≤ 16 components at location 2 (its components 4–7, 8–11 and
    12–15, where there are, at locations 3, 4 and 5; each if given) and uint32 triangle
    indices. Needs a current context.

    ``positions`` ``(V, 3)``, ``indices`` ``(F, 3)``, ``normals`` ``(V, 3)`` or None, ``extra``
    ``(V, k)`` or None (:meth:`update_extra` replaces it)."""

    def __init__(self, positions, indices, normals=None, extra=None):
        require_gl()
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
            if ext.ndim != 2 or len(ext) != len(pos) or not 1 <= ext.shape[1] <= 16:
                raise ValueError(f"MeshBuffers: extra must be ({len(pos)}, 1–16), got {ext.shape}")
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
