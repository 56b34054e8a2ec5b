"""Image textures as Cycles samples them: a surface's albedo where it is read, not the image's mean.

Cycles looks an image up at the shading point's UV: with ``Linear`` interpolation it blends the four
nearest texels (texel centres at (i + ½)/W) of the *stored* values and, for an 8-bit sRGB image, decodes
to linear *after* blending (measured: a vertex bake on a texel corner of a two-tone checker stores the
decoded mean of the sRGB values, 10% darker than the mean of the decoded texels). So:

- a mesh corner (what a DIFFUSE vertex bake multiplies) gets the texture at its UV (``sample``);
- a triangle (what the light transport reflects) gets the area mean of the texture over its UV
  triangle (``triangle_means``): k² points at the centroids of a k × k split of the triangle, k from the
  triangle's size in texels (SPLIT_PER_TEXEL along its longest edge, at most MAX_SPLIT); a triangle
  larger than MAX_SPLIT / SPLIT_PER_TEXEL texels across gets the whole image's area mean (``mean``), which
  is what it converges to for a texture repeated or spread over it.

``Cubic`` and ``Smart`` interpolation are read as ``Linear`` (the blend of the nearest texels);
extension ``REPEAT``, ``EXTEND``, ``CLIP`` (transparent black outside) and ``MIRROR`` as Cycles does.
Alpha is not applied (an opaque surface is assumed).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .photometry import srgb_decode

SPLIT_PER_TEXEL = 4  # a triangle's split per texel of its longest edge (a two-tone checker: within 1%)
MAX_SPLIT = 32  # a triangle is sampled at most at MAX_SPLIT² points
MEAN_TEXELS = 1 << 20  # the image mean blends at most this many texel cells (strided beyond)
_GAUSS = (0.5 - 0.5 / np.sqrt(3.0), 0.5 + 0.5 / np.sqrt(3.0))  # 2-point Gauss rule on [0, 1]


@dataclass(eq=False)
class ImageTexture:
    """An image as stored (``pixels`` (H, W, 3), bottom row first, as Blender keeps them), whether its
    values are sRGB-encoded (decoded after interpolation), its ``extension`` and the UV map that feeds
    it (``uv_map``: a name, or "" for the mesh's render UV map)."""

    pixels: np.ndarray
    srgb: bool = False
    extension: str = "REPEAT"
    uv_map: str = ""
    _mean: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self):
        self.pixels = np.asarray(self.pixels, dtype=np.float32)
        if self.pixels.ndim != 3 or self.pixels.shape[2] != 3 or 0 in self.pixels.shape:
            raise ValueError(f"an image texture needs (H, W, 3) pixels, not {self.pixels.shape}")

    def _decode(self, stored: np.ndarray) -> np.ndarray:
        return srgb_decode(stored).astype(np.float64) if self.srgb else stored.astype(np.float64)

    def _texel(self, i: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Texel indices wrapped by the extension, and whether each lies inside (CLIP)."""
        if self.extension == "EXTEND":
            return np.clip(i, 0, n - 1), np.ones(i.shape, bool)
        if self.extension == "CLIP":
            return np.clip(i, 0, n - 1), (i >= 0) & (i < n)
        if self.extension == "MIRROR":
            m = np.mod(i, 2 * n)
            return np.where(m < n, m, 2 * n - 1 - m), np.ones(i.shape, bool)
        return np.mod(i, n), np.ones(i.shape, bool)

    def sample(self, uv: np.ndarray) -> np.ndarray:
        """Linear albedo (M, 3) at UVs (M, 2): bilinear blend of the stored texels, then decoded."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        h, w = self.pixels.shape[:2]
        x, y = uv[:, 0] * w - 0.5, uv[:, 1] * h - 0.5
        if self.extension == "CLIP":  # outside [0, 1]² Cycles returns transparent black
            outside = (uv[:, 0] < 0) | (uv[:, 0] > 1) | (uv[:, 1] < 0) | (uv[:, 1] > 1)
        else:
            outside = np.zeros(len(uv), bool)
        x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
        fx, fy = (x - x0)[:, None], (y - y0)[:, None]
        out = np.zeros((len(uv), 3))
        for dx, dy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy),
                            (1, 1, fx * fy)):
            i, ok_i = self._texel(x0 + dx, w)
            j, ok_j = self._texel(y0 + dy, h)
            out += wgt * self.pixels[j, i] * (ok_i & ok_j)[:, None]
        out[outside] = 0.0
        return self._decode(out)

    def mean(self) -> np.ndarray:
        """Area mean (3,) of the linear albedo over the image (2 × 2 Gauss points per cell between texel
        centres, periodic; strided over at most MEAN_TEXELS cells)."""
        if self._mean is None:
            h, w = self.pixels.shape[:2]
            step = max(1, int(np.ceil(np.sqrt(h * w / MEAN_TEXELS))))
            rows, cols = np.arange(0, h, step), np.arange(0, w, step)
            total = np.zeros(3)
            for gy in _GAUSS:
                for gx in _GAUSS:
                    v = ((1 - gx) * (1 - gy) * self.pixels[np.ix_(rows, cols)]
                         + gx * (1 - gy) * self.pixels[np.ix_(rows, (cols + 1) % w)]
                         + (1 - gx) * gy * self.pixels[np.ix_((rows + 1) % h, cols)]
                         + gx * gy * self.pixels[np.ix_((rows + 1) % h, (cols + 1) % w)])
                    total += self._decode(v).reshape(-1, 3).mean(axis=0)
            self._mean = total / 4
        return self._mean.copy()

    def triangle_means(self, uv: np.ndarray) -> np.ndarray:
        """Area mean (T, 3) of the linear albedo over UV triangles (T, 3, 2)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 3, 2)
        h, w = self.pixels.shape[:2]
        texels = uv * np.array([w, h])
        span = np.max(np.linalg.norm(texels - np.roll(texels, 1, axis=1), axis=2), axis=1)
        split = np.clip(np.ceil(SPLIT_PER_TEXEL * span), 1, MAX_SPLIT + 1).astype(np.int64)
        out = np.empty((len(uv), 3))
        out[split > MAX_SPLIT] = self.mean()
        for k in np.unique(split[split <= MAX_SPLIT]):
            sel = np.nonzero(split == k)[0]
            bary = _split_centroids(int(k))  # (k², 3)
            pts = np.einsum("pc,tcd->tpd", bary, uv[sel])
            out[sel] = self.sample(pts.reshape(-1, 2)).reshape(len(sel), len(bary), 3).mean(axis=1)
        return out


def _split_centroids(k: int) -> np.ndarray:
    """Barycentric centroids (k², 3) of the k² equal triangles of a triangle's k × k split."""
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    up = (i + j) <= k - 1
    a = np.concatenate([(i[up] + 1 / 3) / k, (i[(i + j) <= k - 2] + 2 / 3) / k])
    b = np.concatenate([(j[up] + 1 / 3) / k, (j[(i + j) <= k - 2] + 2 / 3) / k])
    return np.column_stack([1 - a - b, a, b])


@dataclass(eq=False)
class Albedo:
    """A colour that may depend on image textures: ``constant`` + Σ coefficient_i · texture_i (the
    diffuse albedo of a material whose colour inputs are images, through Principled factors and shader
    mixes, which are linear). Arithmetic with numbers and RGB arrays keeps that form."""

    constant: np.ndarray
    terms: tuple = ()  # ((coefficient (3,), ImageTexture), ...)

    __array_ufunc__ = None  # numpy arrays defer to our reflected operators

    @staticmethod
    def of(texture: ImageTexture) -> Albedo:
        return Albedo(np.zeros(3), ((np.ones(3), texture),))

    def __add__(self, other):
        if isinstance(other, Albedo):
            return Albedo(self.constant + other.constant, self.terms + other.terms)
        return Albedo(self.constant + np.asarray(other, dtype=np.float64), self.terms)

    __radd__ = __add__

    def __mul__(self, factor):
        f = np.asarray(factor, dtype=np.float64)
        return Albedo(self.constant * f, tuple((c * f, t) for c, t in self.terms))

    __rmul__ = __mul__

    def mean(self) -> np.ndarray:
        """The colour averaged over each image (3,)."""
        return self.constant + sum((c * t.mean() for c, t in self.terms), np.zeros(3))

    def at_corners(self, uv_of) -> np.ndarray:
        """(L, 3) at corners; ``uv_of(texture)`` gives the (L, 2) corner UVs its UV map holds."""
        return self.constant + sum((c * t.sample(uv_of(t)) for c, t in self.terms), 0.0)

    def over_triangles(self, uv_of) -> np.ndarray:
        """(T, 3) area means over triangles; ``uv_of(texture)`` gives their (T, 3, 2) UVs."""
        return self.constant + sum((c * t.triangle_means(uv_of(t)) for c, t in self.terms), 0.0)
