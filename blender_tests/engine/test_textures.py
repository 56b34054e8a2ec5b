"""Image textures sampled as Cycles samples them (engine/textures.py): bilinear blends of the stored
texels decoded afterwards, the four extensions, area means over the image and over triangles against
fine grids, the linear Albedo form, and textured meshes clustering as one material."""

import numpy as np
import pytest

from radioptimization_addon.engine.meshing import build_elements
from radioptimization_addon.engine.photometry import srgb_decode
from radioptimization_addon.engine.scene import MeshObject, Scene
from radioptimization_addon.engine.textures import Albedo, ImageTexture


@pytest.fixture
def stored(rng):
    return rng.uniform(0.0, 1.0, (3, 5, 3)).astype(np.float32)  # H = 3 rows, W = 5 columns


def brute_blend(stored, uv, wrap):
    """Bilinear blend at UVs (M, 2) with texel centres at (i + ½)/W, indices mapped by ``wrap``."""
    h, w = stored.shape[:2]
    x, y = uv[:, 0] * w - 0.5, uv[:, 1] * h - 0.5
    out = np.zeros((len(uv), 3))
    for m, (xm, ym) in enumerate(zip(x, y, strict=True)):
        i0, j0 = int(np.floor(xm)), int(np.floor(ym))
        fx, fy = xm - i0, ym - j0
        for di, dj, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy),
                            (1, 1, fx * fy)):
            texel = wrap(i0 + di, w), wrap(j0 + dj, h)
            out[m] += wgt * (0.0 if texel[0] is None or texel[1] is None else stored[texel[1], texel[0]])
    return out


WRAPS = {
    "REPEAT": lambda i, n: i % n,
    "EXTEND": lambda i, n: min(max(i, 0), n - 1),
    "CLIP": lambda i, n: i if 0 <= i < n else None,
    "MIRROR": lambda i, n: (i % (2 * n)) if (i % (2 * n)) < n else 2 * n - 1 - (i % (2 * n)),
}


@pytest.mark.parametrize("extension", sorted(WRAPS))
def test_sample_blends_stored_texels_then_decodes(stored, rng, extension):
    uv = rng.uniform(-0.3, 1.3, (200, 2))
    if extension == "CLIP":
        uv = uv.clip(0.0, 1.0)  # outside [0, 1]² a clipped image is black (checked below)
    got = ImageTexture(stored, srgb=True, extension=extension).sample(uv)
    np.testing.assert_allclose(got, srgb_decode(brute_blend(stored, uv, WRAPS[extension])), rtol=1e-5, atol=1e-7)
    linear = ImageTexture(stored, srgb=False, extension=extension).sample(uv)
    np.testing.assert_allclose(linear, brute_blend(stored, uv, WRAPS[extension]), rtol=1e-5, atol=1e-7)
    if extension == "CLIP":
        assert not ImageTexture(stored, extension="CLIP").sample([[1.2, 0.5], [0.5, -0.1]]).any()


def test_texel_centres_and_corners(stored):
    tex = ImageTexture(stored, srgb=True)
    centre = np.array([[(2 + 0.5) / 5, (1 + 0.5) / 3]])
    np.testing.assert_allclose(tex.sample(centre)[0], srgb_decode(stored[1, 2]), rtol=1e-6)
    corner = np.array([[2 / 5, 1 / 3]])  # four texels meet: their stored mean, decoded
    np.testing.assert_allclose(tex.sample(corner)[0], srgb_decode(stored[0:2, 1:3].mean(axis=(0, 1))), rtol=1e-5)


def test_image_and_triangle_means_against_fine_grids(stored):
    tex = ImageTexture(stored, srgb=True)
    n = 300
    g = (np.arange(n) + 0.5) / n
    u, v = np.meshgrid(g, g)
    fine = tex.sample(np.column_stack([u.ravel(), v.ravel()])).mean(axis=0)
    np.testing.assert_allclose(tex.mean(), fine, rtol=2e-3)
    tris = np.array([[[0.1, 0.1], [0.9, 0.2], [0.3, 0.8]], [[0.0, 0.0], [0.05, 0.0], [0.0, 0.05]],
                     [[-2.0, -2.0], [4.0, -2.0], [-2.0, 4.0]]])  # 4 texels across, sub-texel, 30 texels
    a, b = np.meshgrid(g, g)
    inside = a + b < 1
    bary = np.column_stack([1 - a[inside] - b[inside], a[inside], b[inside]])
    got = tex.triangle_means(tris)
    for tri, value in zip(tris[:2], got[:2], strict=True):
        np.testing.assert_allclose(value, tex.sample(bary @ tri).mean(axis=0), rtol=0.01)
    np.testing.assert_allclose(got[2], tex.mean(), rtol=1e-12)  # beyond MAX_SPLIT / SPLIT_PER_TEXEL texels


def test_albedo_is_linear_in_its_textures(stored, rng):
    t1, t2 = ImageTexture(stored, srgb=True), ImageTexture(stored[::-1].copy(), srgb=False)
    colour = np.array([0.1, 0.2, 0.3])
    albedo = 0.5 * Albedo.of(t1) + colour + np.array([0.2, 0.4, 0.6]) * Albedo.of(t2) * 0.9
    uv = rng.uniform(0, 1, (7, 2))
    want = 0.5 * t1.sample(uv) + colour + np.array([0.18, 0.36, 0.54]) * t2.sample(uv)
    np.testing.assert_allclose(albedo.at_corners(lambda t: uv), want, rtol=1e-12)
    np.testing.assert_allclose(albedo.mean(), 0.5 * t1.mean() + colour + [0.18, 0.36, 0.54] * t2.mean(), rtol=1e-12)
    tri = uv[:3][None]
    want = 0.5 * t1.triangle_means(tri)[0] + colour + [0.18, 0.36, 0.54] * t2.triangle_means(tri)[0]
    np.testing.assert_allclose(albedo.over_triangles(lambda t: tri)[0], want, rtol=1e-12)


def test_textured_mesh_clusters_as_one_material():
    """A floor whose triangles' reflectance varies with a texture (corner_reflectance given) becomes the
    elements its size asks for, each with its triangles' area-mean reflectance; without the texture
    mark, every distinct reflectance would be its own material and no triangle would cluster."""
    n = 20
    a = np.linspace(0, 1, n + 1)
    i, j = np.meshgrid(a, a, indexing="ij")
    verts = np.column_stack([i.ravel(), j.ravel(), np.zeros(i.size)])
    polys = [[r * (n + 1) + c, (r + 1) * (n + 1) + c, (r + 1) * (n + 1) + c + 1, r * (n + 1) + c + 1]
             for r in range(n) for c in range(n)]
    plain = MeshObject.from_polygons("Floor", verts, polys, 0.5)
    refl = 0.3 + 0.4 * np.random.default_rng(1).uniform(size=(len(plain.triangles), 1)) * np.ones(3)
    textured = MeshObject("Floor", plain.vertices, plain.corner_vertex, plain.triangles, refl,
                          polygon_of_triangle=plain.polygon_of_triangle,
                          corner_reflectance=np.full((len(plain.corner_vertex), 3), 0.5))
    els = build_elements(Scene(meshes=[textured]), 0.5)
    assert els.count == build_elements(Scene(meshes=[plain]), 0.5).count < 20
    total = (els.reflectance * els.area[:, None]).sum(axis=0)
    np.testing.assert_allclose(total / els.area.sum(), refl.mean(axis=0), rtol=1e-9)  # equal triangle areas
    untextured = MeshObject("Floor", plain.vertices, plain.corner_vertex, plain.triangles, refl)
    assert build_elements(Scene(meshes=[untextured]), 0.5).count > 200


def test_srgb_transfer_functions_are_colour_sciences():
    """photometry's sRGB decoding and encoding are IEC 61966-2-1's, as colour-science computes them, over
    both branches of each and the clip of the encoding."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import colour
    from radioptimization_addon.engine.photometry import srgb_encode

    v = np.linspace(0.0, 1.0, 2001)
    np.testing.assert_allclose(srgb_decode(v), colour.models.eotf_sRGB(v), rtol=2e-6, atol=1e-8)
    np.testing.assert_allclose(srgb_encode(v), colour.models.eotf_inverse_sRGB(v), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(srgb_encode(np.array([-0.5, 2.0])), [0.0, 1.0], rtol=0, atol=1e-12)
