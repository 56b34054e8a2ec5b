"""Blender scene -> engine Scene (radioptimization_addon/blender/extract.py)."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
if str(Path(__file__).resolve().parent) not in sys.path:
    sys.path.insert(0, str(Path(__file__).resolve().parent))

import cycles_bake as cb  # noqa: E402
from mathutils import Euler, Vector  # noqa: E402

from radioptimization_addon.blender.extract import extract_scene  # noqa: E402
from radioptimization_addon.engine import light_units as lu  # noqa: E402
from radioptimization_addon.engine.errors import InputError  # noqa: E402
from radioptimization_addon.engine.photometry import srgb_decode  # noqa: E402

pytestmark = pytest.mark.bpy

QUAD = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]
F05 = lu.principled_diffuse_factor(0.5)


@pytest.fixture(autouse=True)
def empty_scene():
    cb.reset_scene()
    yield


def quad(name, material=None, **kw):
    return cb.make_mesh_object(name, QUAD, [(0, 1, 2, 3)], material, **kw)


def extract(**kw):
    return extract_scene(bpy.context, **kw)


# ------------------------------------------------------------------------------------------ geometry


def test_modifiers_and_transform_are_evaluated():
    arr = quad("Array", location=(1, 2, 3))
    arr.rotation_euler = (0, 0, math.pi / 2)
    arr.scale = (2, 2, 2)
    arr.modifiers.new("arr", "ARRAY").count = 3  # relative offset 1: x in 0..3 before the transform
    sub = quad("Sub")
    sub.modifiers.new("sub", "SUBSURF").levels = 1

    scene, warnings = extract()
    assert warnings == []
    m = scene.mesh("Array")
    assert m.vertices.shape == (12, 3) and m.triangles.shape == (6, 3) and len(m.corner_vertex) == 12
    assert sorted(set(m.polygon_of_triangle.tolist())) == [0, 1, 2]
    # local (x, y, 0) -> rotate 90° about z, scale 2, translate
    local = np.array([[3, 1, 0], [0, 0, 0]], dtype=float)
    world = np.column_stack([-2 * local[:, 1], 2 * local[:, 0], 0 * local[:, 2]]) + (1, 2, 3)
    for p in world:
        assert np.min(np.linalg.norm(m.vertices - p, axis=1)) < 1e-6
    t = m.triangle_points()
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum()
    assert area == pytest.approx(3 * 4)  # three unit quads scaled by 2

    s = scene.mesh("Sub")
    assert s.vertices.shape == (9, 3) and s.triangles.shape == (8, 3) and len(s.corner_vertex) == 16
    # corners index the evaluated loops: every triangle's corners lie in its polygon's loop range
    assert np.all(s.triangles // 4 == s.polygon_of_triangle[:, None])


def test_unit_scale_multiplies_lengths():
    bpy.context.scene.unit_settings.scale_length = 0.01
    quad("Q", location=(100, 0, 0))
    cb.add_light("P", "POINT", (0, 0, 300), 100.0)
    cb.add_light("A", "AREA", (0, 0, 200), 10.0, size=50.0)
    scene, _ = extract()
    np.testing.assert_allclose(scene.mesh("Q").vertices.max(axis=0), [1.01, 0.01, 0.0], atol=1e-7)
    np.testing.assert_allclose(scene.light("P").position, [0, 0, 3.0])
    assert scene.light("P").power == 100.0  # powers stay in watts
    assert scene.light("A").area == pytest.approx(0.25)
    np.testing.assert_allclose(scene.light("A").center, [0, 0, 2.0])

    scene, _ = extract(settings={"use_unit_scale": False})
    np.testing.assert_allclose(scene.light("P").position, [0, 0, 300.0])


def test_curve_and_text_are_meshed_once():
    text = bpy.data.curves.new("T", "FONT")
    text.body = "Hi"
    cb.link(bpy.data.objects.new("Text", text))
    scene, _ = extract()
    assert [m.name for m in scene.meshes] == ["Text"]
    assert len(scene.mesh("Text").triangles) > 10


def test_hidden_filtered_and_collection_visibility():
    quad("Shown")
    quad("Hidden").hide_render = True
    off = bpy.data.collections.new("Off")
    bpy.context.scene.collection.children.link(off)
    off.hide_render = True
    inner = quad("InOff")
    bpy.context.scene.collection.objects.unlink(inner)
    off.objects.link(inner)
    lamp = cb.add_light("HiddenLamp", "POINT", (0, 0, 1), 10.0)
    lamp.hide_render = True
    props = bpy.data.collections.new("Props")  # instanced; Cycles does not render its hide_render object
    prop = bpy.data.objects.new("Prop", bpy.data.meshes.new("prop"))
    prop.data.from_pydata(QUAD, [], [(0, 1, 2, 3)])
    prop.hide_render = True
    props.objects.link(prop)
    instancer = cb.link(bpy.data.objects.new("Instancer", None))
    instancer.instance_type = "COLLECTION"
    instancer.instance_collection = props

    scene, _ = extract()
    assert [m.name for m in scene.meshes] == ["Shown"]
    assert scene.lights == []

    quad("Other")
    scene, _ = extract(objects=["Other"])
    assert [m.name for m in scene.meshes] == ["Other"]


def test_viewport_hidden_objects_are_extracted():
    """Cycles renders objects hidden in the viewport; the viewport depsgraph lacks them."""
    eye = quad("EyeHidden")
    eye.modifiers.new("sub", "SUBSURF").levels = 1
    eye.hide_set(True)
    disabled = quad("Disabled")
    disabled.modifiers.new("sub", "SUBSURF").levels = 1
    disabled.hide_viewport = True
    cb.add_light("Lamp", "POINT", (0, 0, 1), 10.0).hide_set(True)
    shelf = bpy.data.collections.new("Shelf")
    bpy.context.scene.collection.children.link(shelf)
    inner = quad("InHiddenCollection")
    bpy.context.scene.collection.objects.unlink(inner)
    shelf.objects.link(inner)
    bpy.context.view_layer.layer_collection.children["Shelf"].hide_viewport = True

    scene, warnings = extract()
    assert sorted(m.name for m in scene.meshes) == ["Disabled", "EyeHidden", "InHiddenCollection"]
    assert len(scene.mesh("EyeHidden").vertices) == 9  # evaluated: modifiers applied
    assert len(scene.mesh("Disabled").vertices) == 4  # not evaluated: base mesh, with a warning
    assert len(warnings) == 1 and "'Disabled'" in warnings[0]
    assert scene.light("Lamp").power == 10.0


def test_instances_get_unique_names():
    chairs = bpy.data.collections.new("Chairs")
    chair = bpy.data.objects.new("Chair", bpy.data.meshes.new("chair"))
    chair.data.from_pydata(QUAD, [], [(0, 1, 2, 3)])
    chairs.objects.link(chair)  # not linked to the scene itself
    for i in range(3):
        empty = bpy.data.objects.new(f"Instancer{i}", None)
        empty.instance_type = "COLLECTION"
        empty.instance_collection = chairs
        empty.location = (5 * i, 0, 0)
        cb.link(empty)
    quad("Chair [2]")  # a real object already owns this name

    scene, _ = extract()
    names = sorted(m.name for m in scene.meshes)
    assert names == ["Chair", "Chair [2]", "Chair [3]", "Chair [4]"]
    xs = sorted(scene.mesh(n).vertices[:, 0].min() for n in ("Chair", "Chair [3]", "Chair [4]"))
    assert xs == pytest.approx([0, 5, 10])
    assert scene.mesh("Chair [2]").vertices[:, 0].min() == pytest.approx(0)

    scene, _ = extract(objects=["Instancer1"])
    assert [m.name for m in scene.meshes] == ["Chair"]
    assert scene.mesh("Chair").vertices[:, 0].min() == pytest.approx(5)


def test_surface_classes_setting():
    quad("Floor")
    scene, _ = extract(settings={"surface_classes": {"Floor": "horizontal"}})
    assert scene.mesh("Floor").surface_class == "horizontal"
    with pytest.raises(InputError, match="Floor"):
        extract(settings={"surface_classes": {"Floor": "ceiling"}})


def test_addon_object_properties_are_honoured():
    """``Object.radiopt.include`` off skips the object; ``surface_class`` is passed on (lower case)."""
    properties = pytest.importorskip("radioptimization_addon.blender.properties")
    registered_here = not hasattr(bpy.types.Object, "radiopt")
    if registered_here:
        properties.register()
    try:
        quad("Desk").radiopt.surface_class = "HORIZONTAL"
        quad("Ignored").radiopt.include = False
        scene, _ = extract()
        assert [m.name for m in scene.meshes] == ["Desk"]
        assert scene.mesh("Desk").surface_class == "horizontal"
        scene, _ = extract(settings={"surface_classes": {"Desk": "wall"}})
        assert scene.mesh("Desk").surface_class == "wall"
    finally:
        if registered_here:
            properties.unregister()


# ----------------------------------------------------------------------------------------- materials


def test_material_reflectance_and_emission():
    color = np.array([0.6, 0.4, 0.2])
    quad("Principled", cb.principled_material("p", color, 0.5))
    quad("Level0", cb.principled_material("p0", color, 0.0))
    quad("Metal", cb.principled_material("pm", color, 0.5, metallic=0.5))
    quad("Diffuse", cb.diffuse_material("d", color))
    quad("Emission", cb.emission_material("e", 4.0, (1.0, 0.5, 0.25)))
    quad("Glowing", cb.principled_material("pe", color, 0.0, (0.2, 0.4, 1.0), 2.5))
    quad("Default")

    scene, warnings = extract()
    assert warnings == []
    np.testing.assert_allclose(scene.mesh("Principled").reflectance, np.tile(color * F05, (2, 1)))
    np.testing.assert_allclose(scene.mesh("Principled").reflectance[0], color * 0.9626)
    np.testing.assert_allclose(scene.mesh("Level0").reflectance[0], color)
    np.testing.assert_allclose(scene.mesh("Metal").reflectance[0], color * F05 * 0.5)
    np.testing.assert_allclose(scene.mesh("Diffuse").reflectance[0], color, rtol=1e-6)
    assert not scene.mesh("Diffuse").is_emissive
    em = scene.mesh("Emission")
    np.testing.assert_allclose(em.reflectance, 0)
    # emission is radiance per unit of the object's emission strength (the power variable's value)
    assert em.emission_strength == pytest.approx(4.0)
    np.testing.assert_allclose(em.emission[0] * em.emission_strength, lu.emission_radiance(4.0, (1.0, 0.5, 0.25)))
    gl = scene.mesh("Glowing")
    np.testing.assert_allclose(gl.reflectance[0], color, rtol=1e-6)
    assert gl.emission_strength == pytest.approx(2.5)
    np.testing.assert_allclose(gl.emission[0] * gl.emission_strength, [0.5, 1.0, 2.5], rtol=1e-6)
    np.testing.assert_allclose(scene.mesh("Default").reflectance[0], 0.8 * F05)


def test_material_slots_per_triangle():
    obj = cb.make_mesh_object("Two", [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0), (2, 1, 0)],
                              [(0, 1, 2, 3), (1, 4, 5, 2)])
    obj.data.materials.append(cb.diffuse_material("a", (0.1, 0.2, 0.3)))
    obj.data.materials.append(cb.diffuse_material("b", (0.7, 0.6, 0.5)))
    obj.data.polygons[1].material_index = 1
    scene, _ = extract()
    m = scene.mesh("Two")
    expected = np.where((m.polygon_of_triangle == 1)[:, None], [0.7, 0.6, 0.5], [0.1, 0.2, 0.3])
    np.testing.assert_allclose(m.reflectance, expected, rtol=1e-6)


def test_image_texture_is_averaged():
    px = np.ones((2, 2, 4))
    px[..., :3] = [[[0.1, 0.2, 0.3], [0.5, 0.6, 0.7]], [[0.9, 0.0, 0.1], [0.3, 0.3, 0.3]]]
    float_img = cb.make_image("float", px, float_buffer=True)
    byte_img = cb.make_image("byte", px, float_buffer=False, colorspace="sRGB")
    data_img = cb.make_image("data", px, float_buffer=False, colorspace="Non-Color")
    quad("Float", cb.image_diffuse_material("f", float_img, "diffuse"))
    quad("Byte", cb.image_diffuse_material("b", byte_img, "principled", specular_ior_level=0.5))
    quad("Data", cb.image_diffuse_material("n", data_img, "diffuse"))
    scene, warnings = extract()
    assert warnings == []
    stored = np.floor(px[..., :3] * 255 + 0.5) / 255  # 8-bit storage
    np.testing.assert_allclose(scene.mesh("Float").reflectance[0], px[..., :3].reshape(-1, 3).mean(0), rtol=1e-6)
    # an 8-bit sRGB image: Cycles decodes after blending the stored texels, so its area mean is the mean
    # of the decoded bilinear blend (here on a fine grid over the periodic image), not of decoded texels
    np.testing.assert_allclose(scene.mesh("Byte").reflectance[0], decoded_blend_mean(stored) * F05, rtol=2e-3)
    np.testing.assert_allclose(scene.mesh("Data").reflectance[0], stored.reshape(-1, 3).mean(0), rtol=1e-5)
    assert scene.mesh("Byte").corner_reflectance is None  # no UV map: the mean everywhere


def decoded_blend_mean(stored, n=400):
    """Area mean of sRGB-decoded bilinear blends of a periodic (H, W, 3) image, on an n × n grid."""
    h, w = stored.shape[:2]
    x, y = (np.arange(n) + 0.5) / n * w - 0.5, (np.arange(n) + 0.5) / n * h - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[None, :, None], (y - y0)[:, None, None]
    blend = sum(wgt * stored[np.ix_((y0 + dy) % h, (x0 + dx) % w)]
                for dx, dy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy),
                                    (1, 1, fx * fy)))
    return srgb_decode(blend).reshape(-1, 3).mean(0)


def test_image_texture_through_uvs_matches_cycles_vertex_bake():
    """A 4 × 4 two-tone sRGB checker spread once over a 3 × 3-face quad: each corner's albedo is the
    texture at its UV as Cycles' vertex bake multiplies it (measured: DIFFUSE with / without colour),
    each triangle's the texture's mean over it, and the light mesh clusters the textured floor as one
    material."""
    px = np.ones((4, 4, 4))
    checker = (np.add.outer(np.arange(4), np.arange(4)) % 2).astype(bool)
    px[..., :3] = np.where(checker[..., None], (0.8, 0.6, 0.3), (0.2, 0.25, 0.1))
    mat = cb.image_diffuse_material("Tiles", cb.make_image("Tiles", px), "diffuse")
    size, cuts = 1.0, 3
    s = np.linspace(0, size, cuts + 1)
    verts = [(x, y, 0.0) for y in s for x in s]
    faces = [(j * 4 + i, j * 4 + i + 1, (j + 1) * 4 + i + 1, (j + 1) * 4 + i) for j in range(cuts) for i in range(cuts)]
    floor = cb.make_mesh_object("Floor", verts, faces, mat)
    uv = floor.data.uv_layers.new(name="UVMap")
    corner_xy = cb.corner_positions(floor)[:, :2] / size
    uv.data.foreach_set("uv", corner_xy.astype(np.float32).ravel())
    cb.add_light("P", "POINT", (0.5, 0.5, 1.0), 100.0)
    scene, warnings = extract()
    assert warnings == []
    m = scene.mesh("Floor")
    albedo = cb.bake_diffuse([floor], samples=4)["Floor"] / cb.bake_diffuse([floor], samples=4, color=False)["Floor"]
    np.testing.assert_allclose(m.corner_reflectance, albedo, rtol=0.003)
    # each triangle: the decoded blend averaged over its UV triangle (fine barycentric grid)
    stored = np.floor(px[..., :3] * 255 + 0.5) / 255
    a, b = np.meshgrid((np.arange(60) + 0.5) / 60, (np.arange(60) + 0.5) / 60)
    inside = a + b < 1
    bary = np.column_stack([1 - a[inside] - b[inside], a[inside], b[inside]])
    tri_uv = corner_xy[m.triangles]
    pts = np.einsum("pc,tcd->tpd", bary, tri_uv) * 4 - 0.5
    x0, y0 = np.floor(pts[..., 0]).astype(int), np.floor(pts[..., 1]).astype(int)
    fx, fy = (pts[..., 0] - x0)[..., None], (pts[..., 1] - y0)[..., None]
    blend = sum(wgt * stored[(y0 + dy) % 4, (x0 + dx) % 4]
                for dx, dy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy),
                                    (1, 1, fx * fy)))
    np.testing.assert_allclose(m.reflectance, srgb_decode(blend).mean(axis=1), rtol=0.01)
    assert np.ptp(m.reflectance[:, 0]) > 0.1  # the triangles do differ
    from radioptimization_addon.engine.meshing import build_elements

    elements = build_elements(scene, 2.0)  # one element for the whole floor: one material, its area mean
    assert elements.count == 1
    np.testing.assert_allclose(elements.reflectance[0], m.reflectance.mean(0), rtol=1e-9)  # equal areas


def test_image_average_matches_cycles():
    """A uniform 8-bit sRGB texture: the extracted albedo equals what Cycles bakes (sRGB decoding)."""
    px = np.ones((4, 4, 4))
    px[..., :3] = [0.5, 0.2, 0.9]
    rx = cb.make_quads("R", [(0, 0, 0)], 0.001, "+Z",
                       cb.image_diffuse_material("m", cb.make_image("img", px), "principled", 0.5))
    cb.add_light("P", "POINT", (0, 0, 1), 100.0)
    scene, _ = extract()
    albedo = cb.bake_diffuse([rx], samples=4)["R"].mean(0) / cb.bake_diffuse([rx], samples=4, color=False)["R"].mean(0)
    # measured: bake 0.2078, 0.0319, 0.7617 (= 0.9626 x sRGB-decoded 0.50196, 0.2, 0.90196)
    np.testing.assert_allclose(scene.mesh("R").reflectance[0], albedo, rtol=0.003)


def test_mix_shader_and_depsgraph_argument():
    mat, tree, out = cb._fresh_material("Mixed")
    diffuse = tree.nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (0.4, 0.6, 0.8, 1.0)
    emission = tree.nodes.new("ShaderNodeEmission")
    emission.inputs["Strength"].default_value = 2.0
    mix = tree.nodes.new("ShaderNodeMixShader")
    mix.inputs["Fac"].default_value = 0.25
    tree.links.new(diffuse.outputs[0], mix.inputs[1])
    tree.links.new(emission.outputs[0], mix.inputs[2])
    tree.links.new(mix.outputs[0], out.inputs["Surface"])
    quad("Lamp shade", mat)
    scene, warnings = extract_scene(bpy.context.evaluated_depsgraph_get())
    assert warnings == []
    m = scene.mesh("Lamp shade")
    np.testing.assert_allclose(m.reflectance[0], 0.75 * np.array([0.4, 0.6, 0.8]), rtol=1e-6)
    np.testing.assert_allclose(m.emission[0] * m.emission_strength, 0.25 * 2.0)


def test_principled_approximations_are_warned():
    quad("Car", cb.principled_material("Paint", (0.5, 0.1, 0.1), 0.5, coat_weight=1.0))
    _, warnings = extract()
    assert len(warnings) == 1
    assert "'Car'" in warnings[0] and "'Paint'" in warnings[0] and "Coat Weight" in warnings[0]


def test_unsupported_shader_falls_back_with_warning():
    mat, tree, out = cb._fresh_material("Shiny")
    glossy = tree.nodes.new("ShaderNodeBsdfGlossy")
    tree.links.new(glossy.outputs[0], out.inputs["Surface"])
    mat.diffuse_color = (0.3, 0.2, 0.1, 1.0)
    quad("Mirror", mat)
    scene, warnings = extract()
    np.testing.assert_allclose(scene.mesh("Mirror").reflectance[0], [0.3, 0.2, 0.1], rtol=1e-6)
    assert len(warnings) == 1 and "'Mirror'" in warnings[0] and "'Shiny'" in warnings[0]


def test_extracted_scene_predicts_the_bake():
    """Extraction + the light_units conversions reproduce a Cycles bake of a Principled receiver."""
    color = (0.7, 0.5, 0.3)
    rx = cb.make_quads("R", [(0, 0, 0), (0.4, -0.3, 0)], 0.001, "+Z", cb.principled_material("p", color, 0.5))
    cb.add_light("P", "POINT", (0.1, 0.2, 1.5), 80.0, color=(1.0, 0.9, 0.8))
    baked = cb.bake_diffuse([rx], samples=1)["R"]
    scene, _ = extract()
    m, lamp = scene.mesh("R"), scene.light("P")
    corner_albedo = np.empty((len(m.corner_vertex), 3))
    corner_albedo[m.triangles.reshape(-1)] = np.repeat(m.reflectance, 3, axis=0)
    irradiance = cb.point_irradiance(1.0, lamp.position, m.vertices[m.corner_vertex], (0, 0, 1))
    predicted = corner_albedo * irradiance[:, None] * lu.point_intensity(lamp.power, lamp.color) / np.pi
    np.testing.assert_allclose(predicted, baked, rtol=0.002)


# -------------------------------------------------------------------------------------------- lights


def test_point_light_fields():
    lamp = cb.add_light("P", "POINT", (1, 2, 3), 60.0, color=(1.0, 0.5, 0.25))
    lamp.data.exposure = 1.0
    lamp.data.use_temperature = True
    lamp.data.temperature = 3000
    blackbody = np.array(lamp.data.temperature_color)
    scene, warnings = extract()
    assert warnings == []
    p = scene.light("P")
    assert p in scene.point_lights
    np.testing.assert_allclose(p.position, [1, 2, 3])
    assert p.power == pytest.approx(120.0)
    np.testing.assert_allclose(p.color, np.array([1.0, 0.5, 0.25]) * blackbody, rtol=1e-6)


def test_spot_light_fields_and_cosn_property():
    rot = (0.3, -0.2, 0.5)
    cb.add_light("Blender", "SPOT", (0, 0, 2), 100.0, rotation=rot, spot_size=1.0, spot_blend=0.3)
    cosn = cb.add_light("Cosn", "SPOT", (1, 0, 2), 100.0)
    cosn["radiopt_cosn"] = {"flux": 12.5, "exponent": 7.0}
    scene, _ = extract()

    s = scene.light("Blender")
    assert s.model == "blender" and s.power == 100.0
    assert s.spot_size == pytest.approx(1.0) and s.spot_blend == pytest.approx(0.3)
    expected = Euler(rot).to_matrix() @ Vector((0, 0, -1))
    np.testing.assert_allclose(s.direction, expected, atol=1e-6)

    c = scene.light("Cosn")
    assert c.model == "cosn" and c.flux == 12.5 and c.exponent == 7.0
    np.testing.assert_allclose(c.direction, [0, 0, -1], atol=1e-7)

    cosn["radiopt_cosn"] = {"flux": 1.0}
    with pytest.raises(InputError, match="Cosn"):
        extract()


@pytest.mark.parametrize("shape", ["SQUARE", "RECTANGLE", "DISK", "ELLIPSE"])
def test_area_light_fields(shape):
    rot = (0.4, 0.1, -0.3)
    lamp = cb.add_light("A", "AREA", (1, 2, 3), 40.0, rotation=rot, shape=shape, size=0.6, size_y=0.2)
    lamp.scale = (1, 2, 1)
    scene, _ = extract()
    a = scene.light("A")
    sx, sy = (0.6, 0.6) if shape in ("SQUARE", "DISK") else (0.6, 0.2)
    rect = sx * (2 * sy)
    assert a.shape == ("RECTANGLE" if shape in ("SQUARE", "RECTANGLE") else shape)
    assert a.area == pytest.approx(rect if a.shape == "RECTANGLE" else rect * math.pi / 4)
    np.testing.assert_allclose(a.center, [1, 2, 3], atol=1e-7)
    np.testing.assert_allclose(a.normal, Euler(rot).to_matrix() @ Vector((0, 0, -1)), atol=1e-6)
    assert a.power == 40.0

    lamp.data.normalize = False
    scene, _ = extract()
    assert scene.light("A").power == pytest.approx(40.0 * a.area)


def test_mirrored_area_light_still_emits_along_minus_z():
    lamp = cb.add_light("A", "AREA", (0, 0, 1), 10.0, size=0.5)
    lamp.scale = (-1, 1, 1)
    scene, _ = extract()
    np.testing.assert_allclose(scene.light("A").normal, [0, 0, -1], atol=1e-7)


def test_sun_is_skipped_with_a_warning():
    cb.add_light("Sun", "SUN", (0, 0, 5), 3.0)
    scene, warnings = extract()
    assert scene.lights == []
    assert len(warnings) == 1 and "Sun" in warnings[0]
