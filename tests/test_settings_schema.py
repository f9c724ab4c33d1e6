"""The settings schema (radiosity_addon/settings.py) and what is made from it: the
``Scene.radiosity`` properties, ``BakeSettings``, the CLI's options and the presets."""

import dataclasses
import math
import os
import subprocess
import sys

import pytest

from radiosity_addon import settings as schema

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: A setting that exists only in a test: added to the schema and nowhere else.
EXTRA = (
    schema.Setting("extra_samples", "int", 7, "Extra Samples", "Samples of a setting added in a test",
                   min=1, max=99, error="extra samples must lie in [{min}, {max}], got {value}",
                   flag="--extra-samples", metavar="N", help="a test's setting"),
    schema.Setting("extra_mode", "enum", "SOFT", "Extra Mode",
                   items=(("SOFT", "Soft", "Soft"), ("HARD_EDGE", "Hard Edge", "Hard")),
                   flag="--extra-mode", group="refine"),
    schema.Setting("extra_flag", "bool", False, "Extra Flag", "A switch", flag="--extra-flag",
                   help="a switch"),
)


def _cli_value(s):
    """A value other than the default for every setting's option: (argv, expected)."""
    if s.kind == "bool":
        return [s.flag if not s.default else "--no-" + s.flag[2:]], not s.default
    if s.kind == "enum":
        word, item = next((w, i) for w, i in s.cli_choices.items() if i != s.default)
        return [s.flag, word], item
    if s.kind == "str":
        return [s.flag, "Other"], "Other"
    value = (s.min if s.min is not None and s.min != s.default else
             s.max if s.max is not None else s.default + 1)
    if s.from_cli is math.radians:
        return [s.flag, repr(math.degrees(value))], pytest.approx(value)
    return [s.flag, repr(value)], value


def test_schema_is_consistent():
    names = [s.name for s in schema.SETTINGS]
    assert len(names) == len(set(names))
    flags = [s.flag for s in schema.SETTINGS if s.flag]
    assert len(flags) == len(set(flags))
    values = schema.values_class()()
    values.validate()                                    # every default passes its checks
    for s in schema.SETTINGS:
        if s.kind == "enum":
            assert s.default in s.ids, s.name
            for item in s.cli_choices.values():        # a CLI word names an item, or settings
                assert item in s.ids or set(item) <= set(names), (s.name, item)
        assert s.flag or s.headless is not None or not s.bake, f"{s.name}: no CLI option, no headless value"
    # The default preset is the defaults of the values it sets; every preset passes validation.
    quality = schema.BY_NAME["quality"]
    for name, value in quality.presets[quality.default].items():
        assert schema.BY_NAME[name].default == value
    for preset in quality.presets.values():
        schema.values_class()(**preset).validate()
    assert schema.QUALITY_PRESETS == {k: (p["rays_per_patch"], p["tolerance"])
                                      for k, p in quality.presets.items()}
    assert schema.presets_text() == ("Quality presets: draft = 64 rays/patch, tolerance 0.05, 32 direct, "
                                     "128 gather samples; medium = 256, 0.01, 64, 256; high = 1024, 0.002, "
                                     "128, 512.")


@pytest.mark.parametrize("name, value, message", [
    ("rays_per_patch", 0, "rays per patch must be at least 1"),
    ("tolerance", math.nan, "tolerance must lie in [0, 1]"),
    ("exposure", 31.0, "exposure must lie in [-30, 30] (colors are scaled by 2^exposure), got 31.0"),
    ("threads", 1025, "threads must lie in [0, 1024] (0: all cores), got 1025"),
    ("method", "NEWTON", "unknown solver 'NEWTON' (one of PROGRESSIVE, JACOBI, GAUSS_SEIDEL, SOR)"),
    ("attribute_name", "", "the attribute name is empty"),
    ("refine_min_edge", 0.0, "minimum edge length must be > 0 (world units), got 0"),
    ("refine_threshold", math.inf, "refine threshold must be >= 0"),
])
def test_schema_validation_messages(name, value, message):
    with pytest.raises(schema.SettingsError) as exc:
        schema.validate(schema.values_class()(**{name: value}))
    assert message in str(exc.value)
    # The relation across refinement settings runs only when refining.
    schema.validate(schema.values_class()(refine="OFF", refine_method="UNIFORM"))
    with pytest.raises(schema.SettingsError, match="uniform refinement needs a maximum edge length"):
        schema.validate(schema.values_class()(refine="COPY", refine_method="UNIFORM"))


def test_cli_options_and_overrides_from_schema():
    """Every setting is an option (its flag, dest = its name, default None: the file's
    value) or a value the CLI always sets; each option's value reaches its field."""
    from radiosity_addon import cli

    p = cli.build_parser()
    by_dest = {a.dest: a for a in p._actions}
    assert cli.settings_overrides(p.parse_args(["x.blend"])) == {"show_in_viewport": False}
    for s in schema.SETTINGS:
        if not s.flag:
            continue
        action = by_dest[s.name]
        assert s.flag in action.option_strings and action.default is None, s.name
        argv, want = _cli_value(s)
        got = cli.settings_overrides(p.parse_args(["x.blend", *argv]))
        if s.presets is not None:                        # --quality sets the preset's values
            assert got == {"show_in_viewport": False, **s.presets[want]}
        else:
            assert got[s.name] == want, (s.name, argv, got)
    # The specific option wins over the one that sets several, in any order: --rays over
    # --quality, --refine-method over --refine uniform (as before the schema).
    got = cli.settings_overrides(p.parse_args(["x.blend", "--rays", "5", "--quality", "high",
                                               "--refine-method", "adaptive", "--refine", "uniform"]))
    assert (got["rays_per_patch"], got["tolerance"]) == (5, 0.002)
    assert (got["refine"], got["refine_method"]) == ("COPY", "ADAPTIVE")


def test_cli_parses_without_bpy():
    code = ("import sys; sys.modules['bpy'] = None\n"
            "from radiosity_addon import cli\n"
            "a = cli.build_parser().parse_args(['x.blend', '--quality', 'draft', '--smoothing-angle', '90'])\n"
            "o = cli.settings_overrides(a)\n"
            "assert o['rays_per_patch'] == 64 and abs(o['smoothing_angle'] - 1.5707963) < 1e-6, o\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr


def test_schema_properties_bakesettings_and_cli_agree(bpy_clean):
    """One setting, one name and one default everywhere: the schema, BakeSettings, the
    Scene.radiosity properties (with the schema's label, range and enum items) and the
    CLI's options."""
    from radiosity_addon import cli
    from radiosity_addon.blender import pipeline, props, writeback

    bpy = bpy_clean
    rna = bpy.context.scene.radiosity.bl_rna.properties
    fields = {f.name: f.default for f in dataclasses.fields(pipeline.BakeSettings)}
    assert list(fields) == [s.name for s in schema.SETTINGS if s.bake]
    options = {a.dest: a for a in cli.build_parser()._actions}
    for s in schema.SETTINGS:
        if s.bake:
            assert fields[s.name] == s.default, s.name
        p = rna[s.name]
        assert p.name == s.label and p.description == s.description, s.name
        if s.kind == "enum":
            assert [i.identifier for i in p.enum_items] == list(s.ids) and p.default == s.default
            assert [i.name for i in p.enum_items] == [i[1] for i in s.items]
        elif s.kind == "float":
            assert p.default == pytest.approx(s.default, rel=1e-6), s.name      # float32
            assert (s.min is None or p.hard_min == pytest.approx(s.min)) and \
                (s.max is None or p.hard_max == pytest.approx(s.max)), s.name
        else:
            assert p.default == s.default, s.name
            if s.kind == "int":
                assert (s.min is None or p.hard_min == s.min) and (s.max is None or p.hard_max == s.max)
        if s.flag:
            assert options[s.name].option_strings[0] == s.flag and options[s.name].default is None
    # A fresh scene holds the defaults: from_scene reads every field (floats as float32).
    st = pipeline.BakeSettings.from_scene(bpy.context.scene)
    for name, default in fields.items():
        assert getattr(st, name) == (pytest.approx(default, rel=1e-6) if isinstance(default, float)
                                     else default), name
    # The host's own tables name the same enum items as the schema.
    assert tuple(pipeline.METHODS) == schema.BY_NAME["method"].ids
    assert tuple(pipeline.FORM_FACTORS) == schema.BY_NAME["form_factors"].ids
    assert writeback.DOMAINS == schema.BY_NAME["domain"].ids
    assert writeback.COLOR_TYPES == schema.BY_NAME["data_type"].ids
    assert props.QUALITY_PRESETS is schema.QUALITY_PRESETS


def test_setting_added_to_the_schema_alone_shows_up_everywhere(bpy_clean):
    """A Setting appended to the schema, and nothing else, is a BakeSettings field (with
    its default and check), a property of the PropertyGroup, and a CLI option whose value
    reaches the bake settings."""
    from radiosity_addon import cli
    from radiosity_addon.blender import props

    bpy = bpy_clean
    settings = schema.SETTINGS + EXTRA
    # The dataclass and its validation.
    values = schema.values_class(settings)()
    assert (values.extra_samples, values.extra_mode, values.extra_flag) == (7, "SOFT", False)
    values.validate()
    with pytest.raises(schema.SettingsError, match=r"extra samples must lie in \[1, 99\], got 0"):
        schema.values_class(settings)(extra_samples=0).validate()
    with pytest.raises(schema.SettingsError, match="unknown extra mode 'X' \\(one of SOFT, HARD_EDGE\\)"):
        schema.values_class(settings)(extra_mode="X").validate()
    # The CLI.
    p = cli.build_parser(settings)
    help_text = p.format_help()
    assert "--extra-samples N" in help_text and "--extra-mode {soft,hard-edge}" in help_text
    assert "--extra-flag, --no-extra-flag" in help_text
    got = cli.settings_overrides(p.parse_args(["x.blend", "--extra-samples", "3", "--extra-mode",
                                               "hard-edge", "--extra-flag"]), settings=settings)
    assert (got["extra_samples"], got["extra_mode"], got["extra_flag"]) == (3, "HARD_EDGE", True)
    assert "extra_samples" not in cli.settings_overrides(p.parse_args(["x.blend"]), settings=settings)
    # The Blender properties.
    cls = props.scene_settings_class(settings, name="RadiosityTestSettings")
    bpy.utils.register_class(cls)
    try:
        bpy.types.Scene.radiosity_test = bpy.props.PointerProperty(type=cls)
        st = bpy.context.scene.radiosity_test
        rna = st.bl_rna.properties
        assert (rna["extra_samples"].name, rna["extra_samples"].hard_min, rna["extra_samples"].hard_max) == \
            ("Extra Samples", 1, 99)
        assert (st.extra_samples, st.extra_mode, st.extra_flag) == (7, "SOFT", False)
        assert [i.identifier for i in rna["extra_mode"].enum_items] == ["SOFT", "HARD_EDGE"]
        assert "quality" in rna and "last_status" in rna       # the rest is still there
        st.quality = "DRAFT"                                    # presets work in a made class too
        assert (st.rays_per_patch, st.quality) == (64, "DRAFT")
        st.rays_per_patch = 65
        assert st.quality == "CUSTOM"
    finally:
        del bpy.types.Scene.radiosity_test
        bpy.utils.unregister_class(cls)
