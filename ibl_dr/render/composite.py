"""The rendered layer, its supersampling resolve and its composite over the camera frame.

The colour target holds, per pixel, ``rgb`` = the objects' radiance where ``α = 1`` and the
background's darkening factor ``k`` (1 where none) where ``α = 0``; over the background ``B``
(linear radiance ``(H, W, 3)``, the unit of ``Pa``/``Pd`` over sr) the frame is
``rgb · (α + (1 − α)·B)`` (:func:`composite`). Supersampled by ``s`` per side, a camera pixel
holds the premultiplied means ``P = mean(rgb·α)`` and ``K = mean(rgb·(1 − α))`` and is
``P + K·B`` (:func:`resolve_supersampled`, :meth:`RenderResult.composite`). Stencil layout of
the passes: bit 7 flags a real caster's shadow volume (:data:`REAL_FLAG`), bits 0–6 count the
virtual ones (:data:`VIRTUAL_BITS`). After Jensen, Andersen & Madsen (2006).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ibl_dr.core import kernels

#: Stencil bit flagging a pixel inside a real caster's shadow volume.
REAL_FLAG = 0x80
#: Stencil bits counting the virtual casters' shadow volumes (mod 128).
VIRTUAL_BITS = 0x7F


@dataclass
class RenderResult:
    """One rendered frame: ``layer`` ``(H, W, 4)`` float32 (rgb: object radiance or darkening
    factor, α: coverage, see the module docstring), ``stencil`` ``(H, W)`` uint8 or None,
    ``ms`` per pass (GPU work is timed at the read-back).

    Supersampled (module docstring): ``premultiplied`` ``P`` and ``background_factor`` ``K``
    ``(H, W, 3)`` float32 hold the frame exactly (:meth:`composite`); ``layer`` then carries
    the mean coverage in α and, in rgb, ``P/α`` where α > ½ else ``K/(1 − α)`` (what
    :attr:`coverage` and :attr:`darkening` read); ``stencil`` is each pixel's first sample's."""

    layer: np.ndarray
    stencil: np.ndarray | None
    ms: dict = field(default_factory=dict)
    premultiplied: np.ndarray | None = None
    background_factor: np.ndarray | None = None

    def composite(self, background: np.ndarray) -> np.ndarray:
        """The augmented frame ``(H, W, 3)`` float32 over ``background`` ``(H, W, 3)``."""
        if self.premultiplied is None:
            return composite(self.layer, background)
        if background.shape != self.premultiplied.shape:
            raise ValueError(
                f"composite: background is {background.shape}, the render is "
                f"{self.premultiplied.shape}"
            )
        out = np.empty(background.shape, np.float32)
        kernels.composite_premultiplied(
            *(_rows(x) for x in (self.premultiplied, self.background_factor, background, out))
        )
        return out

    @property
    def coverage(self) -> np.ndarray:
        """``(H, W)`` bool: virtual-object pixels."""
        return self.layer[..., 3] > 0.5

    @property
    def darkening(self) -> np.ndarray:
        """``(H, W, 3)``: the factor applied to the background (1 on objects and unshadowed)."""
        return np.where(self.coverage[..., None], 1.0, self.layer[..., :3])

    def shadow_on_real(self) -> np.ndarray:
        """``(H, W)`` bool: real-surface pixels darkened by a virtual object's shadow."""
        return ~self.coverage & np.any(self.layer[..., :3] < 1.0, axis=-1)

    def real_shadow_on_virtual(self) -> np.ndarray:
        """``(H, W)`` bool: virtual-object pixels in a real caster's shadow volume (stencil)."""
        if self.stencil is None:
            raise ValueError("rendered without keep_stencil=True")
        return self.coverage & ((self.stencil & REAL_FLAG) != 0)


def resolve_supersampled(samples: np.ndarray, s: int) -> RenderResult:
    """A supersampled ``(s·H, s·W, 4)`` target averaged to camera pixels (module docstring)."""

    h, w = samples.shape[0] // s, samples.shape[1] // s
    P, K = np.empty((h, w, 3), np.float32), np.empty((h, w, 3), np.float32)
    layer = np.empty((h, w, 4), np.float32)
    kernels.resolve(samples, s, P, K, layer)
    return RenderResult(layer=layer, stencil=None, premultiplied=P, background_factor=K)


def composite(layer: np.ndarray, background: np.ndarray) -> np.ndarray:
    """``rgb · (α + (1 − α)·B)``: the augmented frame ``(H, W, 3)`` float32 from a rendered
    ``layer`` ``(H, W, 4)`` and the background ``B`` ``(H, W, 3)`` (linear radiance)."""
    if background.shape != (*layer.shape[:2], 3):
        raise ValueError(
            f"composite: background is {background.shape}, the render is {layer.shape[:2]} × 3"
        )
    out = np.empty(background.shape, np.float32)  # α + (1 − α)·B = B + α·(1 − B)
    kernels.composite_over(_rows(layer), _rows(background), out.reshape(-1, 3))
    return out


def _rows(a: np.ndarray) -> np.ndarray:
    """``(H, W, C)`` as ``(H·W, C)``, C-contiguous (a view when it already is)."""
    return np.ascontiguousarray(a).reshape(-1, a.shape[-1])
