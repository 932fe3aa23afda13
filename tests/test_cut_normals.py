"""Cut surfaces that read as surfaces (issue 20.1): consistent clipping. The samples next to a cut (the 3D
and 2D envelopes' surfaces between two styles, the cutters') are shaded with the cut's own normal. The
twin's geometry (reference/cut_normals.py, reference/cutters.py surface_distance) against closed forms,
the wall of a ball carved out of white noise (its speckle, the sphere's shading), the GPU against the
twin, and the variants that must not change."""

import math

import numpy as np
import pytest

import helpers
import test_gpu_vs_reference
from mida_paint.reference import cut_normals, cutters, mida
from mida_paint.reference.style import RegionStyle

W = H = 40
TOL = 2.0 / 255.0


def unit_to_world(location=(0.0, 0.0, 0.0), scale=1.0, rotation=None):
    m = np.eye(4)
    m[:3, :3] = (np.eye(3) if rotation is None else np.asarray(rotation)) * np.asarray(scale, float)
    m[:3, 3] = location
    return m


def rotation_x(degrees):
    a = math.radians(degrees)
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def random_directions(count, seed=0):
    v = np.random.default_rng(seed).normal(size=(count, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# ---- the twin's geometry against closed forms ---------------------------------------------------

def test_cutter_surface_distance_and_normal_of_each_shape():
    centre = np.array([0.3, -0.2, 0.5])
    u = random_directions(50)
    r = np.random.default_rng(1).uniform(0.2, 0.8, 50)
    sphere = cutters.Cutter("SPHERE", np.linalg.inv(unit_to_world(centre, 0.5, rotation_x(30))))
    d, n = cutters.surface_distance(sphere, centre + r[:, None] * u)
    assert np.allclose(d, np.abs(r - 0.5)) and np.allclose(n, u)
    # a tilted plane: the distance along its normal, the normal itself
    rot = rotation_x(40)
    plane = cutters.Cutter("PLANE", np.linalg.inv(unit_to_world(centre, 2.0, rot)))
    points = centre + np.random.default_rng(2).normal(size=(20, 3))
    d, n = cutters.surface_distance(plane, points)
    assert np.allclose(d, np.abs((points - centre) @ rot[:, 2])) and np.allclose(n, rot[:, 2])
    # a box of half edges (0.5, 1, 2): inside, the nearest face
    box = cutters.Cutter("BOX", np.linalg.inv(unit_to_world(centre, [0.5, 1.0, 2.0])))
    d, n = cutters.surface_distance(box, centre + np.array([[0.4, 0.0, 0.0], [0.0, -0.7, 1.0], [0.1, 0.2, -1.9]]))
    assert np.allclose(d, [0.1, 0.3, 0.1]) and np.allclose(n, [[1, 0, 0], [0, 1, 0], [0, 0, 1]])
    # a cylinder of radius 0.5, half height 1: its side or its cap, whichever is nearer
    cyl = cutters.Cutter("CYLINDER", np.linalg.inv(unit_to_world(centre, [0.5, 0.5, 1.0])))
    d, n = cutters.surface_distance(cyl, centre + np.array([[0.0, 0.3, 0.0], [0.1, 0.0, 0.95], [0.0, 0.7, 0.2]]))
    assert np.allclose(d, [0.2, 0.05, 0.2]) and np.allclose(np.abs(n), [[0, 1, 0], [0, 0, 1], [0, 1, 0]])


def ball_field(n=24, centre=(11.5, 11.5, 11.5), radius=9.0, stiffness=2.0, texels=32):
    """A metaball's field (Blender's s (1 - r^2 / R^2)^3) baked on texels^3 texels over an n^3 volume of
    unit voxels, its lookup as the twin reads it, and the surface radius at threshold 0.6."""
    f = np.arange(texels)
    pos = (f + 0.5) * n / texels - 0.5           # the texel centres, in voxels
    q = np.stack(np.meshgrid(pos, pos, pos, indexing="ij"), -1) - centre
    x = np.clip(1.0 - np.sum(q * q, -1) / radius ** 2, 0.0, None)
    field = stiffness * x ** 3
    lookup = mida._field_lookup(mida.EnvelopeInput(field, 0.6), np.array([n, n, n], float))
    return field, lookup, radius * math.sqrt(1.0 - (0.6 / stiffness) ** (1.0 / 3.0))


def test_the_envelope_field_gives_the_balls_distance_and_normal():
    field, lookup, surface = ball_field()
    centre = np.array([11.5, 11.5, 11.5])
    u = random_directions(200, 3)
    r = surface + np.random.default_rng(4).uniform(-1.0, 1.0, 200)
    d, n = cut_normals.field_distance(lookup, 0.6, np.full(3, 24 / 32), centre + r[:, None] * u, np.eye(4), 1.0)
    assert np.all(np.isfinite(d))
    true = np.abs(r - surface)
    # first order in the distance: the field's curvature over a voxel makes it up to a quarter off there
    assert np.all(np.abs(d - true) <= 0.25 * true + 0.02)
    assert np.degrees(np.arccos(np.clip(np.abs(np.sum(n * u, -1)), 0, 1))).max() < 2.0
    far, _ = cut_normals.field_distance(lookup, 0.6, np.full(3, 24 / 32), centre[None] + [[0.0, 0.0, 2.0]],
                                        np.eye(4), 1.0)
    assert np.isinf(far[0])                                     # deep inside: no cut near


def test_the_2d_envelopes_wall_is_perpendicular_to_the_view():
    """A stroke of radius 0.2 frame heights at the frame's centre, an orthographic camera of half height 1
    looking down -z: the wall is the cylinder of radius 0.4 about the view axis."""
    view_proj = np.diag([1.0, 1.0, -0.1, 1.0])
    screen = mida.ScreenInput(np.array([[0.5, 0.5, 0.2, 1.0]]), 0.5, view_proj, 1.0)
    wall = 0.4 * math.sqrt(1.0 - 0.5 ** (1.0 / 3.0))          # where 1 (1 - (r / 0.4)^2)^3 = 0.5
    angle = np.random.default_rng(5).uniform(0, 2 * math.pi, 30)
    r = wall + np.random.default_rng(6).uniform(-0.02, 0.02, 30)
    points = np.stack([r * np.cos(angle), r * np.sin(angle), np.random.default_rng(7).uniform(-3, 3, 30)], -1)
    d, n = cut_normals.screen_distance(screen, points, 0.05)
    assert np.abs(d - np.abs(r - wall)).max() < 2e-3
    assert np.allclose(np.abs(np.sum(n * np.stack([np.cos(angle), np.sin(angle), np.zeros(30)], -1), -1)), 1.0,
                       atol=1e-3)


def test_the_blend_takes_the_cuts_normal_within_w_and_the_gradients_beyond_2w():
    plane = cutters.Cutter("PLANE", np.eye(4))             # z = 0, normal +z
    geo = cut_normals.CutGeometry(1.0, np.eye(4), cutters=(plane,))
    z = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 3.0])
    world = np.stack([np.zeros(6), np.zeros(6), z], -1)
    gradient = np.tile([1.0, 0.0, 0.0], (6, 1))
    n = geo.blend(world, world, np.tile([0.0, -1.0, -1.0] / np.sqrt(2), (6, 1)), gradient)
    assert np.allclose(n[:3], [0, 0, 1]) and np.allclose(n[4:], gradient[4:])
    assert 0.0 < n[3, 0] < 1.0 and np.isclose(np.linalg.norm(n[3]), 1.0)     # half-way: between the two


def test_which_cuts_count():
    plain, other = RegionStyle(), RegionStyle(low=0.5, high=0.5)
    hide, inside = cutters.Cutter("PLANE", np.eye(4)), cutters.Cutter("SPHERE", np.eye(4), action="INSIDE")
    off = cutters.Cutter("PLANE", np.eye(4), cut_normal=False)
    screen = mida.ScreenInput(np.array([[0.5, 0.5, 0.2, 1.0]]), 0.5, np.eye(4), 1.0)
    assert cut_normals.geometry(np.eye(4), plain, plain, True, screen=screen) is None     # the same style: no cut
    geo = cut_normals.geometry(np.eye(4), plain, plain, True, cutters=(hide, inside, off), screen=screen)
    assert geo.cutters == (hide,) and geo.screen is None
    geo = cut_normals.geometry(np.eye(4), plain, other, True, cutters=(hide, inside, off), screen=screen)
    assert geo.cutters == (hide, inside) and geo.screen is screen
    assert cut_normals.geometry(np.eye(4), plain, other, False, screen=screen) is None      # switched off


# ---- a ball carved out of white noise ---------------------------------------------------------

N = 24
VOXEL = 0.05
TOP = 0.6                       # the box's top face (world z), the ball's centre on it
BOWL = 0.45                     # the carved ball's surface radius
SHADED = dict(mode='dvr', shade=True, absorption=60.0, base_color=(0.8, 0.8, 0.8))


def noise_scene(tmp_path, carve):
    """White noise in [0.2, 1] over a 24^3 box of edge 1.2 centred at the origin, drawn as shaded DVR
    (the default ramp: the base colour, opacity rising over [0, 1]); a ball of surface radius 0.45 at the
    top face's centre carved out by an envelope (its inside invisible) or a hiding sphere cutter; an
    orthographic camera looks down into the bowl."""
    import bpy
    values = np.random.default_rng(11).uniform(0.2, 1.0, (N, N, N)).astype(np.float32)
    path = helpers.write_vdb(tmp_path / "noise.vdb", values, voxel_size=(VOXEL,) * 3)
    obj = helpers.add_volume(path, low=0.0, high=1.0, **SHADED)
    obj.location = (-(N - 1) * VOXEL / 2,) * 3
    scene = helpers.setup_render(W, H)
    helpers.add_camera((0.0, 0.0, 3.0), ortho_scale=1.3)
    if carve == "envelope":
        inside = obj.data.mida.inside
        inside.range_low = inside.range_high = 0.5          # an empty range: the inside is carved away
        helpers.add_envelope(obj, [((0.0, 0.0, TOP), BOWL / math.sqrt(1.0 - (0.6 / 2.0) ** (1.0 / 3.0)))])
    else:
        empty = bpy.data.objects.new("Ball", None)
        empty.empty_display_type, empty.empty_display_size, empty.location = 'SPHERE', BOWL, (0.0, 0.0, TOP)
        scene.collection.objects.link(empty)
        obj.mida_cut.cutters.add().object = empty
    return obj, scene


def switch(obj, carve, on):
    if carve == "envelope":
        obj.data.mida.envelope_consistent_normals = on
    else:
        obj.mida_cut.cutters[0].use_cut_normal = on


def frame_cutters(obj):
    import bpy
    from mida_paint.engine import snapshot
    depsgraph = bpy.context.evaluated_depsgraph_get()
    return snapshot.volume_cutters(obj.evaluated_get(depsgraph), depsgraph)


def render_both(obj, scene, carve, on):
    switch(obj, carve, on)
    gpu, _ = helpers.render_frame()
    ref, depth = helpers.reference_frame(obj, scene, cutters=frame_cutters(obj), consistent_normals=on)
    test_gpu_vs_reference.assert_close(gpu, ref, TOL, quantile=0.99, max_tol=0.3)
    return gpu, ref, depth


def wall_pixels(depth):
    """The pixels that see the bowl's wall: their first visible sample lies at least 2 voxels below the
    top face (the camera at z = 3) and 3 voxels inside the bowl's rim."""
    x = (np.arange(W) + 0.5) / W * 1.3 - 0.65
    r = np.hypot(*np.meshgrid(x, x))
    return (depth > 3.0 - TOP + 2 * VOXEL) & (depth < 100.0) & (r < BOWL - 3 * VOXEL)


def speckle(rgba, pixels):
    """The variance of the wall's brightness less its smooth part (a pixel's difference from the mean of
    its four neighbours: the salt-and-pepper the issue names, not the bowl's shading from rim to centre)."""
    lum = rgba[..., :3].mean(-1)
    local = (np.roll(lum, 1, 0) + np.roll(lum, -1, 0) + np.roll(lum, 1, 1) + np.roll(lum, -1, 1)) / 4.0
    inner = pixels & np.roll(pixels, 1, 0) & np.roll(pixels, -1, 0) & np.roll(pixels, 1, 1) & np.roll(pixels, -1, 1)
    return float(np.var((lum - local)[inner])), int(inner.sum())


def sphere_shading(pixels):
    """Each wall pixel's colour shaded by the sphere's own normal where its ray meets the bowl (headlight
    Blinn-Phong with the style's defaults: ambient 0.3, diffuse 0.7, specular 0.2, shininess 24)."""
    x = (np.arange(W) + 0.5) / W * 1.3 - 0.65
    px, py = np.meshgrid(x, x)
    nz = np.sqrt(np.clip(1.0 - (px ** 2 + py ** 2) / BOWL ** 2, 0.0, 1.0))    # |n . view|
    return (0.8 * (0.3 + 0.7 * nz) + 0.2 * nz ** 24)[pixels]


@pytest.mark.parametrize("carve", ["envelope", "cutter"])
def test_the_wall_of_a_ball_carved_out_of_noise_reads_as_a_surface(empty_scene, tmp_path, carve):
    """With the cut's normals the wall's speckle falls by more than 10x, and its shading is the sphere's;
    GPU and twin agree with them off and on."""
    obj, scene = noise_scene(tmp_path, carve)
    off_gpu, off_ref, depth = render_both(obj, scene, carve, False)
    on_gpu, on_ref, _ = render_both(obj, scene, carve, True)
    pixels = wall_pixels(depth)
    before, count = speckle(off_gpu, pixels)
    after, _ = speckle(on_gpu, pixels)
    assert count > 60, "the view should see the bowl's wall"
    assert before > 10.0 * after, f"speckle {before:.5f} -> {after:.5f}"
    assert speckle(off_ref, pixels)[0] > 10.0 * speckle(on_ref, pixels)[0]
    expected = sphere_shading(pixels)
    for image in (on_gpu, on_ref):
        shade = image[..., :3].mean(-1)[pixels] / np.maximum(image[..., 3][pixels], 1e-6)
        assert np.quantile(np.abs(shade - expected), 0.9) < 0.03, np.quantile(np.abs(shade - expected), 0.9)
    assert np.abs(off_gpu[..., :3].mean(-1)[pixels] - expected).mean() > 0.05    # before: not the sphere's
    helpers.save_png_if_asked(f"cut_normals_{carve}_off", off_gpu)
    helpers.save_png_if_asked(f"cut_normals_{carve}_on", on_gpu)


def test_the_2d_envelopes_wall_against_the_twin(empty_scene, tmp_path):
    """A 2D envelope stroke carves a shaft through the noise (inside invisible) seen by a perspective
    camera off its axis: the shaft's wall takes the lifted screen normal, as the twin says."""
    import bpy
    values = np.random.default_rng(12).uniform(0.2, 1.0, (N, N, N)).astype(np.float32)
    path = helpers.write_vdb(tmp_path / "noise.vdb", values, voxel_size=(VOXEL,) * 3)
    obj = helpers.add_volume(path, low=0.0, high=1.0, **SHADED)
    obj.location = (-(N - 1) * VOXEL / 2,) * 3
    inside = obj.data.mida.inside
    inside.range_low = inside.range_high = 0.5
    scene = helpers.setup_render(W, H)
    helpers.add_camera((0.5, -0.6, 2.4))
    stroke = scene.mida.screen_strokes.add()
    stroke.location, stroke.radius = (0.5, 0.5), 0.25
    bpy.context.view_layer.update()
    ref_off, _ = helpers.reference_frame(obj, scene, consistent_normals=False)
    gpu, _ = helpers.render_frame()
    ref, _ = helpers.reference_frame(obj, scene)
    test_gpu_vs_reference.assert_close(gpu, ref, TOL, quantile=0.99, max_tol=0.3)
    assert np.abs(ref - ref_off).max() > 0.1, "the wall's shading should change"


def test_the_define_only_where_a_shaded_style_meets_a_cut(empty_scene, tmp_path):
    """WITH_CUT_NORMALS is compiled in only where a style shades and a cut counts: unshaded, switched off,
    or with the same style on both sides of the envelope, the variant is the one before (frames stay
    bit-identical: the frame digests)."""
    from types import SimpleNamespace
    from mida_paint.engine import frame
    shaded, flat = RegionStyle(mode="dvr", shade=True), RegionStyle(mode="dvr")
    carved = RegionStyle(mode="dvr", low=0.5, high=0.5)
    hide = cutters.Cutter("SPHERE", np.eye(4))

    def vol(outside, inside, consistent=True, found=()):
        return SimpleNamespace(outside=outside, inside=inside, march_styles=(outside, inside),
                               draw=SimpleNamespace(consistent_normals=consistent, cutters=found))
    envelope = {"WITH_SHADING": "", "WITH_ENVELOPE": ""}
    assert frame.cut_normal_defines(vol(shaded, carved), envelope) == {"WITH_CUT_NORMALS": ""}
    assert frame.cut_normal_defines(vol(shaded, carved), {"WITH_SHADING": "", "WITH_SCREEN": ""}) == \
        {"WITH_CUT_NORMALS": ""}
    assert frame.cut_normal_defines(vol(shaded, carved, consistent=False), envelope) == {}
    assert frame.cut_normal_defines(vol(shaded, shaded), envelope) == {}          # no cut between two styles
    assert frame.cut_normal_defines(vol(flat, carved), {"WITH_ENVELOPE": ""}) == {}   # nothing shades
    assert frame.cut_normal_defines(vol(shaded, shaded), {"WITH_SHADING": ""}) == {}
    assert frame.cut_normal_defines(vol(shaded, shaded, found=(hide,)), {"WITH_SHADING": ""}) == \
        {"WITH_CUT_NORMALS": ""}
    off = cutters.Cutter("SPHERE", np.eye(4), cut_normal=False)
    assert frame.cut_normal_defines(vol(shaded, shaded, found=(off,)), {"WITH_SHADING": ""}) == {}
    assert frame.cut_normal_defines(None, envelope) == {}


class Rows:
    """A panel layout that records the properties it is given (and takes every other call)."""

    def __init__(self, log):
        self.log = log

    def prop(self, data, name, **kwargs):
        self.log.append((data, name))

    def __getattr__(self, name):
        return lambda *args, **kwargs: Rows(self.log)


def test_the_envelope_and_cutters_panels_show_the_switches(empty_scene, tmp_path):
    """Both default on; the Envelope panel shows the volume's switch (also before an envelope exists: the 2D
    envelope's walls), the Cutters panel the active cutter's."""
    from types import SimpleNamespace
    from mida_paint.ui import cutters_panel, panels
    obj, _ = noise_scene(tmp_path, "cutter")
    assert obj.data.mida.envelope_consistent_normals and obj.mida_cut.cutters[0].use_cut_normal
    for has_envelope in (False, True):
        if has_envelope:
            helpers.add_envelope(obj, [((0.0, 0.0, 0.0), 0.3)])
        log = []
        panels.MIDA_PT_envelope.draw(SimpleNamespace(layout=Rows(log)), SimpleNamespace(object=obj))
        assert (obj.data.mida, "envelope_consistent_normals") in log
    log = []
    cutters_panel.MIDA_PT_cutters.draw(SimpleNamespace(layout=Rows(log)), SimpleNamespace(object=obj))
    assert (obj.mida_cut.cutters[0], "use_cut_normal") in log
