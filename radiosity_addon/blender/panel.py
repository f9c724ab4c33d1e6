"""Sidebar panel "Radiosity" in the 3D View (N panel)."""

import bpy

from . import operators as _operators


class VIEW3D_PT_radiosity(bpy.types.Panel):
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Radiosity"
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

        col = layout.column()
        col.use_property_split = True
        col.use_property_decorate = False
        col.prop(st, "quality")
        col.prop(st, "method")
        col.prop(st, "form_factors")
        col.prop(st, "rays_per_patch")
        col.prop(st, "tolerance")
        col.prop(st, "direct_samples")
        col.prop(st, "final_gather")
        sub = col.column()
        sub.active = st.final_gather
        sub.prop(st, "gather_samples")
        sub.prop(st, "gather_bounces")
        col.prop(st, "element_size")
        sub = col.column()
        sub.active = st.element_size == 0
        sub.prop(st, "auto_elements")
        col.prop(st, "two_sided_emission")
        col.prop(st, "two_sided")
        col.prop(st, "max_seconds")
        col.prop(st, "seed")
        col.prop(st, "selected_only")

        if st.last_status:
            box = layout.box()
            box.label(text=st.last_status if len(st.last_status) < 60 else "Last bake", icon="INFO")
            grid = box.grid_flow(columns=2, even_columns=True, align=True)
            grid.label(text="Patches")
            grid.label(text=f"{st.last_patches}")
            grid.label(text="Rays")
            grid.label(text=f"{st.last_rays / 1e6:.2f} M")
            grid.label(text="Shots")
            grid.label(text=f"{st.last_shots}")
            grid.label(text="Time")
            grid.label(text=f"{st.last_seconds:.1f} s")
            grid.label(text="Energy left")
            grid.label(text=f"{100 * st.last_residual:.2f} %")


class VIEW3D_PT_radiosity_output(bpy.types.Panel):
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Radiosity"
    bl_label = "Output"
    bl_parent_id = "VIEW3D_PT_radiosity"

    def draw(self, context):
        layout = self.layout
        st = context.scene.radiosity
        col = layout.column()
        col.use_property_split = True
        col.use_property_decorate = False
        col.prop(st, "attribute_name")
        col.prop(st, "content")
        col.prop(st, "domain")
        col.prop(st, "data_type")
        col.prop(st, "exposure")
        col.prop(st, "smoothing_angle")
        col.prop(st, "apply_modifiers")
        col.prop(st, "max_memory_gb")
        col.prop(st, "threads")
        col.prop(st, "show_in_viewport")
        row = layout.row(align=True)
        row.operator("radiosity.show_in_viewport", icon="SHADING_SOLID")
        op = row.operator("radiosity.preview_material", text="Add Preview", icon="MATERIAL")
        op.action = "ADD"
        op = row.operator("radiosity.preview_material", text="", icon="X")
        op.action = "REMOVE"
        layout.operator("radiosity.export_gltf", icon="EXPORT")


class VIEW3D_PT_radiosity_refine(bpy.types.Panel):
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Radiosity"
    bl_label = "Refine Mesh"
    bl_parent_id = "VIEW3D_PT_radiosity"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        st = context.scene.radiosity
        col = layout.column()
        col.use_property_split = True
        col.use_property_decorate = False
        col.prop(st, "refine")
        sub = col.column()
        sub.active = st.refine != "OFF"
        sub.prop(st, "refine_method")
        adaptive = sub.column()
        adaptive.active = st.refine_method == "ADAPTIVE"
        adaptive.prop(st, "refine_threshold")
        adaptive.prop(st, "refine_passes")
        sub.prop(st, "refine_min_edge")
        sub.prop(st, "refine_max_edge")
        sub.prop(st, "refine_max_vertices")
        if st.last_refine_status:
            box = layout.box()
            grid = box.grid_flow(columns=2, even_columns=True, align=True)
            grid.label(text="Vertices before")
            grid.label(text=f"{st.last_vertices_before}")
            grid.label(text="Vertices after")
            grid.label(text=f"{st.last_vertices_after} (+{st.last_vertices_after - st.last_vertices_before})")
            box.label(text=st.last_refine_status.split("(")[-1].rstrip(")"), icon="INFO")


class VIEW3D_PT_radiosity_object(bpy.types.Panel):
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Radiosity"
    bl_label = "Object"
    bl_parent_id = "VIEW3D_PT_radiosity"

    @classmethod
    def poll(cls, context):
        return context.object is not None

    def draw(self, context):
        layout = self.layout
        st = context.object.radiosity
        layout.label(text=context.object.name, icon="OBJECT_DATA")
        col = layout.column()
        col.use_property_split = True
        col.use_property_decorate = False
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
        c.prop(st, "emission")
        c.prop(st, "emission_strength")


classes = (VIEW3D_PT_radiosity, VIEW3D_PT_radiosity_output, VIEW3D_PT_radiosity_refine,
           VIEW3D_PT_radiosity_object)
