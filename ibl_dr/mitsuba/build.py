"""Build Mitsuba scenes from :class:`ibl_dr.scene.spec.Scene` specs: meshes, albedo, sky, cameras.

The only place (with :mod:`ibl_dr.mitsuba.wrappers`) that writes Mitsuba dictionaries. Surfaces
become in-memory ``mi.Mesh`` shapes whose ``id()`` is the surface's name (virtual objects:
``virtual:<name>``), with a ``diffuse`` BSDF of their *true* albedo — this builder is used to
synthesise captures and references, never by the estimation pipeline.
"""

from __future__ import annotations

import numpy as np

from ibl_dr.core.conventions import MITSUBA_FROM_GL_CAMERA, SUN_RADIUS_DEG
from ibl_dr.core.geometry import TriangleMesh
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.scene.spec import Albedo, Camera, Scene, surface_mesh, virtual_mesh
from ibl_dr.scene.sun import SUNSKY_TO_WORLD, sunsky_local_from_world

VIRTUAL_PREFIX = "virtual:"


def albedo_texture_dict(albedo: Albedo | None, fallback=(0.5, 0.5, 0.5)) -> dict:
    """Mitsuba reflectance for an :class:`Albedo`: an ``rgb`` value or a repeating ``bitmap``
    texture read as linear (``raw``) values."""
    if albedo is None:
        return {"type": "rgb", "value": [float(x) for x in fallback]}
    if albedo.value is not None:
        return {"type": "rgb", "value": [float(x) for x in albedo.value]}
    return {
        "type": "bitmap",
        "filename": str(albedo.texture),
        "raw": True,
        "wrap_mode": "repeat",
        "filter_type": "bilinear",
    }


def mesh_shape(mesh: TriangleMesh, name: str, bsdf, *, vertex_color=None):
    """An in-memory ``mi.Mesh`` with id ``name`` (positions, faces, normals, uv; ``vertex_color``
    ``(V, 3)`` as its ``vertex_color`` attribute); ``bsdf`` is a dict or an already-loaded
    ``mi.BSDF`` (which may be shared between shapes)."""
    mi = R.mi()
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf) if isinstance(bsdf, dict) else bsdf
    shape = mi.Mesh(
        name,
        len(mesh.vertices),
        len(mesh.faces),
        props=props,
        has_vertex_normals=mesh.normals is not None,
        has_vertex_texcoords=mesh.uv is not None,
    )
    p = mi.traverse(shape)
    p["vertex_positions"] = mi.Float(R.aligned(np.ravel(mesh.vertices)))
    p["faces"] = mi.UInt32(R.aligned(np.ravel(mesh.faces), np.uint32))
    if mesh.normals is not None:
        p["vertex_normals"] = mi.Float(R.aligned(np.ravel(mesh.normals)))
    if mesh.uv is not None:
        # Mitsuba's bitmap lookup has v pointing down the image; flip so v grows upward.
        uv = np.asarray(mesh.uv, np.float64).copy()
        uv[:, 1] = -uv[:, 1]
        p["vertex_texcoords"] = mi.Float(R.aligned(uv.ravel()))
    p.update()
    if vertex_color is not None:
        shape.add_attribute("vertex_color", 3, R.aligned(np.ravel(vertex_color)))
    return shape


def object_reflectance(v) -> tuple[dict, np.ndarray | None]:
    """A virtual object's Mitsuba reflectance and vertex colours: its ``albedo``, or its mesh
    material (:class:`~ibl_dr.core.mesh_io.MeshMaterial`): the linear base-colour texture times
    the factor as a bilinear, repeating ``bitmap``, or the vertex colours times the factor as a
    ``mesh_attribute`` (a material with both is refused: Mitsuba has no texture product)."""
    m = v.material
    if m is None:
        return {"type": "rgb", "value": [float(x) for x in v.albedo]}, None
    if m.texture is not None and m.vertex_color is not None:
        raise ValueError(f"{v.mesh_file}: a base-colour texture and vertex colours together are "
                         "not supported; give the object an albedo in scene.toml")  # fmt: skip
    f = np.asarray(m.factor, np.float32)
    if m.texture is not None:
        bmp = R.mi().Bitmap(np.ascontiguousarray(m.texture * f, dtype=np.float32))
        return {"type": "bitmap", "bitmap": bmp, "raw": True, "wrap_mode": "repeat",
                "filter_type": "bilinear"}, None  # fmt: skip
    return {"type": "mesh_attribute", "name": "vertex_color"}, m.vertex_color * f


def surface_shapes(
    scene: Scene, *, include_virtual: bool = False, albedo: dict | None = None
) -> dict:
    """``{id: mi.Mesh}`` for the real surfaces (and the virtual objects when asked).

    ``albedo``: ``{surface name: RGB}`` constant albedos to use instead of the true ones (the
    pipeline's estimates); surfaces it leaves out (or maps to None) keep their truth/prior."""
    shapes = {}
    for s in scene.surfaces:
        if albedo is not None and albedo.get(s.name) is not None:
            refl = {"type": "rgb", "value": [float(x) for x in albedo[s.name]]}
        else:
            refl = albedo_texture_dict(s.albedo_truth, s.albedo_prior or (0.5, 0.5, 0.5))
        shapes[s.name] = mesh_shape(
            surface_mesh(s), s.name, {"type": "diffuse", "reflectance": refl}
        )
    if include_virtual:
        for v in scene.virtual_objects:
            name = VIRTUAL_PREFIX + v.name
            refl, vc = object_reflectance(v)
            bsdf = {"type": "diffuse", "reflectance": refl}
            shapes[name] = mesh_shape(virtual_mesh(v), name, bsdf, vertex_color=vc)
    return shapes


#: The lowest sun elevation handed to Mitsuba's ``sunsky`` (:func:`sunsky_dict`).
MIN_SUNSKY_ELEVATION_DEG = 1e-4


def _raise_to_min_elevation(d: np.ndarray) -> np.ndarray:
    """Unit world direction ``d`` (Y up) with its elevation raised to at least
    :data:`MIN_SUNSKY_ELEVATION_DEG`, azimuth kept."""
    s = np.sin(np.radians(MIN_SUNSKY_ELEVATION_DEG))
    if d[1] >= s:
        return d
    h = np.array([d[0], 0.0, d[2]])
    return np.array([0.0, s, 0.0]) + np.sqrt(1 - s * s) * h / np.linalg.norm(h)


def sunsky_dict(
    sun_direction_world,
    *,
    turbidity: float = 3.0,
    ground_albedo: float = 0.2,
    sun_scale: float = 1.0,
    sky_scale: float = 1.0,
) -> dict:
    """Mitsuba's Hosek–Wilkie ``sunsky`` emitter with its sun at ``sun_direction_world`` (unit,
    our Y-up world frame), its Z-up local frame rotated by :data:`SUNSKY_TO_WORLD`.

    Mitsuba 3.9.1 takes ``sun_direction`` in *world* coordinates and applies ``to_world⁻¹``
    itself (measured: ``tests/test_sun.py``).

    A sun at or below the horizon is refused (``ValueError``). One above it by less than
    :data:`MIN_SUNSKY_ELEVATION_DEG` is raised to that elevation, same azimuth: Mitsuba's float32
    model gives a black sky below ≈ 1e−6° (measured), while the sky it gives is continuous down
    to 1e−5° and changes < 1 % per 10× there (``tests/test_stability.py``)."""
    mi = R.mi()
    d = np.asarray(sun_direction_world, dtype=np.float64)
    d = d / np.linalg.norm(d)
    if sunsky_local_from_world(d)[2] <= 0:
        raise ValueError(f"sunsky_dict: sun direction {d.tolist()} is below the horizon")
    d = _raise_to_min_elevation(d)
    return {
        "type": "sunsky",
        "sun_direction": [float(x) for x in d],
        "turbidity": float(turbidity),
        "albedo": float(ground_albedo),
        "sun_scale": float(sun_scale),
        "sky_scale": float(sky_scale),
        "to_world": mi.ScalarTransform4f(np.asarray(SUNSKY_TO_WORLD, dtype=np.float64)),
    }


def perspective_sensor_dict(camera: Camera, *, spp: int = 64, sampler: str = "independent") -> dict:
    """Mitsuba ``perspective`` sensor for a :class:`Camera` (vertical FOV, principal point);
    ``sampler`` a Mitsuba sampler plugin (e.g. ``multijitter``: stratified, for square sample
    counts)."""
    mi = R.mi()
    w, h = camera.resolution
    to_world = np.asarray(camera.world_from_camera) @ MITSUBA_FROM_GL_CAMERA
    return {
        "type": "perspective",
        "fov_axis": "y",
        "fov": camera.vfov_deg,
        # Mitsuba shifts the film by these fractions of its size, toward image left / up
        # (its camera +X is the image's left): the signs below were measured, see
        # tests/test_mitsuba_scene.py.
        "principal_point_offset_x": (w / 2 - camera.cx) / w,
        "principal_point_offset_y": (h / 2 - camera.cy) / h,
        "near_clip": 0.01,
        "far_clip": 10000.0,
        "to_world": mi.ScalarTransform4f(to_world),
        "film": {
            "type": "hdrfilm",
            "width": int(w),
            "height": int(h),
            "rfilter": {"type": "box"},
            "pixel_format": "rgb",
        },
        "sampler": {"type": sampler, "sample_count": int(spp)},
    }


def build(
    scene: Scene,
    *,
    emitter: dict | None = None,
    sensors: dict | None = None,
    integrator: dict | None = None,
    include_virtual: bool = False,
    albedo: dict | None = None,
):
    """Load a Mitsuba scene of the real surfaces (+ virtual objects), its lights and sensors
    (``albedo``: per-surface constant albedos, see :func:`surface_shapes`). ``emitter``: one
    emitter plugin dict (it has a ``"type"``), or scene entries ``{name: plugin}`` of several
    lights (:mod:`ibl_dr.evaluate.skies`: a sky ``envmap`` and a sun disc)."""
    mi = R.mi()
    d = {"type": "scene"}
    d.update(surface_shapes(scene, include_virtual=include_virtual, albedo=albedo))
    if emitter is not None:
        d.update({"sky": emitter} if "type" in emitter else emitter)
    for k, s in (sensors or {}).items():
        d[k] = s
    d["integrator"] = integrator or {"type": "path", "max_depth": 8}
    return mi.load_dict(d)


def sun_emitter_dict(l, Pd) -> dict:
    """The sun as a ``directional`` emitter of RGB irradiance ``Pd`` from direction ``l``."""
    em = R.directional_emitter_dict(l)
    em["irradiance"] = {"type": "rgb", "value": [float(x) for x in Pd]}
    return em


#: Distance (m) of the sun's disc emitter: far beyond any scene, inside the perspective sensor's
#: far clip (10 km) and small enough for float32 ray offsets.
SUN_DISTANCE_M = 5000.0


def sun_disc_dict(l, Pd) -> dict:
    """A Mitsuba ``disk`` area emitter at :data:`SUN_DISTANCE_M` along ``l`` (unit, to the sun)
    of angular radius :data:`~ibl_dr.core.conventions.SUN_RADIUS_DEG` and uniform radiance
    ``Pd / (π sin² r)``, so its irradiance at normal incidence is exactly ``Pd`` (RGB); seen by
    camera rays, sampled by Mitsuba's emitter sampling; black BSDF, so nothing reflects off
    it."""

    mi = R.mi()
    l = np.asarray(l, dtype=np.float64)
    l = l / np.linalg.norm(l)
    r = np.radians(SUN_RADIUS_DEG)
    L_sun = np.asarray(Pd, dtype=np.float64) / (np.pi * np.sin(r) ** 2)
    radius = SUN_DISTANCE_M * np.tan(r)
    up = [0.0, 1.0, 0.0] if abs(l[1]) < 0.99 else [1.0, 0.0, 0.0]
    to_world = mi.ScalarTransform4f().look_at(
        origin=(l * SUN_DISTANCE_M).tolist(), target=[0.0, 0.0, 0.0], up=up
    ) @ mi.ScalarTransform4f().scale([radius, radius, 1.0])
    return {
        "type": "disk",
        "to_world": to_world,
        "emitter": {"type": "area", "radiance": {"type": "rgb", "value": L_sun.tolist()}},
        "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}},
    }
