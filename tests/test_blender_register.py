"""register / unregister (bpy wheel)."""

import pytest

pytest.importorskip("bpy")
pytestmark = pytest.mark.blender


def _present(bpy):
    return {
        "scene_prop": hasattr(bpy.types.Scene, "radiosity"),
        "object_prop": hasattr(bpy.types.Object, "radiosity"),
        "panel": hasattr(bpy.types, "VIEW3D_PT_radiosity"),
        "bake_op": hasattr(bpy.types, "RADIOSITY_OT_bake"),
        "clear_op": hasattr(bpy.types, "RADIOSITY_OT_clear"),
    }


def test_register_unregister_twice(bpy_module):
    import radiosity_addon

    bpy = bpy_module
    assert all(_present(bpy).values())
    for _ in range(2):
        radiosity_addon.unregister()
        assert not any(_present(bpy).values()), _present(bpy)
        radiosity_addon.unregister()          # a second unregister is harmless
        radiosity_addon.register()
        assert all(_present(bpy).values())
        radiosity_addon.register()            # and so is a second register
    assert bpy.ops.radiosity.bake.poll()
    panel = bpy.types.VIEW3D_PT_radiosity
    assert (panel.bl_space_type, panel.bl_region_type, panel.bl_category) == ("VIEW_3D", "UI", "Radiosity")


def test_settings_saved_with_blend(bpy_clean, tmp_path):
    bpy = bpy_clean
    st = bpy.context.scene.radiosity
    st.quality = "HIGH"
    st.attribute_name = "Baked"
    st.domain = "POINT"
    path = str(tmp_path / "s.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    assert bpy.context.scene.radiosity.attribute_name == "Radiosity"
    bpy.ops.wm.open_mainfile(filepath=path)
    st = bpy.context.scene.radiosity
    assert (st.quality, st.rays_per_patch, st.attribute_name, st.domain) == ("HIGH", 1024, "Baked", "POINT")


def test_package_and_core_import_without_bpy():
    """`radiosity_addon` and its core import in a Python where bpy can not be imported."""
    import os
    import subprocess
    import sys

    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    code = ("import sys; sys.modules['bpy'] = None\n"
            "import radiosity_addon, radiosity_addon.core\n"
            "assert callable(radiosity_addon.register)\n"
            "try:\n    radiosity_addon.register()\nexcept ImportError:\n    print('lazy')\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=repo, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "lazy"


class _Layout:
    """Records what a panel draws; checks each property and operator exists."""

    def __init__(self, bpy, log):
        self.bpy, self.log = bpy, log

    def __getattr__(self, name):          # row(), column(), box(), grid_flow(), ...
        if name in ("row", "column", "box", "grid_flow", "split"):
            return lambda *a, **k: self
        raise AttributeError(name)

    def __setattr__(self, name, value):    # use_property_split, active, scale_y ...
        object.__setattr__(self, name, value)

    def prop(self, data, name, **kw):
        assert name in data.bl_rna.properties, name
        self.log.append(("prop", name))

    def label(self, **kw):
        self.log.append(("label", kw.get("text")))

    def operator(self, idname, **kw):
        mod, op = idname.split(".")
        assert op in dir(getattr(self.bpy.ops, mod)), idname

        class _Props:
            pass
        self.log.append(("operator", idname))
        return _Props()


def test_panels_draw_their_settings(bpy_clean):
    from types import SimpleNamespace

    from radiosity_addon.blender import panel

    bpy = bpy_clean
    ob = bpy.data.objects.new("O", bpy.data.meshes.new("O"))
    bpy.context.scene.collection.objects.link(ob)
    st = bpy.context.scene.radiosity
    st.last_status = "Radiosity: 1 object(s)"
    ctx = SimpleNamespace(scene=bpy.context.scene, object=ob)
    log = []
    for cls in panel.classes:
        fake = SimpleNamespace(layout=_Layout(bpy, log))
        cls.draw(fake, ctx)
    props = {n for k, n in log if k == "prop"}
    for name in ("quality", "method", "form_factors", "rays_per_patch", "tolerance", "max_seconds",
                 "attribute_name", "domain", "exposure", "selected_only", "mode", "override_reflectance"):
        assert name in props
    ops = {n for k, n in log if k == "operator"}
    assert {"radiosity.bake", "radiosity.clear", "radiosity.preview_material"} <= ops
    assert ("label", "Patches") in log


def test_blender_modules_import_without_cycles():
    """Imports point down only: no module of radiosity_addon/blender imports one that
    imports it back, at module level or inside a function (refine drives the pipeline's
    stages; the pipeline hands it a Refine Mesh bake through pipeline.REFINED_BAKE)."""
    import ast
    import os

    here = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                        "radiosity_addon", "blender")
    mods = {f[:-3] for f in os.listdir(here) if f.endswith(".py") and f != "__init__.py"}
    graph = {}
    for m in mods:
        tree = ast.parse(open(os.path.join(here, m + ".py")).read())
        deps = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                if node.module in mods:
                    deps.add(node.module)
                elif node.module is None:
                    deps.update(a.name for a in node.names if a.name in mods)
        graph[m] = deps - {m}
    seen, stack = set(), []

    def visit(m):
        assert m not in stack, "import cycle: " + " -> ".join(stack[stack.index(m):] + [m])
        if m in seen:
            return
        stack.append(m)
        for d in graph[m]:
            visit(d)
        stack.pop()
        seen.add(m)

    for m in sorted(graph):
        visit(m)
