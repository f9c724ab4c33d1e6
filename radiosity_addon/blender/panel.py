"""Sidebar panel "Radiosity" in the 3D View (N panel)."""

import bpy

from . import operators as _operators


class _Sidebar:
    """Where the Radiosity panels live: the 3D View's sidebar, tab "Radiosity"."""
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Radiosity"


def _settings_column(layout):
    """A column of properties, labels beside the fields."""
    col = layout.column()
    col.use_property_split = True
    col.use_property_decorate = False
    return col


def _props(layout, st, names):
    for name in names:
        layout.prop(st, name)


def _stats(box, rows):
    """A two-column grid of (label, value) rows."""
    grid = box.grid_flow(columns=2, even_columns=True, align=True)
    for label, value in rows:
        grid.label(text=label)
        grid.label(text=value)


class VIEW3D_PT_radiosity(_Sidebar, bpy.types.Panel):
    bl_label = "Radiosity"

    def draw(self, context):
        layout = self.layout
        st = context.scene.radiosity
        row = layout.row(align=True)
        row.scale_y = 1.4
        if _operators.is_baking():
            row.operator("radiosity.cancel", icon="CANCEL")
        else:
            row.operator("radiosity.bake", icon="RENDER_STILL")
            row.operator("radiosity.clear", text="", icon="TRASH")

        col = _settings_column(layout)
        _props(col, st, ("quality", "method", "form_factors", "rays_per_patch", "tolerance",
                         "direct_samples", "final_gather"))
        sub = col.column()
        sub.active = st.final_gather
        _props(sub, st, ("gather_samples", "gather_bounces"))
        _props(col, st, ("element_size",))
        sub = col.column()
        sub.active = st.element_size == 0
        _props(sub, st, ("auto_elements",))
        _props(col, st, ("two_sided_emission", "two_sided", "max_seconds", "seed",
                         "selected_only"))

        if st.last_status:
            box = layout.box()
            box.label(text=st.last_status if len(st.last_status) < 60 else "Last bake", icon="INFO")
            _stats(box, [("Patches", f"{st.last_patches}"),
                         ("Rays", f"{st.last_rays / 1e6:.2f} M"),
                         ("Shots", f"{st.last_shots}"),
                         ("Time", f"{st.last_seconds:.1f} s"),
                         ("Energy left", f"{100 * st.last_residual:.2f} %")])


class VIEW3D_PT_radiosity_output(_Sidebar, bpy.types.Panel):
    bl_label = "Output"
    bl_parent_id = "VIEW3D_PT_radiosity"

    def draw(self, context):
        layout = self.layout
        st = context.scene.radiosity
        _props(_settings_column(layout), st, (
            "attribute_name", "content", "domain", "data_type", "exposure", "smoothing_angle",
            "apply_modifiers", "max_memory_gb", "threads", "show_in_viewport"))
        row = layout.row(align=True)
        row.operator("radiosity.show_in_viewport", icon="SHADING_SOLID")
        op = row.operator("radiosity.preview_material", text="Add Preview", icon="MATERIAL")
        op.action = "ADD"
        op = row.operator("radiosity.preview_material", text="", icon="X")
        op.action = "REMOVE"
        layout.operator("radiosity.export_gltf", icon="EXPORT")


class VIEW3D_PT_radiosity_refine(_Sidebar, bpy.types.Panel):
    bl_label = "Refine Mesh"
    bl_parent_id = "VIEW3D_PT_radiosity"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        st = context.scene.radiosity
        col = _settings_column(layout)
        col.prop(st, "refine")
        sub = col.column()
        sub.active = st.refine != "OFF"
        sub.prop(st, "refine_method")
        adaptive = sub.column()
        adaptive.active = st.refine_method == "ADAPTIVE"
        _props(adaptive, st, ("refine_threshold", "refine_passes"))
        _props(sub, st, ("refine_min_edge", "refine_max_edge", "refine_max_vertices"))
        if st.last_refine_status:
            box = layout.box()
            added = st.last_vertices_after - st.last_vertices_before
            _stats(box, [("Vertices before", f"{st.last_vertices_before}"),
                         ("Vertices after", f"{st.last_vertices_after} (+{added})")])
            box.label(text=st.last_refine_status.split("(")[-1].rstrip(")"), icon="INFO")


class VIEW3D_PT_radiosity_object(_Sidebar, bpy.types.Panel):
    bl_label = "Object"
    bl_parent_id = "VIEW3D_PT_radiosity"

    @classmethod
    def poll(cls, context):
        return context.object is not None

    def draw(self, context):
        layout = self.layout
        st = context.object.radiosity
        layout.label(text=context.object.name, icon="OBJECT_DATA")
        col = _settings_column(layout)
        col.prop(st, "mode")
        sub = col.column()
        sub.active = st.mode == "INCLUDE"
        sub.prop(st, "override_reflectance")
        r = sub.row()
        r.active = st.override_reflectance
        r.prop(st, "reflectance")
        sub.prop(st, "override_emission")
        c = sub.column()
        c.active = st.override_emission
        _props(c, st, ("emission", "emission_strength"))


classes = (VIEW3D_PT_radiosity, VIEW3D_PT_radiosity_output, VIEW3D_PT_radiosity_refine,
           VIEW3D_PT_radiosity_object)
