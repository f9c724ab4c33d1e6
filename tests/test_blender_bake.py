"""Bake operator, writeback, cancel/restore and bad input (bpy wheel, background)."""

import numpy as np
import pytest

from conftest import color_array, cornell_box, emission, grid_mesh

pytest.importorskip("bpy")
pytestmark = pytest.mark.blender


def corner_positions(mesh):
    co = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    cv = np.empty(len(mesh.loops), np.int32)
    mesh.loops.foreach_get("vertex_index", cv)
    return co.reshape(-1, 3)[cv]


def raw_bits(mesh, name):
    attr = mesh.color_attributes[name]
    prop = "color_srgb" if attr.data_type == "BYTE_COLOR" else "color"
    buf = np.empty(len(attr.data) * 4, np.float32)
    attr.data.foreach_get(prop, buf)
    return attr.data_type, attr.domain, buf.view(np.uint32).copy()


def settings(bpy, **kw):
    from radiosity_addon.blender.pipeline import BakeSettings

    return BakeSettings.from_scene(bpy.context.scene, **kw)


def test_bake_writes_attribute_light_and_color_bleeding(bpy_clean, cornell):
    bpy = bpy_clean
    floor = cornell["Floor"].data
    result = bpy.ops.radiosity.bake()
    assert result == {"FINISHED"}
    attr = floor.color_attributes["Radiosity"]
    assert attr.data_type == "FLOAT_COLOR" and attr.domain == "CORNER"
    assert len(attr.data) == len(floor.loops) == 144
    ca = floor.color_attributes
    assert ca.active_color_name == "Radiosity"
    assert ca[ca.render_color_index].name == "Radiosity"
    col = color_array(floor, "Radiosity")
    pos = corner_positions(floor)
    x, y = pos[:, 0], pos[:, 1]
    lum = col[:, :3].mean(1)
    under = (np.abs(x) < 0.35) & (np.abs(y) < 0.35)
    corners = (np.abs(x) > 0.65) & (np.abs(y) > 0.65)
    assert lum[under].mean() > 1.15 * lum[corners].mean()
    near_red = (x < -0.65) & (np.abs(y) < 0.35)
    middle = under
    rg = col[:, 0] / col[:, 1]
    assert rg[near_red].mean() > 1.1 * rg[middle].mean()
    near_green = (x > 0.65) & (np.abs(y) < 0.35)
    assert rg[near_green].mean() < rg[middle].mean() / 1.1
    assert np.all(col[:, 3] == 1.0)
    # The light itself shows its emitted radiance (plus a little reflected light: rho = 0).
    light = color_array(cornell["Light"].data, "Radiosity")
    np.testing.assert_allclose(light[:, :3], 8.0, rtol=1e-6)
    st = bpy.context.scene.radiosity
    assert st.last_patches == 434 and st.last_rays > 0 and "434 patches" in st.last_status


def test_other_data_unchanged_and_excluded_untouched(bpy_clean, cornell):
    bpy = bpy_clean
    back = cornell["Back"]
    cornell["Front"].radiosity.mode = "EXCLUDE"
    me = back.data
    uv = me.uv_layers.new(name="UVMap")
    uv.uv.foreach_set("vector", np.random.default_rng(1).random(len(me.loops) * 2).astype(np.float32))
    paint = me.color_attributes.new("Paint", "BYTE_COLOR", "POINT")
    paint.data.foreach_set("color_srgb", np.random.default_rng(2).random(len(me.vertices) * 4).astype(np.float32))
    me.color_attributes.active_color_name = "Paint"

    def state():
        out = {}
        for a in me.attributes:
            if a.name == "Radiosity":
                continue
            n = len(a.data)
            if a.data_type in ("FLOAT_COLOR", "BYTE_COLOR"):
                buf = np.empty(n * 4, np.float32)
                a.data.foreach_get("color", buf)
            elif a.data_type in ("FLOAT_VECTOR", "FLOAT2", "INT32_2D"):
                k = {"FLOAT_VECTOR": 3, "FLOAT2": 2, "INT32_2D": 2}[a.data_type]
                buf = np.empty(n * k, np.float32 if a.data_type != "INT32_2D" else np.int32)
                a.data.foreach_get("vector" if a.data_type != "INT32_2D" else "value", buf)
            else:
                buf = np.empty(n, np.float64)
                a.data.foreach_get("value", buf)
            out[a.name] = buf.copy()
        return out, len(me.polygons), len(me.loops), [m.name for m in me.materials]

    before = state()
    bpy.ops.radiosity.bake()
    after = state()
    assert before[1:] == after[1:]
    assert before[0].keys() == after[0].keys()
    for k in before[0]:
        np.testing.assert_array_equal(before[0][k], after[0][k], err_msg=k)
    assert "Radiosity" in me.color_attributes
    assert cornell["Front"].data.color_attributes.get("Radiosity") is None


def test_point_domain_byte_type_exposure_and_seed(bpy_clean, cornell):
    from radiosity_addon.blender.pipeline import bake

    bpy = bpy_clean
    floor = cornell["Floor"].data
    bake(settings=settings(bpy, seed=3))
    a = color_array(floor, "Radiosity").copy()
    bake(settings=settings(bpy, seed=3))
    np.testing.assert_array_equal(a, color_array(floor, "Radiosity"))   # deterministic
    bake(settings=settings(bpy, seed=4))
    assert not np.array_equal(a, color_array(floor, "Radiosity"))
    bake(settings=settings(bpy, seed=3, exposure=1.0))
    np.testing.assert_allclose(color_array(floor, "Radiosity")[:, :3], 2 * a[:, :3], rtol=1e-6)

    bake(settings=settings(bpy, seed=3, domain="POINT"))
    attr = floor.color_attributes["Radiosity"]
    assert attr.domain == "POINT" and attr.data_type == "FLOAT_COLOR"
    assert len(attr.data) == len(floor.vertices) == 49

    # Where differently lit faces meet (the blocks' corners), a vertex is the mean of its
    # face corners, as Cycles bakes POINT colors: a quad's corner counts once, however
    # the quad was split into triangles.
    bpy.ops.mesh.primitive_cube_add(size=0.6, location=(0.2, 0.1, 0.5), rotation=(0.3, 0.2, 0.5))
    block = bpy.context.object.data                   # 6 quads, 8 vertices on 3 faces each
    bake(settings=settings(bpy, seed=3))
    c = color_array(block, "Radiosity")[:, :3].astype(np.float64)
    bake(settings=settings(bpy, seed=3, domain="POINT"))
    pv = color_array(block, "Radiosity")[:, :3]
    lv = np.empty(len(block.loops), np.int64)
    block.loops.foreach_get("vertex_index", lv)
    want = np.stack([np.bincount(lv, weights=c[:, k], minlength=8) for k in range(3)], 1) / 3
    assert np.ptp(c.sum(1)) > 0.5 * c.sum(1).mean()    # its faces are lit differently
    np.testing.assert_allclose(pv, want, rtol=1e-5)
    bpy.data.objects.remove(bpy.context.object)

    ev = float(np.log2(1.0 / np.median(a[:, :3])))   # half the values end above 1
    bake(settings=settings(bpy, seed=3, data_type="BYTE_COLOR", exposure=ev))
    attr = floor.color_attributes["Radiosity"]
    assert attr.data_type == "BYTE_COLOR" and attr.domain == "CORNER"
    b = color_array(floor, "Radiosity")
    hot = 2.0 ** ev * a[:, :3] > 1.0
    assert hot.any() and (~hot).any()
    np.testing.assert_allclose(b[:, :3][hot], 1.0, atol=1e-6)      # clipped, not wrapped
    cold = 2.0 ** ev * a[:, :3] < 0.95
    assert b[:, :3][cold].max() < 1.0
    np.testing.assert_allclose(b[:, :3][cold], 2.0 ** ev * a[:, :3][cold], atol=0.02)  # 8-bit sRGB
    assert [c.name for c in floor.color_attributes] == ["Radiosity"]


def _prefill(mesh, data_type, domain, seed):
    attr = mesh.color_attributes.new("Radiosity", data_type, domain)
    vals = np.random.default_rng(seed).random(len(attr.data) * 4).astype(np.float32)
    attr.data.foreach_set("color_srgb" if data_type == "BYTE_COLOR" else "color", vals)


def test_cancel_restores_previous_values_bit_for_bit(bpy_clean, cornell):
    from radiosity_addon.blender.pipeline import bake

    bpy = bpy_clean
    floor, left, back = cornell["Floor"].data, cornell["Left"].data, cornell["Back"].data
    _prefill(floor, "FLOAT_COLOR", "CORNER", 1)
    _prefill(left, "BYTE_COLOR", "POINT", 2)       # another type and domain than the bake's
    back.color_attributes.new("Paint", "FLOAT_COLOR", "POINT")
    back.color_attributes.active_color_name = "Paint"
    before = {m.name: raw_bits(m, "Radiosity") for m in (floor, left)}
    calls = []

    def progress(info):
        if not hasattr(info, "residual"):   # the other stages' StageProgress
            return None
        calls.append(info.residual)
        return len(calls) < 2           # cancel at the second batch

    report = bake(progress=progress)
    assert report.cancelled and len(calls) == 2
    for m in (floor, left):
        t, d, bits = raw_bits(m, "Radiosity")
        assert (t, d) == before[m.name][:2]
        np.testing.assert_array_equal(bits, before[m.name][2])
    assert back.color_attributes.get("Radiosity") is None            # new attribute removed
    assert back.color_attributes.active_color_name == "Paint"


def test_modal_worker_cancel_after_preview_restores(bpy_clean, cornell):
    """The modal operator's worker-thread path, driven by hand (no event loop headless)."""
    from radiosity_addon.blender import operators, pipeline

    bpy = bpy_clean
    floor, left, back = cornell["Floor"].data, cornell["Left"].data, cornell["Back"].data
    _prefill(floor, "FLOAT_COLOR", "CORNER", 5)
    _prefill(left, "BYTE_COLOR", "POINT", 6)        # the preview replaces it by FLOAT/CORNER
    back.color_attributes.new("Paint", "FLOAT_COLOR", "POINT")
    back.color_attributes.active_color_name = "Paint"
    before = raw_bits(floor, "Radiosity")
    before_left = raw_bits(left, "Radiosity")
    job = pipeline.BakeJob(bpy.context.scene, bpy.context.view_layer).prepare()
    runner = operators._Runner(job)
    inner = runner._progress
    calls = []

    def progress(info):
        ok = inner(info)
        if hasattr(info, "stage"):          # the solve's set-up: not a batch
            return ok
        calls.append(1)
        if len(calls) >= 2:
            runner.cancel()
            return False
        return ok

    runner._progress = progress
    runner.start()
    assert runner.done.wait(60)
    assert runner.error is None
    item, colors = runner.drain()
    assert colors is not None and item["shots"] > 0
    job.write(colors)                                    # a preview reached the meshes
    assert not np.array_equal(raw_bits(floor, "Radiosity")[2], before[2])
    assert raw_bits(left, "Radiosity")[:2] == ("FLOAT_COLOR", "CORNER")
    assert back.color_attributes.active_color_name == "Radiosity"
    report = job.finish(runner.solution)
    assert report.cancelled
    np.testing.assert_array_equal(raw_bits(floor, "Radiosity")[2], before[2])
    t, d, bits = raw_bits(left, "Radiosity")
    assert (t, d) == before_left[:2]
    np.testing.assert_array_equal(bits, before_left[2])
    assert back.color_attributes.get("Radiosity") is None
    assert back.color_attributes.active_color_name == "Paint"
    assert "Esc" in operators.status_text(item, 0.02)


def test_modal_worker_completes(bpy_clean, cornell):
    from radiosity_addon.blender import operators, pipeline

    bpy = bpy_clean
    job = pipeline.BakeJob(bpy.context.scene, bpy.context.view_layer).prepare()
    runner = operators._Runner(job)
    runner.start()
    assert runner.done.wait(60) and runner.error is None
    report = job.finish(runner.solution)
    assert not report.cancelled and report.residual <= 0.02
    ref = color_array(cornell["Floor"].data, "Radiosity").copy()
    bpy.ops.radiosity.bake()
    np.testing.assert_array_equal(ref, color_array(cornell["Floor"].data, "Radiosity"))


def test_modal_worker_cancelled_in_the_shade_stage_restores(bpy_clean, cornell):
    """Esc while the corners are shaded (after the solve): the bake stops there and the
    previous colors come back, as Esc during the solve does."""
    from radiosity_addon.blender import operators, pipeline

    bpy = bpy_clean
    floor = cornell["Floor"].data
    bpy.ops.radiosity.bake()
    before = raw_bits(floor, "Radiosity")
    bpy.context.scene.radiosity.seed = 3
    job = pipeline.BakeJob(bpy.context.scene, bpy.context.view_layer).prepare()
    runner = operators._Runner(job)
    inner = runner._progress
    steps = []

    def progress(info):
        ok = inner(info)
        if getattr(info, "stage", "") == "shade":
            steps.append(info.step)
            runner.cancel()
            return False
        return ok

    runner._progress = progress
    runner.start()
    assert runner.done.wait(60) and runner.error is None
    # The ray index is built first (no cancel point), then Esc stops the shade stage at
    # its first step.
    assert steps[:2] == ["building the ray index", "placing shading points"]
    assert steps[-1] == "placing shading points" and runner.colors is None
    item, _ = runner.drain()
    assert item["step"] in steps
    text = operators.status_text(item, 0.02)
    assert f"shading ({item['step']})" in text and "Esc" in text
    assert operators.SOLVE_SHARE <= operators.bar_fraction(item, 0.02) <= 1.0
    report = job.finish(runner.solution)
    assert report.cancelled
    np.testing.assert_array_equal(raw_bits(floor, "Radiosity")[2], before[2])


def test_cli_bake_cancelled_while_the_patches_light_is_computed(bpy_clean, cornell):
    """The solve's set-up (the lamps' light on every patch, the back sides) reports its
    progress too, and a cancel there stops the bake with the colors as they were."""
    from radiosity_addon.blender import pipeline

    bpy = bpy_clean
    floor = cornell["Floor"].data
    bpy.ops.radiosity.bake()
    before = raw_bits(floor, "Radiosity")
    ld = bpy.data.lights.new("Lamp", "POINT")
    ld.energy = 50.0
    lamp = bpy.data.objects.new("Lamp", ld)
    lamp.location = (0.2, 0.1, 1.0)
    bpy.context.scene.collection.objects.link(lamp)
    seen = []

    def progress(info):
        seen.append((getattr(info, "stage", "solve"), getattr(info, "step", "")))
        return False if seen[-1] == ("solve", "light on the patches") else None

    report = pipeline.bake(bpy.context.scene, settings=pipeline.BakeSettings.from_scene(
        bpy.context.scene, show_in_viewport=False), progress=progress)
    assert ("solve", "light on the patches") in seen and report.cancelled
    assert not any(stage == "shade" for stage, _ in seen)
    np.testing.assert_array_equal(raw_bits(floor, "Radiosity")[2], before[2])


def test_eta_and_progress_fraction():
    from radiosity_addon.blender.operators import eta_seconds, progress_fraction

    # residual 0.1 after 1 s, exponential decay: 0.01 after 2 s -> 1 s left
    assert eta_seconds(0.1, 0.01, 1.0) == pytest.approx(1.0)
    assert eta_seconds(0.1, 0.01, 1.0, max_seconds=1.5) == pytest.approx(0.5)
    assert eta_seconds(1.0, 0.01, 1.0) is None
    assert progress_fraction(1.0, 0.01) == 0.0
    assert progress_fraction(0.1, 0.01) == pytest.approx(0.5)
    assert progress_fraction(0.005, 0.01) == 1.0


# ---------------------------------------------------------------- bad input
def test_error_no_mesh_objects(bpy_clean):
    bpy = bpy_clean
    with pytest.raises(RuntimeError, match="no mesh objects"):
        bpy.ops.radiosity.bake()


def test_error_nothing_emits(bpy_clean, cornell):
    bpy = bpy_clean
    bpy.data.materials["Light"].node_tree.nodes["Emission"].inputs["Strength"].default_value = 0.0
    with pytest.raises(RuntimeError, match="nothing emits: add an emissive material, a light or a world color"):
        bpy.ops.radiosity.bake()
    assert all("Radiosity" not in ob.data.color_attributes for ob in cornell.values())


def test_error_all_faces_degenerate(bpy_clean):
    bpy = bpy_clean
    me = bpy.data.meshes.new("Flat")
    me.from_pydata([(0, 0, 0), (1, 0, 0), (2, 0, 0), (3, 0, 0)], [], [(0, 1, 2, 3)])
    ob = bpy.data.objects.new("Flat", me)
    ob.data.materials.append(emission(bpy, "E", (1, 1, 1), 1.0))
    bpy.context.scene.collection.objects.link(ob)
    with pytest.raises(RuntimeError, match="degenerate"):
        bpy.ops.radiosity.bake()
    assert "Radiosity" not in me.color_attributes


def test_error_memory_estimate(bpy_clean, cornell):
    bpy = bpy_clean
    bpy.context.scene.radiosity.max_memory_gb = 1e-4
    with pytest.raises(RuntimeError, match=r"scene too large: 434 patches need about \d"):
        bpy.ops.radiosity.bake()
    assert all("Radiosity" not in ob.data.color_attributes for ob in cornell.values())


def test_error_matrix_solver_too_large(bpy_clean, cornell):
    bpy = bpy_clean
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=121, y_subdivisions=121, location=(0, 0, 0.5))
    bpy.context.scene.radiosity.method = "JACOBI"
    with pytest.raises(RuntimeError, match="too large for the jacobi solver: 29716 patches need about"):
        bpy.ops.radiosity.bake()


def test_error_attribute_name_taken_by_other_type(bpy_clean, cornell):
    bpy = bpy_clean
    floor = cornell["Floor"].data
    floor.attributes.new("Radiosity", "FLOAT", "POINT")
    with pytest.raises(RuntimeError, match="non-color attribute named 'Radiosity'"):
        bpy.ops.radiosity.bake()
    assert floor.attributes["Radiosity"].data_type == "FLOAT"
    assert "Radiosity" not in cornell["Left"].data.color_attributes


def test_topology_modifier_refused_or_applied(bpy_clean, cornell):
    from radiosity_addon.blender.pipeline import bake

    bpy = bpy_clean
    floor = cornell["Floor"]
    floor.modifiers.new("Subdiv", "SUBSURF").levels = 1
    report = bake()
    assert any("Floor" in w and "corner count" in w for w in report.warnings)
    assert "Radiosity" not in floor.data.color_attributes
    assert "Radiosity" in cornell["Left"].data.color_attributes
    report = bake(settings=settings(bpy, apply_modifiers=True))
    assert not floor.modifiers
    assert len(floor.data.loops) == 4 * 144
    assert len(floor.data.color_attributes["Radiosity"].data) == 4 * 144
    assert any("applied" in w and "Floor" in w for w in report.warnings)


def test_edit_mode_edits_are_flushed(bpy_clean, cornell):
    bpy = bpy_clean
    floor = cornell["Floor"]
    bpy.context.view_layer.objects.active = floor
    floor.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.mesh.subdivide()                      # only in the edit mesh so far
    assert len(floor.data.loops) == 144
    bpy.ops.radiosity.bake()
    assert floor.mode == "OBJECT"
    assert len(floor.data.loops) == 4 * 144
    assert len(floor.data.color_attributes["Radiosity"].data) == 4 * 144


def test_linked_object_skipped_with_warning(bpy_clean, tmp_path):
    from radiosity_addon.blender.pipeline import bake

    bpy = bpy_clean
    grid_mesh(bpy, "LinkedWall", (-1, -1, 0), (2, 0, 0), (0, 2, 0), 2, None)
    lib = str(tmp_path / "lib.blend")
    bpy.ops.wm.save_as_mainfile(filepath=lib)
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    with bpy.data.libraries.load(lib, link=True) as (src, dst):
        dst.objects = ["LinkedWall"]
    linked = dst.objects[0]
    bpy.context.scene.collection.objects.link(linked)
    obs = cornell_box(bpy, n=2)
    bpy.context.scene.radiosity.rays_per_patch = 32
    report = bake()
    assert any("LinkedWall" in w and "library" in w for w in report.warnings)
    assert "Radiosity" not in linked.data.color_attributes
    assert "Radiosity" in obs["Floor"].data.color_attributes
    entry = next(o for o in report.objects if o["name"] == "LinkedWall")
    assert not entry["written"] and entry["triangles"] == 8


def test_occluder_casts_shadow_and_is_not_written(bpy_clean, cornell):
    from radiosity_addon.blender.pipeline import bake

    bpy = bpy_clean
    floor = cornell["Floor"].data
    bake(settings=settings(bpy, seed=1))
    lit = color_array(floor, "Radiosity").copy()
    blocker = grid_mesh(bpy, "Blocker", (-0.5, -0.5, 1.0), (1, 0, 0), (0, 1, 0), 1, None)
    blocker.radiosity.mode = "OCCLUDER"
    bake(settings=settings(bpy, seed=1))
    shadowed = color_array(floor, "Radiosity")
    pos = corner_positions(floor)
    under = (np.abs(pos[:, 0]) < 0.35) & (np.abs(pos[:, 1]) < 0.35)
    assert shadowed[under, :3].mean() < 0.7 * lit[under, :3].mean()
    assert "Radiosity" not in blocker.data.color_attributes


def test_selected_only_writes_selected_objects(bpy_clean, cornell):
    bpy = bpy_clean
    for ob in cornell.values():
        ob.select_set(ob.name == "Floor")
    bpy.context.scene.radiosity.selected_only = True
    bpy.ops.radiosity.bake()
    assert "Radiosity" in cornell["Floor"].data.color_attributes
    assert "Radiosity" not in cornell["Left"].data.color_attributes


# ---------------------------------------------------------------- viewport, preview, clear
def test_show_in_viewport_and_preview_material_reversible(bpy_clean, cornell):
    from radiosity_addon.blender.viewport import view3d_spaces

    bpy = bpy_clean
    spaces = [s for _a, s in view3d_spaces()]
    assert spaces
    for s in spaces:
        s.shading.type = "MATERIAL"
        s.shading.color_type = "MATERIAL"
        s.shading.light = "STUDIO"
    bpy.ops.radiosity.bake()
    assert all(s.shading.type == "SOLID" and s.shading.color_type == "VERTEX" and s.shading.light == "FLAT"
               for s in spaces)
    ref = color_array(cornell["Floor"].data, "Radiosity").copy()
    white = bpy.data.materials["White"]
    nodes_before = sorted(n.name for n in white.node_tree.nodes)
    out_before = white.node_tree.get_output_node("ALL").name

    bpy.ops.radiosity.preview_material(action="ADD")
    assert white.node_tree.get_output_node("ALL").name.startswith("Radiosity Preview")
    assert len(white.node_tree.nodes) == len(nodes_before) + 3
    bpy.ops.radiosity.bake()        # the preview's emission is not read back as light
    np.testing.assert_array_equal(ref, color_array(cornell["Floor"].data, "Radiosity"))

    bpy.ops.radiosity.preview_material(action="REMOVE")
    assert sorted(n.name for n in white.node_tree.nodes) == nodes_before
    assert white.node_tree.get_output_node("ALL").name == out_before


def test_preview_material_on_object_without_material(bpy_clean):
    bpy = bpy_clean
    ob = grid_mesh(bpy, "Bare", (0, 0, 0), (1, 0, 0), (0, 1, 0), 1, None)
    bpy.ops.radiosity.preview_material(action="ADD")
    assert [m.name for m in ob.data.materials] == ["Radiosity Preview"]
    bpy.ops.radiosity.preview_material(action="REMOVE")
    assert len(ob.data.materials) == 0
    assert "Radiosity Preview" not in bpy.data.materials


def test_clear_removes_attribute(bpy_clean, cornell):
    bpy = bpy_clean
    bpy.ops.radiosity.bake()
    assert "Radiosity" in cornell["Floor"].data.color_attributes
    bpy.ops.radiosity.clear()
    assert all("Radiosity" not in ob.data.color_attributes for ob in cornell.values())


def test_quality_presets(bpy_clean):
    bpy = bpy_clean
    from radiosity_addon.blender.props import QUALITY_PRESETS

    st = bpy.context.scene.radiosity
    for name, (rays, tol) in QUALITY_PRESETS.items():
        st.quality = name
        assert (st.rays_per_patch, st.tolerance) == (rays, pytest.approx(tol))
    st.rays_per_patch = 100
    assert st.quality == "CUSTOM"
    assert st.tolerance == pytest.approx(QUALITY_PRESETS["HIGH"][1])


class _Event:
    def __init__(self, type, value="NOTHING"):
        self.type, self.value = type, value


class _FakeOp:
    """Stands in for the operator instance: modal() is called as the event loop would."""

    def __init__(self, runner, timer):
        self._runner, self._timer, self._shown = runner, timer, False
        self.reports = []

    def report(self, kind, msg):
        self.reports.append((set(kind), msg))

    def _end(self, context):
        from radiosity_addon.blender.operators import RADIOSITY_OT_bake
        return RADIOSITY_OT_bake._end(self, context)


def _drive_modal(bpy, runner, events):
    from radiosity_addon.blender import operators

    wm = bpy.context.window_manager
    timer = wm.event_timer_add(0.1, window=bpy.context.window)
    op = _FakeOp(runner, timer)
    operators._ACTIVE = runner
    assert not bpy.ops.radiosity.bake.poll()            # one bake at a time
    wm.progress_begin(0, 1000)
    runner.start()
    result = None
    for ev in events:
        result = operators.RADIOSITY_OT_bake.modal(op, bpy.context, ev)
    while result in ({"RUNNING_MODAL"}, {"PASS_THROUGH"}):
        runner.done.wait(0.05)
        result = operators.RADIOSITY_OT_bake.modal(op, bpy.context, _Event("TIMER"))
    assert operators._ACTIVE is None
    return result, op


def test_modal_operator_finishes_and_reports(bpy_clean, cornell):
    from radiosity_addon.blender import operators, pipeline

    bpy = bpy_clean
    job = pipeline.BakeJob(bpy.context.scene, bpy.context.view_layer).prepare()
    result, op = _drive_modal(bpy, operators._Runner(job), [_Event("MOUSEMOVE")])
    assert result == {"FINISHED"}
    assert any("INFO" in k and "434 patches" in m for k, m in op.reports)
    assert "Radiosity" in cornell["Floor"].data.color_attributes


def test_modal_operator_escape_restores(bpy_clean, cornell):
    from radiosity_addon.blender import operators, pipeline

    bpy = bpy_clean
    floor = cornell["Floor"].data
    _prefill(floor, "FLOAT_COLOR", "CORNER", 9)
    before = raw_bits(floor, "Radiosity")
    bpy.context.scene.radiosity.tolerance = 0.0        # would run until the time limit
    bpy.context.scene.radiosity.max_seconds = 30.0
    job = pipeline.BakeJob(bpy.context.scene, bpy.context.view_layer).prepare()
    runner = operators._Runner(job)
    result, op = _drive_modal(bpy, runner, [_Event("TIMER"), _Event("ESC", "PRESS")])
    assert result == {"CANCELLED"}
    assert runner.solution.stats["seconds"] < 10
    np.testing.assert_array_equal(raw_bits(floor, "Radiosity")[2], before[2])
    assert any("cancelled" in m for _k, m in op.reports)


@pytest.mark.parametrize("method", ["JACOBI", "GAUSS_SEIDEL", "SOR"])
def test_matrix_solvers_agree_with_progressive(bpy_clean, method):
    from radiosity_addon.blender.pipeline import bake

    bpy = bpy_clean
    obs = cornell_box(bpy, n=2)
    floor = obs["Floor"].data
    bake(settings=settings(bpy, rays_per_patch=512, tolerance=0.001))
    ref = color_array(floor, "Radiosity")[:, :3].mean()
    report = bake(settings=settings(bpy, method=method, rays_per_patch=512, tolerance=0.001))
    assert report.method == {"JACOBI": "jacobi", "GAUSS_SEIDEL": "gauss-seidel", "SOR": "sor"}[method]
    assert color_array(floor, "Radiosity")[:, :3].mean() == pytest.approx(ref, rel=0.1)
    assert any("Two-Sided Surfaces needs the Progressive solver" in w for w in report.warnings)


def test_faces_too_large_for_their_light_are_named(bpy_clean):
    """A lamp just above a one-quad floor: its corners cannot hold the light, and the bake
    says so (and which object); the same floor in 32 x 32 quads bakes without it."""
    from radiosity_addon.blender.pipeline import bake

    bpy = bpy_clean
    lamp = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "POINT"))
    lamp.data.energy = 100.0
    lamp.location = (0, 0, 0.3)
    bpy.context.scene.collection.objects.link(lamp)
    floor = grid_mesh(bpy, "Floor", (-2, -2, 0), (4, 0, 0), (0, 4, 0), 1, None)
    report = bake(settings=settings(bpy, show_in_viewport=False))
    coarse = [w for w in report.warnings if "large for the light on them" in w]
    assert len(coarse) == 1 and coarse[0].endswith(": Floor"), report.warnings
    bpy.data.objects.remove(floor)
    grid_mesh(bpy, "Floor", (-2, -2, 0), (4, 0, 0), (0, 4, 0), 32, None)
    report = bake(settings=settings(bpy, show_in_viewport=False))
    assert not [w for w in report.warnings if "large for the light on them" in w], report.warnings
