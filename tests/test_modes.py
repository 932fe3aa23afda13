"""The mode registry (modes/), the shader's modules and variants, the shared constants as defines,
and the uniform block a style packs itself into."""

import dataclasses
import itertools
import os
import re
from types import SimpleNamespace

import numpy as np
import pytest

import helpers
from test_gpu_vs_reference import assert_close, smooth_random

from mida_paint import gpu_shaders, modes
from mida_paint.engine import frame
from mida_paint import constants
from mida_paint.reference import mida, modes as reference_modes
from mida_paint.reference.style import RegionStyle

SHADERS = os.path.dirname(gpu_shaders.__file__)
W, H = 40, 32


def glsl(name):
    with open(os.path.join(SHADERS, name), encoding="utf-8") as fh:
        return fh.read()


def glsl_functions(text):
    return set(re.findall(r"^\w+\s+(\w+)\s*\(", text, re.M))


@pytest.mark.parametrize("name", modes.NAMES)
def test_every_mode_has_its_glsl_numpy_twin_and_entry(name):
    mode = modes.MODES[name]
    assert mode.name == name and mode.label and mode.description
    defined = glsl_functions(glsl(f"modes/{name}.glsl"))
    wanted = {f"{name}_{function}" for _, function, _, _ in gpu_shaders.MODE_FUNCTIONS}
    assert wanted <= defined, f"missing in modes/{name}.glsl: {sorted(wanted - defined)}"
    twin = reference_modes.get(name)
    missing = [f for f in reference_modes.FUNCTIONS if not callable(getattr(twin, f, None))]
    assert not missing, f"reference/modes/{name}.py lacks {missing}"
    # the optional steps: the shader and the twin have the same ones
    state, _ = gpu_shaders.mode_source(name)
    assert bool(state) == (f"{name}_init" in defined) == callable(getattr(twin, "init", None)), name
    for _, function, _ in gpu_shaders.OPTIONAL_FUNCTIONS:
        if function != "finish" or not mode.defers_colour:    # the twin adds a deferred colour at once
            assert (f"{name}_{function}" in defined) == callable(getattr(twin, function, None)), function
    assert mode.defers_colour == bool(re.search(r"\bfloat deferred_w;", state))
    for field in ("pack", "visible_intervals", "draw"):
        assert callable(getattr(mode, field))


@pytest.mark.parametrize("name", modes.NAMES)
def test_mode_properties_are_style_properties_and_its_panel_draws_them(addon, name):
    from mida_paint import props
    mode = modes.MODES[name]
    style_props = set(props.MIDA_RegionStyle.bl_rna.properties.keys())
    assert set(mode.properties) <= style_props, set(mode.properties) - style_props

    class Layout:
        """Records the properties a draw callable puts on the panel."""
        def __init__(self, drawn):
            self.drawn = drawn

        def prop(self, data, name, **kw):
            assert data is style
            self.drawn.append(name)

        def template_color_ramp(self, data, name, **kw):
            assert data is style.ramp and name == "color_ramp"

        def column(self, **kw):
            return self

        def context_pointer_set(self, name, data):
            assert data is style

        def operator(self, idname, **kw):
            assert idname in {"mida.style_ramp_new", "mida.tf_rectangle_add", "mida.tf_rectangle_remove"}

        def template_list(self, list_type, list_id, data, name, active_data, active_name, **kw):
            assert data is style and active_data is style
            self.drawn.append(name)

        def label(self, **kw):
            pass

        row = box = column

    drawn = []
    # every state of the style's switches (a ramp on or off, a ramp texture or none, shading on or off)
    for use_ramp, ramp, shade in itertools.product((False, True), (None, object()), (False, True)):
        style = SimpleNamespace(mode=name, use_ramp=use_ramp, ramp=ramp, shade=shade, range_low=0.0,
                                range_high=1.0)
        modes.draw_style(Layout(drawn), style)
    assert sorted(set(drawn)) == sorted(mode.properties)


@pytest.mark.parametrize("name", modes.NAMES)
def test_the_entry_stops_on_opacity_where_its_twin_does(name):
    """modes.stops_on_opacity (the frame's choices that hang on it) answers as the twin's stops_on_opacity,
    which the GLSL's matches frame for frame."""
    twin = reference_modes.get(name)
    for gamma in (-1.0, -0.5, 0.0, 1.0):
        style = RegionStyle(mode=name, gamma=gamma, low=0.2, high=0.8)
        assert modes.stops_on_opacity(style) == bool(twin.stops_on_opacity(twin.style(style, (0.0, 1.0)))), gamma


@pytest.mark.parametrize("name", modes.NAMES)
def test_shading_is_a_capability_of_the_entry(name):
    """A mode declares its shading (Mode.shading); the registry packs, draws and lists it, so no
    mode's own file names a shading property or packs a shading member."""
    from mida_paint.modes import shading
    mode = modes.MODES[name]
    with open(os.path.join(os.path.dirname(modes.__file__), f"{name}.py"), encoding="utf-8") as fh:
        text = fh.read()
    assert not re.search(r"[\"'](shade|light_source|ambient|diffuse|specular|shininess|gradient_opacity)[\"']", text)
    style = RegionStyle(mode=name, shade=True, gradient_opacity=0.5, light_source="SCENE", shininess=20.0)
    assert not {"lighting", "shading"} & set(mode.pack(style, (0.0, 1.0)))
    packed = modes.pack_region("outside", style, (0.0, 1.0))
    lights = set(shading.LIGHT_PROPERTIES)
    if mode.shading is None:
        assert "outside_lighting" not in packed and not lights & set(mode.properties)
        return
    assert lights <= set(mode.properties)
    weight = 0.5 if mode.shading.gradient_opacity else 0.0
    assert packed["outside_lighting"] == [1.0, weight, 1.0, 0.0]
    assert packed["outside_shading"] == [style.ambient, style.diffuse, style.specular, 20.0]
    unshaded = modes.pack_region("outside", dataclasses.replace(style, shade=False), (0.0, 1.0))
    assert unshaded["outside_lighting"][0] == (0.0 if mode.shading.switch else 1.0)


def python_files_outside_the_modes():
    """The extension's .py files, but for the modes' own (modes/, reference/modes/), the tests and
    the benchmarks (which name modes to test and time them)."""
    root = os.path.dirname(SHADERS)
    for folder, subfolders, files in os.walk(root):
        rel = os.path.relpath(folder, root)
        if rel.split(os.sep)[0] in {".venv", ".git", "tests", "bench", "modes", "wheels"} or \
                rel == os.path.join("reference", "modes"):
            subfolders[:] = []
            continue
        yield from (os.path.join(folder, f) for f in files if f.endswith(".py"))


def mode_name_comparisons(path):
    """(line, name) of each comparison (==, !=, in, not in) of a registered mode's name as a literal."""
    import ast
    found = []
    for node in ast.walk(ast.parse(open(path, encoding="utf-8").read(), path)):
        if isinstance(node, ast.Compare):
            for side in (node.left, *node.comparators):
                literals = side.elts if isinstance(side, (ast.Tuple, ast.List, ast.Set)) else [side]
                found += [(node.lineno, c.value) for c in literals
                          if isinstance(c, ast.Constant) and c.value in modes.NAMES]
    return found


def test_no_mode_is_named_outside_its_files(tmp_path):
    """What sets a mode apart is a property of its registry entry (Mode.ramp_optional, lut2d,
    defers_colour, shading, ...), never a comparison of its name elsewhere."""
    found = [f"{os.path.relpath(path, os.path.dirname(SHADERS))}:{line} compares {name!r}"
             for path in python_files_outside_the_modes() for line, name in mode_name_comparisons(path)]
    assert not found, "\n".join(found)
    planted = tmp_path / "planted.py"          # the scan sees each form of comparison
    planted.write_text('a = s.mode == "mida"\nb = "dvr2d" != s.mode\nc = s.mode in ("x", "iso")\n'
                       'd = s.mode not in {"hidden"}\ne = s.mode == "mida_paint"\n')
    assert [name for _, name in mode_name_comparisons(planted)] == ["mida", "dvr2d", "iso", "hidden"]


def test_each_mode_state_lives_in_its_own_files():
    """The Composite (shader and twin) holds the colour, opacity and depth alone; a mode's per-ray
    state is a struct in its own GLSL file, read only there, and a State in its own twin; a pass
    compiles in the state of its modes alone."""
    common = glsl("march_common.glsl")
    body = re.search(r"^struct Composite \{\n(.*?)^\};", common, re.M | re.S).group(1)
    assert re.findall(r"^\s*\w+\s+(\w+);", body, re.M) == ["C", "A", "depth"]
    assert gpu_shaders.STATE_SLOT in body
    assert [f.name for f in dataclasses.fields(mida.Composite)] == ["C", "A", "depth", "states"]
    sources = [f for f in os.listdir(SHADERS) if f.endswith((".glsl", ".frag"))]
    sources += [f"modes/{f}" for f in os.listdir(os.path.join(SHADERS, "modes"))]
    stateful = []
    for name in modes.NAMES:
        state, _ = gpu_shaders.mode_source(name)
        if state:
            stateful.append(name)
            assert callable(reference_modes.get(name).init)
        for file in sources:
            text = glsl(file)
            if file != f"modes/{name}.glsl":
                assert not re.search(rf"\bacc\.{name}\.|\b{gpu_shaders.state_type(name)}\b", text), (name, file)
    assert set(stateful) == {"mida", "mip", "minip", "iso", "cinematic", "labels"}
    # where a mode reads state, it reads its own
    for file in (f"modes/{f}" for f in os.listdir(os.path.join(SHADERS, "modes"))):
        read = set(re.findall(r"\bacc\.(\w+)\.", glsl(file)))
        assert read <= {file[len("modes/"):-len(".glsl")]}, (file, read)
    # the state of the pass's modes alone: DVR carries none, MIDA with MIP theirs
    assert "struct MidaState" not in gpu_shaders.raymarch_source("dvr", "dvr")
    assert "  MidaState mida;" not in gpu_shaders.raymarch_source("dvr", "dvr")
    both = gpu_shaders.raymarch_source("mida", "mip")
    assert both.count("struct MidaState") == 1 and "  MipState mip;" in both and "IsoState" not in both


@pytest.mark.parametrize("outside, inside, rule", [
    ("dvr", "dvr", "stop_on_opacity"),
    ("mida", "mida", "stop_on_opacity || mida_settled(acc)"),
    ("mida", "iso", "stop_on_opacity || (inside_stops && mida_settled(acc))"),
    ("iso", "mida", "stop_on_opacity || (outside_stops && mida_settled(acc))"),
])
def test_the_early_termination_rule_is_written_for_the_pass_modes(outside, inside, rule):
    """A ray may stop once opaque where each region's mode stops on opacity alone or its state has
    settled (MIDA: the running maximum at the top); no mode is named in the march."""
    assert f"  return {rule};\n" in gpu_shaders.region_dispatch(outside, inside)
    assert "fmax" not in glsl("mida_raymarch.frag")


@pytest.mark.parametrize("settling", [(), ("a",), ("b",), ("a", "b")])
@pytest.mark.parametrize("outside, inside", [("a", "a"), ("a", "b")])
def test_the_early_termination_rule_is_each_region_stops_or_settled(monkeypatch, outside, inside, settling):
    """The written rule, evaluated for every value of its inputs, is 'for each region: its mode stops
    on opacity or its state has settled' (test modes a and b, settling or not)."""
    monkeypatch.setattr(gpu_shaders, "mode_defines", lambda mode, function: mode in settling)
    rule = gpu_shaders._settled(outside, inside).replace("||", " or ").replace("&&", " and ")
    for so, si, sa, sb in itertools.product((False, True), repeat=4):
        settled = {"a": sa and "a" in settling, "b": sb and "b" in settling}
        names = {"stop_on_opacity": so and si, "outside_stops": so, "inside_stops": si,
                 "a_settled": lambda acc: settled["a"], "b_settled": lambda acc: settled["b"], "acc": None}
        want = (so or settled[outside]) and (si or settled[inside])
        assert eval(rule, {}, names) == want, (rule, so, si, sa, sb)


def test_finishes_and_deferred_colours_follow_the_entries():
    """A mode that defers a colour finishes first and has its deferred weight scaled with C;
    modes without a finish are not called."""
    assert modes.finish_order("mida", "iso") == ["iso", "mida"]
    assert modes.finish_order("mip", "minip") == ["mip", "minip"]
    assert [m for m in modes.NAMES if modes.MODES[m].defers_colour] == ["iso", "labels"]
    text = gpu_shaders.region_dispatch("mida", "iso")
    assert text.index("iso_finish(acc);") < text.index("mida_finish(acc);")
    assert "acc.iso.deferred_w *= beta;" in text
    assert "deferred_w" not in gpu_shaders.region_dispatch("mida", "dvr")
    assert "_finish(acc);" not in gpu_shaders.region_dispatch("dvr", "hidden")


def test_common_shader_code_reaches_the_modes_only_through_the_region_dispatch():
    """No mode's functions are called from the march, the envelope, the layers or the common part:
    a new mode is its own file plus its registry entry."""
    common = "".join(glsl(f) for f in ("march_common.glsl", "envelope.glsl", "layers.glsl", "mida_raymarch.frag"))
    for name in modes.NAMES:
        assert not re.search(rf"\b{name}_\w+\s*\(", common), name
    dispatch = gpu_shaders.region_dispatch("mida", "mida")
    called = set(re.findall(r"return (\w+)\(", dispatch))
    assert called == {f"mida_{f}" for _, f, _, _ in gpu_shaders.MODE_FUNCTIONS}
    assert dispatch.count("mida_finish(acc);") == 1


def test_region_dispatch_sends_each_region_to_its_mode():
    text = gpu_shaders.region_dispatch("mida", "iso")
    assert "bool region_sees(bool inside, Style s, vec2 min_max)" in text
    assert "return inside ? iso_sees(s, min_max) : mida_sees(s, min_max);" in text
    assert text.count("mida_finish(acc);") == 1 and text.count("iso_finish(acc);") == 1
    source = gpu_shaders.raymarch_source("mida", "mida")
    # the order the modules need: common, mode, dispatch, envelope, layers, main
    order = [source.index(s) for s in ("struct Composite", "float mida_accumulate", "region_accumulate(",
                                       "float screen_field", "vec4 layer_color", "void main()")]
    assert order == sorted(order)


def test_constants_live_in_python_only():
    """The GLSL gets the shared numbers as defines and never spells one itself."""
    defines = gpu_shaders.constant_defines()
    assert set(defines) == set(constants.SHARED)
    for name, literal in defines.items():
        assert float(literal) == getattr(constants, name)
    assert defines["FAR_DEPTH"] == "10000000000.0" and defines["PEEL_LAYERS"] == "3"
    sources = [f for f in os.listdir(SHADERS) if f.endswith((".glsl", ".frag", ".vert", ".comp"))]
    sources += [f"modes/{f}" for f in os.listdir(os.path.join(SHADERS, "modes"))]
    for name in sources:
        text = glsl(name)
        for constant in constants.SHARED:
            assert not re.search(rf"#define\s+{constant}\b", text), f"{name} defines {constant}"
        assert not re.search(r"1\.0e10|1e10|1024\.0|strokes\[\d", text), f"{name} spells a shared constant"
    strokes = dict(gpu_shaders.frame_layout())["strokes"]
    assert strokes == 4 * constants.MAX_SCREEN_STROKES


def test_frame_layout_rejects_an_unknown_array_size(monkeypatch):
    monkeypatch.setattr(gpu_shaders, "source", lambda *names: "struct F {\n  vec4 a[NOT_A_CONSTANT];\n};")
    with pytest.raises(AttributeError):
        gpu_shaders.frame_layout()


def pack_arguments(outside, inside):
    """pack_uniforms' arguments for a small volume (data range 0-2) with these region styles."""
    grid = SimpleNamespace(shape=(8, 6, 4), value_min=0.0, value_max=2.0)
    entry = SimpleNamespace(grid=grid, cell_size=(8, 8, 8), cells=np.zeros((1, 1, 1, 2)), visible_boxes={})
    vol = frame.ResolvedVolume(SimpleNamespace(sample_rate=1.0, envelope=None), entry, np.eye(4), outside, inside)
    view = frame.FrameView(np.eye(4), np.eye(4), (10, 10), (0, 0, 10, 10))
    return vol, view, SimpleNamespace(screen=None, use_jitter=False, frame=1, frame_aspect=1.0)


def block_offsets():
    """(first, end) float of each member of the block."""
    offsets, at = {}, 0
    for name, size in gpu_shaders.frame_layout():
        offsets[name] = (at, at + size)
        at += size
    return offsets


def test_style_packs_itself_where_the_layout_says():
    """pack_uniforms puts each region's packed style at its members' offsets, as float32."""
    outside = RegionStyle(low=0.2, high=0.7, base_color=(1.0, 0.5, 0.25), gamma=0.3, opacity=0.8)
    inside = RegionStyle(low=0.5, high=0.5)            # empty range: inverse width 0
    block = frame.pack_uniforms(*pack_arguments(outside, inside))
    layout = gpu_shaders.frame_layout()
    assert block.dtype == np.float32 and block.size == sum(size for _, size in layout)
    offsets = block_offsets()
    for region, style in (("outside", outside), ("inside", inside)):
        packed = modes.pack_region(region, style, (0.0, 2.0))
        assert {f"{region}_range", f"{region}_color"} <= set(packed)
        for member, value in packed.items():
            lo, hi = offsets[member]
            assert np.array_equal(block[lo:hi], np.asarray(value, np.float32)), member
    gain = 0.5 * 0.5 / 2.0 + 1.0                       # compensation k r / R + floor
    assert np.allclose(block[slice(*offsets["outside_color"])], [1.0 * gain, 0.5 * gain, 0.25 * gain, 0.8])
    assert block[offsets["inside_range"][0] + 2] == 0.0
    with pytest.raises(ValueError, match="not in the block"):
        gpu_shaders.pack_block(layout, {**{n: np.zeros(s) for n, s in layout}, "outside_extra": [0.0] * 4})


def test_a_mode_packs_only_its_members(monkeypatch):
    """Members a region's mode does not pack are zeros; one the block does not have is refused."""
    mida_mode = modes.MODES["mida"]
    monkeypatch.setitem(modes.MODES, "range_only", dataclasses.replace(
        mida_mode, name="range_only", pack=lambda style, data_range: {"range": [1.0, 2.0, 3.0, 4.0]}))
    block = frame.pack_uniforms(*pack_arguments(RegionStyle(mode="range_only"), RegionStyle()))
    offsets = block_offsets()
    assert np.array_equal(block[slice(*offsets["outside_range"])], [1.0, 2.0, 3.0, 4.0])
    assert not block[slice(*offsets["outside_color"])].any()
    assert block[slice(*offsets["inside_color"])].any()            # the inside region is still MIDA's
    monkeypatch.setitem(modes.MODES, "extra", dataclasses.replace(
        mida_mode, pack=lambda style, data_range: {"extra": [0.0] * 4}))
    with pytest.raises(ValueError, match="outside_extra"):
        frame.pack_uniforms(*pack_arguments(RegionStyle(mode="extra"), RegionStyle()))


@pytest.mark.parametrize("name", modes.NAMES)
def test_visible_intervals_and_cell_test_agree_with_the_sample_test(name):
    """A cell the numpy twin's `sees` rejects holds no visible value, and `sees` is exactly
    'the cell's [min, max] meets a visible interval' of the registry."""
    rng = np.random.default_rng(5)
    twin, mode = reference_modes.get(name), modes.MODES[name]
    for low, high in ((0.2, 0.6), (0.5, 0.5), (0.7, 0.3)):
        region = RegionStyle(low=low, high=high, mode=name)
        s = twin.style(region, (0.0, 1.0))
        lo = rng.random(2000)
        hi = lo + rng.random(2000) * 0.3
        meets = np.zeros(lo.shape, bool)
        for a, b in mode.visible_intervals(region):
            meets |= (hi >= a) & (lo <= b)
        assert np.array_equal(twin.sees(s, lo, hi), meets)
        v = lo + (hi - lo) * rng.random(2000)        # a value inside each cell
        assert not np.any(twin.visible(s, v) & ~twin.sees(s, lo, hi))


@pytest.fixture
def fresh_shaders():
    """Compile from scratch, and leave no shader built with patched constants behind."""
    gpu_shaders._compiled.clear()
    yield
    gpu_shaders._compiled.clear()


def volume_scene(tmp_path, **style):
    path = helpers.write_vdb(tmp_path / "v.vdb", smooth_random((16, 16, 8), 4), voxel_size=(0.1,) * 3)
    obj = helpers.add_volume(path, low=0.25, high=0.9, **style)
    obj.location = (-0.8, -0.8, -0.4)
    scene = helpers.setup_render(W, H)
    helpers.add_camera((2.2, -1.8, 1.3))
    return obj, scene


def test_changed_constants_reach_the_shader_and_the_reference_alike(empty_scene, tmp_path, monkeypatch,
                                                                     fresh_shaders):
    """OPAQUE_ENOUGH and FAR_DEPTH set in Python alone change the GPU frame as they change the
    reference: the shader has no copy of its own."""
    obj, scene = volume_scene(tmp_path, gamma=-1.0, opacity=1.0)
    obj.data.mida.inside.gamma = -1.0                    # pure DVR: rays stop on opacity alone
    before, _ = helpers.render_frame()
    monkeypatch.setattr(constants, "OPAQUE_ENOUGH", 0.5)
    monkeypatch.setattr(mida, "OPAQUE_ENOUGH", 0.5)        # the reference's imported name
    monkeypatch.setattr(constants, "FAR_DEPTH", 4.0e9)
    gpu_shaders._compiled.clear()
    gpu, depth = helpers.render_frame()
    ref, _ = helpers.reference_frame(obj, scene)
    assert np.abs(gpu - before).max() > 0.1             # rays stop at A >= 0.5 now
    assert_close(gpu, ref)
    missed = before[..., 3] == 0.0
    assert missed.mean() > 0.05
    assert np.all(depth[missed] == 4.0e9)                # the shader's FAR_DEPTH, below the clear value


def test_variants_are_define_sets_compiled_once(empty_scene, tmp_path, fresh_shaders):
    obj, scene = volume_scene(tmp_path)
    helpers.render_frame()
    plain = gpu_shaders.raymarch_defines()
    assert {key for key in gpu_shaders._compiled if key[0] == "mida_raymarch"} == \
        {("mida_raymarch", tuple(sorted(plain.items())))}     # (and the sample accumulation's)
    helpers.add_envelope(obj, [((0.0, 0.0, 0.0), 0.5)])
    helpers.render_frame()
    obj.data.mida.envelope_opacity = 0.5
    helpers.render_frame()
    helpers.render_frame()
    marches = [dict(defines) for name, defines in gpu_shaders._compiled if name == "mida_raymarch"]
    keys = {"WITH_SURFACE" in defines: defines for defines in marches if "WITH_ENVELOPE" in defines}
    assert len(marches) == 3 and set(keys) == {False, True}
    assert keys[True]["OUTSIDE_MODE"] == keys[True]["INSIDE_MODE"] == "mida"
    shader = gpu_shaders.get("mida_raymarch", dict(gpu_shaders.raymarch_defines(with_surface=True)))
    assert shader is gpu_shaders._compiled[("mida_raymarch", tuple(sorted(keys[True].items())))]
    assert len([key for key in gpu_shaders._compiled if key[0] == "mida_raymarch"]) == 3


def test_regions_with_different_modes(empty_scene, tmp_path, monkeypatch, fresh_shaders):
    """Outside and inside drawn by two modes in one variant (the dispatch's two-mode path): a test
    mode 'swap', MIDA with the colour's channels reversed and no finish of its own, draws the
    inside; GPU and reference agree, and only the enclosed part changes."""
    import types
    obj, scene = volume_scene(tmp_path, base_color=(1.0, 0.5, 0.1), gamma=0.5)
    obj.data.mida.inside.base_color = (1.0, 0.5, 0.1)
    obj.data.mida.inside.gamma = -0.5
    helpers.add_envelope(obj, [((0.0, 0.0, 0.0), 0.7)])
    single, _ = helpers.render_frame()

    source = gpu_shaders.source

    def swap_glsl():
        text = re.sub(r"\bmida_", "swap_", source("modes/mida.glsl"))
        text = re.sub(r"\bMidaState\b", "SwapState", text.replace("acc.mida.", "acc.swap."))
        text = text.replace("f * s.color.rgb", "f * s.color.bgr")
        return re.sub(r"(void swap_finish\(inout Composite acc\)\n\{).*?\n\}", r"\1\n}", text, flags=re.S)

    def with_swap(*names):
        return "\n".join(swap_glsl() if name == "modes/swap.glsl" else source(name) for name in names)

    monkeypatch.setattr(gpu_shaders, "source", with_swap)
    march_defines = frame.march_defines
    monkeypatch.setattr(frame, "march_defines", lambda vol, baked: {**march_defines(vol, baked), "INSIDE_MODE": "swap"})
    twin = reference_modes.get("mida")
    swap = types.ModuleType("swap")
    swap.__dict__.update({f: getattr(twin, f) for f in reference_modes.FUNCTIONS})
    swap.style = lambda style, data_range: dataclasses.replace(twin.style(style, data_range),
                                                               color=twin.style(style, data_range).color[::-1])
    swap.__dict__.update({f: getattr(twin, f) for f in ("init", "settled")})
    swap.finish = lambda acc, state: None
    monkeypatch.setitem(modes.MODES, "swap", dataclasses.replace(modes.MODES["mida"], name="swap"))
    get = reference_modes.get
    monkeypatch.setattr(reference_modes, "get", lambda name: swap if name == "swap" else get(name))
    render_volume = mida.render_volume
    monkeypatch.setattr(mida, "render_volume", lambda *a, inside=None, **k: render_volume(
        *a, inside=dataclasses.replace(inside, mode="swap"), **k))

    mixed, _ = helpers.render_frame()
    assert any(dict(d).get("INSIDE_MODE") == "swap" for name, d in gpu_shaders._compiled)
    ref, _ = helpers.reference_frame(obj, scene)
    assert_close(mixed, ref)
    changed = np.abs(mixed - single).max(axis=-1) > 0.02
    assert 0.02 < changed.mean() < 0.6                   # the enclosed part, not the whole volume
    bluer = (mixed[..., 2] - mixed[..., 0]) > (single[..., 2] - single[..., 0]) + 0.05
    assert np.array_equal(bluer, bluer & changed) and bluer.any()
