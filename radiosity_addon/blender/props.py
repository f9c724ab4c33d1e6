"""Settings: ``Scene.radiosity`` (bake settings, last statistics) and ``Object.radiosity``.

Quality presets (``Scene.radiosity.quality``) set the ray budget and thresholds:

========  ==============  =========  ======================================
preset    rays per patch  tolerance  meaning
========  ==============  =========  ======================================
Draft           64          0.05     5 % of the energy left unshot; seconds
Medium         256          0.01     1 % left; the default
High          1024          0.002    0.2 % left; smooth, for final bakes
========  ==============  =========  ======================================

Editing rays or tolerance by hand switches the preset to Custom.
"""

import bpy
from bpy.props import (
    BoolProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

#: preset -> (rays_per_patch, tolerance). Documented in the module docstring.
QUALITY_PRESETS = {
    "DRAFT": (64, 0.05),
    "MEDIUM": (256, 0.01),
    "HIGH": (1024, 0.002),
}

_applying_preset = False


def _quality_update(self, _context):
    global _applying_preset
    preset = QUALITY_PRESETS.get(self.quality)
    if preset is None:
        return
    _applying_preset = True
    try:
        self.rays_per_patch, self.tolerance = preset
    finally:
        _applying_preset = False


def _custom_update(self, _context):
    if _applying_preset:
        return
    if QUALITY_PRESETS.get(self.quality) != (self.rays_per_patch, self.tolerance):
        # Direct ID-property write: does not re-run _quality_update.
        self["quality"] = 3  # index of CUSTOM in the enum items below


class RadiositySceneSettings(bpy.types.PropertyGroup):
    quality: EnumProperty(
        name="Quality",
        description="Preset for the ray budget and the stopping threshold",
        items=[
            ("DRAFT", "Draft", "64 rays per patch, stop at 5% unshot energy", 0),
            ("MEDIUM", "Medium", "256 rays per patch, stop at 1% unshot energy", 1),
            ("HIGH", "High", "1024 rays per patch, stop at 0.2% unshot energy", 2),
            ("CUSTOM", "Custom", "Rays and tolerance set by hand", 3),
        ],
        default="MEDIUM",
        update=_quality_update,
    )
    method: EnumProperty(
        name="Solver",
        description="How the radiosity system is solved",
        items=[
            ("PROGRESSIVE", "Progressive", "Progressive refinement (shooting); scales to large scenes"),
            ("JACOBI", "Jacobi", "Jacobi iteration on the full form-factor matrix (small scenes)"),
            ("GAUSS_SEIDEL", "Gauss-Seidel", "Gauss-Seidel iteration on the full form-factor matrix (small scenes)"),
            ("SOR", "SOR", "Successive over-relaxation on the full form-factor matrix (small scenes)"),
        ],
        default="PROGRESSIVE",
    )
    form_factors: EnumProperty(
        name="Form Factors",
        description="How form factors are estimated",
        items=[
            ("MONTECARLO", "Monte Carlo", "Cosine-weighted random rays (Nusselt analogy)"),
            ("HEMICUBE", "Hemicube", "One ray per hemicube cell, weighted by its delta form factor"),
        ],
        default="MONTECARLO",
    )
    rays_per_patch: IntProperty(
        name="Rays per Patch", description="Rays cast per shooting patch and shot",
        default=256, min=1, soft_max=8192, update=_custom_update,
    )
    tolerance: FloatProperty(
        name="Tolerance", description="Stop when this fraction of the emitted energy is left unshot",
        default=0.01, min=0.0, max=1.0, precision=4, update=_custom_update,
    )
    max_seconds: FloatProperty(
        name="Time Limit", description="Stop the solve after this many seconds (0: no limit)",
        default=0.0, min=0.0, subtype="TIME_ABSOLUTE", unit="TIME_ABSOLUTE",
    )
    direct_samples: IntProperty(
        name="Direct Samples",
        description="Shadow-ray samples per light source at every corner for the direct light "
        "(more: smoother soft shadows)",
        default=64, min=1, soft_max=1024,
    )
    final_gather: BoolProperty(
        name="Final Gather",
        description="Gather the indirect light at every corner with rays (accurate at room "
        "corners and edges); off: interpolate it from the patches (faster)",
        default=True,
    )
    gather_samples: IntProperty(
        name="Gather Samples",
        description="Cosine-weighted rays per corner for the final gather and for light from "
        "large emitting surfaces next to the corner",
        default=256, min=1, soft_max=4096,
    )
    gather_bounces: IntProperty(
        name="Gather Passes",
        description="Final-gather passes; each reads the corner colors of the previous one "
        "(2 removes most of the error at room corners and edges)",
        default=2, min=1, soft_max=4,
    )
    element_size: FloatProperty(
        name="Element Size",
        description="Split patches into receiving elements of about this size for the solve "
        "(better indirect light on coarse meshes; the mesh is not changed). 0: off",
        default=0.0, min=0.0, subtype="DISTANCE", unit="LENGTH",
    )
    two_sided_emission: BoolProperty(
        name="Two-Sided Emission",
        description="Glowing faces also emit from their back, as in Cycles (a panel facing the "
        "floor lights the ceiling above it too); off: only toward their normal",
        default=True,
    )
    two_sided: BoolProperty(
        name="Two-Sided Surfaces",
        description="Faces reflect light on both sides, as in Cycles (a plane whose normal "
        "points away still bounces light into the room); the color written is the side the "
        "normal points to, as Cycles bakes it. Off: light reaching a back face is absorbed",
        default=True,
    )
    seed: IntProperty(name="Seed", description="Random seed: the same seed gives the same colors",
                      default=0, min=0)
    attribute_name: StringProperty(name="Attribute", description="Name of the color attribute to write",
                                   default="Radiosity")
    content: EnumProperty(
        name="Content",
        description="What the baked attribute holds",
        items=[
            ("FULL", "Full", "The color a diffuse surface shows: its albedo (textures included) "
             "times the light, plus its emission"),
            ("LIGHT", "Light Only", "The light arriving, as a white surface shows it (Cycles' "
             "Diffuse bake with Color off): to be multiplied by the textures, which keep their detail"),
        ],
        default="FULL",
    )
    domain: EnumProperty(
        name="Domain",
        items=[
            ("CORNER", "Face Corner", "One color per face corner: keeps creases and room corners sharp"),
            ("POINT", "Vertex", "One color per vertex (the mean of its face corners, as Cycles bakes it)"),
        ],
        default="CORNER",
    )
    data_type: EnumProperty(
        name="Type",
        items=[
            ("FLOAT_COLOR", "Float", "Linear float color, unclipped (HDR)"),
            ("BYTE_COLOR", "Byte (sRGB)", "8-bit sRGB for game export; values above 1 are clipped"),
        ],
        default="FLOAT_COLOR",
    )
    exposure: FloatProperty(name="Exposure", description="Scale written colors by 2^exposure",
                            default=0.0, min=-30.0, max=30.0, soft_min=-10.0, soft_max=10.0)
    smoothing_angle: FloatProperty(
        name="Smoothing Angle",
        description="Corners of faces whose normals differ by more than this keep separate colors",
        default=0.5235987755982988, min=0.0, max=3.141592653589793, subtype="ANGLE",
    )
    selected_only: BoolProperty(
        name="Selected Only",
        description="Only selected objects receive baked colors; the rest of the scene still casts "
        "and reflects light",
        default=False,
    )
    show_in_viewport: BoolProperty(
        name="Show in Viewport",
        description="After a bake, switch 3D views to Solid shading showing the attribute, flat lit",
        default=True,
    )
    apply_modifiers: BoolProperty(
        name="Apply Topology Modifiers",
        description="Apply the modifiers of objects whose modifiers change the face-corner count, "
        "so they can be baked (otherwise such objects are skipped with a warning)",
        default=False,
    )
    max_memory_gb: FloatProperty(
        name="Memory Limit", description="Refuse bakes whose estimated memory exceeds this (0: available memory)",
        default=0.0, min=0.0, unit="NONE",
    )
    threads: IntProperty(
        name="Threads", description="Ray-tracing threads (0: all cores). The colors are the same for "
        "any number of threads", default=0, min=0, max=1024,
    )

    # Mesh refinement (refine.py).
    refine: EnumProperty(
        name="Refine Mesh",
        description="Add vertices where the baked light changes, so vertex colors can hold it",
        items=[
            ("OFF", "Off", "Bake the meshes as they are"),
            ("COPY", "Refined Copy", "Bake refined copies beside the originals, which are hidden and "
             "left untouched (baking again replaces the copies)"),
            ("IN_PLACE", "In Place", "Refine the objects' own meshes (undo restores them)"),
        ],
        default="OFF",
    )
    refine_method: EnumProperty(
        name="Method",
        items=[
            ("ADAPTIVE", "Adaptive", "Split the edges across which the baked light changes, bake "
             "again, and repeat"),
            ("UNIFORM", "Uniform", "Split every edge longer than the maximum edge length, then bake"),
        ],
        default="ADAPTIVE",
    )
    refine_threshold: FloatProperty(
        name="Threshold",
        description="Split edges along which the displayed color (after exposure and the sRGB "
        "curve, 0-1) changes by more than this; 0.05 is a visible step",
        default=0.05, min=0.0, soft_max=0.5, precision=3,
    )
    refine_min_edge: FloatProperty(
        name="Minimum Edge", description="Never split an edge into halves shorter than this",
        default=0.05, min=1e-6, soft_max=1.0, subtype="DISTANCE", unit="LENGTH", precision=4,
    )
    refine_max_vertices: IntProperty(
        name="Max Added Vertices",
        description="Vertex budget: at most this many vertices are added over all refined meshes "
        "(0: no limit)",
        default=10000, min=0, soft_max=1000000,
    )
    refine_max_edge: FloatProperty(
        name="Maximum Edge",
        description="Uniform: split edges until none is longer than this (with Adaptive: a uniform "
        "pre-subdivision; 0: none)",
        default=0.0, min=0.0, soft_max=10.0, subtype="DISTANCE", unit="LENGTH", precision=4,
    )
    refine_passes: IntProperty(
        name="Passes", description="Adaptive: split-and-bake passes at most",
        default=5, min=1, soft_max=20,
    )

    # Statistics of the last bake (read-only in the UI).
    last_status: StringProperty(name="Last Bake", default="")
    last_patches: IntProperty(name="Patches", default=0)
    last_rays: FloatProperty(name="Rays", default=0.0)
    last_shots: IntProperty(name="Shots", default=0)
    last_seconds: FloatProperty(name="Seconds", default=0.0)
    last_residual: FloatProperty(name="Residual", default=0.0)
    last_vertices_before: IntProperty(name="Vertices Before", default=0)
    last_vertices_after: IntProperty(name="Vertices After", default=0)
    last_refine_status: StringProperty(name="Last Refinement", default="")


class RadiosityObjectSettings(bpy.types.PropertyGroup):
    mode: EnumProperty(
        name="Radiosity",
        items=[
            ("INCLUDE", "Include", "Takes part in the solve and receives baked colors"),
            ("OCCLUDER", "Occluder Only", "Casts shadows, receives nothing: absorbs light, colors are not written"),
            ("EXCLUDE", "Exclude", "Ignored by the bake"),
        ],
        default="INCLUDE",
    )
    override_reflectance: BoolProperty(name="Override Reflectance", default=False)
    reflectance: FloatVectorProperty(name="Reflectance", subtype="COLOR", size=3,
                                     default=(0.8, 0.8, 0.8), min=0.0, max=1.0)
    override_emission: BoolProperty(name="Override Emission", default=False)
    emission: FloatVectorProperty(name="Emission Color", subtype="COLOR", size=3,
                                  default=(1.0, 1.0, 1.0), min=0.0, max=1.0)
    emission_strength: FloatProperty(name="Emission Strength", default=1.0, min=0.0, soft_max=100.0)


classes = (RadiositySceneSettings, RadiosityObjectSettings)


def register_properties():
    bpy.types.Scene.radiosity = PointerProperty(type=RadiositySceneSettings)
    bpy.types.Object.radiosity = PointerProperty(type=RadiosityObjectSettings)


def unregister_properties():
    del bpy.types.Object.radiosity
    del bpy.types.Scene.radiosity
