"""Settings: ``Scene.radiosity`` (bake settings, last statistics) and ``Object.radiosity``.

The bake settings' properties are made from the schema, :data:`..settings.SETTINGS`
(name, type, default, range, label, description); a quality preset (Draft, Medium, High:
:data:`QUALITY_PRESETS`) sets the ray budget and the threshold, and editing either by
hand switches the preset to Custom.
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

from .. import settings as _schema

#: preset -> (rays_per_patch, tolerance), from the schema.
QUALITY_PRESETS = _schema.QUALITY_PRESETS

_applying_preset = False


def _preset_update(setting):
    """The update of an enum whose items are presets: set the values the preset names."""
    def update(self, _context):
        global _applying_preset
        values = setting.presets.get(getattr(self, setting.name))
        if values is None:
            return
        _applying_preset = True
        try:
            for name, value in values.items():
                setattr(self, name, value)
        finally:
            _applying_preset = False
    return update


def _custom_update(setting):
    """The update of a setting a preset sets: editing it by hand selects the enum's item
    that is no preset (Custom)."""
    custom = next(item for item in setting.items if item[0] not in setting.presets)
    fields = tuple(next(iter(setting.presets.values())))

    def update(self, _context):
        if _applying_preset:
            return
        values = setting.presets.get(getattr(self, setting.name))
        if values is None or tuple(values.values()) != tuple(getattr(self, f) for f in fields):
            # Direct ID-property write: does not re-run the preset's update.
            self[setting.name] = custom[3] if len(custom) > 3 else setting.items.index(custom)
    return update


def setting_annotations(settings=_schema.SETTINGS):
    """{name: bpy property} for every setting of the schema, preset updates included."""
    updates = {}
    for s in settings:
        if s.presets is not None:
            updates[s.name] = _preset_update(s)
            for name in next(iter(s.presets.values())):
                updates[name] = _custom_update(s)
    out = {}
    for name, (func, kw) in _schema.bpy_properties(settings).items():
        if name in updates:
            kw = dict(kw, update=updates[name])
        out[name] = getattr(bpy.props, func)(**kw)
    return out


#: Statistics of the last bake (read-only in the UI).
_STATISTICS = {
    "last_status": StringProperty(name="Last Bake", default=""),
    "last_patches": IntProperty(name="Patches", default=0),
    "last_rays": FloatProperty(name="Rays", default=0.0),
    "last_shots": IntProperty(name="Shots", default=0),
    "last_seconds": FloatProperty(name="Seconds", default=0.0),
    "last_residual": FloatProperty(name="Residual", default=0.0),
    "last_vertices_before": IntProperty(name="Vertices Before", default=0),
    "last_vertices_after": IntProperty(name="Vertices After", default=0),
    "last_refine_status": StringProperty(name="Last Refinement", default=""),
}


def scene_settings_class(settings=_schema.SETTINGS, name="RadiositySceneSettings"):
    """The PropertyGroup of ``Scene.radiosity``: the schema's settings, then the statistics."""
    return type(name, (bpy.types.PropertyGroup,), {
        "__annotations__": {**setting_annotations(settings), **_STATISTICS},
        "__doc__": "Bake settings (settings.SETTINGS) and the last bake's statistics.",
        "__module__": __name__,
    })


RadiositySceneSettings = scene_settings_class()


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
