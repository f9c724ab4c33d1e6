"""The bake settings, named once.

:data:`SETTINGS` is the one list of the bake's settings: for each its name, type,
default, range, label and description (the Blender property), CLI flag and help, enum
items and the checks a value must pass.  Everything else is made from it:

- ``blender/props.py``: the ``Scene.radiosity`` properties (:func:`bpy_properties` says
  which ``bpy.props`` function and arguments, props.py only calls them);
- ``blender/pipeline.py``: ``BakeSettings``, a dataclass with one field per setting
  (:func:`values_class`), and its validation (:func:`validate`);
- ``cli.py``: the options of ``build_parser`` and ``settings_overrides``
  (:func:`add_cli_options`, :func:`cli_overrides`);
- the quality presets (:data:`QUALITY_PRESETS`): the enum items, the CLI epilog.

Adding a setting is one ``Setting(...)`` below; only code that *uses* the value (the
solver, the panel's layout) has to learn about it.  Checks that need Blender (the
attribute name against Blender's reserved names) and the memory estimate stay in the
pipeline.

No bpy here, nor anything from the rest of the add-on: the CLI reads this module to parse
its command line before bpy is imported.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field, make_dataclass
from typing import Any, Callable, Optional


class SettingsError(ValueError):
    """A setting's value that a bake can not use; the message says why, in one line."""


#: |exposure| at most this: colors are scaled by 2^exposure (2^30 is about 1e9).
EXPOSURE_LIMIT = 30.0
#: Ray-tracing threads at most (the setting; 0 means all cores).
MAX_THREADS = 1024

#: Quality presets: the solve's ray budget and stopping threshold, and the corners' light
#: samples and gather rays each sets.  Editing one by hand switches the preset to Custom.
#:   Draft:  5 % of the energy left unshot, half the corner samples; seconds.
#:   Medium: 1 % left; the default (the defaults of all four settings).
#:   High:   0.2 % left, twice the corner samples; smooth, for final bakes.  (The colors'
#:           noise is the corners' samples': a better solve alone made High no better
#:           than Medium against Cycles.)
PRESETS = {
    "DRAFT": {"rays_per_patch": 64, "tolerance": 0.05, "direct_samples": 32, "gather_samples": 128},
    "MEDIUM": {"rays_per_patch": 256, "tolerance": 0.01, "direct_samples": 64, "gather_samples": 256},
    "HIGH": {"rays_per_patch": 1024, "tolerance": 0.002, "direct_samples": 128, "gather_samples": 512},
}
#: preset -> (rays_per_patch, tolerance)
QUALITY_PRESETS = {k: (v["rays_per_patch"], v["tolerance"]) for k, v in PRESETS.items()}

_KINDS = {"bool": bool, "int": int, "float": float, "str": str, "enum": str}


@dataclass(frozen=True)
class Setting:
    """One bake setting.

    ``min``/``max`` are its hard range: the Blender property's limits and what
    :func:`validate` accepts (NaN never); ``error`` is the message for a value outside
    (or not one of the enum ``items``), formatted with ``value``, ``min``, ``max`` and
    ``choices``.  ``valid`` replaces the range check; ``relation`` is a check across
    settings, run once every value passed its own (returns a message or None).
    """
    name: str                       # BakeSettings field and Scene.radiosity property
    kind: str                       # bool | int | float | str | enum
    default: Any
    label: str                      # the property's name in the UI
    description: str = ""           # its tooltip
    items: tuple = ()               # enum: (identifier, label, description[, number])
    min: Optional[float] = None
    max: Optional[float] = None
    finite: bool = False            # inf refused too
    error: str = ""
    valid: Optional[Callable[[Any], bool]] = None
    relation: Optional[Callable[[Any], Optional[str]]] = None
    ui: dict = field(default_factory=dict)   # more bpy.props arguments (soft_max, subtype, ...)
    presets: Optional[dict] = None  # enum item -> {setting: value} it sets (quality)
    # Command line.
    flag: Optional[str] = None      # "--rays"; None: not an option
    help: Optional[str] = None
    metavar: Optional[str] = None
    choices: Optional[dict] = None  # enum: CLI word -> item, or -> {setting: value}
    from_cli: Optional[Callable[[Any], Any]] = None   # e.g. degrees -> radians
    headless: Any = None            # the value the CLI always sets (no flag)
    group: str = "bake"             # the CLI's option group: bake | refine
    bake: bool = True               # a BakeSettings field (quality only sets others)

    @property
    def ids(self):
        return tuple(item[0] for item in self.items)

    @property
    def cli_choices(self):
        """CLI word -> enum item (or the settings it sets)."""
        if self.choices is not None:
            return self.choices
        return {i.lower().replace("_", "-"): i for i in self.ids}

    def is_valid(self, value):
        if self.valid is not None:
            return bool(self.valid(value))
        if self.kind == "enum":
            return value in self.ids
        if self.finite and not math.isfinite(value):
            return False
        lo = -math.inf if self.min is None else self.min
        hi = math.inf if self.max is None else self.max
        return lo <= value <= hi if self.kind in ("int", "float") else True

    def message(self, value):
        template = self.error or ("unknown {label} {value!r} (one of {choices})" if self.kind == "enum"
                                  else "{label} must lie in [{min}, {max}], got {value}")
        return template.format(value=value, min=self.min, max=self.max, label=self.label.lower(),
                               choices=", ".join(self.ids))


def _positive_finite(value):
    return math.isfinite(value) and value > 0.0


def _refine_relation(st):
    """Refinement settings that pass one by one but not together (only when refining)."""
    if st.refine == "OFF":
        return None
    thr, min_edge, max_edge = float(st.refine_threshold), float(st.refine_min_edge), float(st.refine_max_edge)
    if st.refine_method == "UNIFORM" and max_edge <= 0.0:
        return "uniform refinement needs a maximum edge length > 0"
    if 0.0 < max_edge < min_edge:
        return f"maximum edge length ({max_edge:g}) is below the minimum edge length ({min_edge:g})"
    if st.refine_method == "ADAPTIVE" and thr == 0.0 and int(st.refine_max_vertices) == 0:
        return "a refine threshold of 0 splits every edge: set a vertex budget (maximum vertices added) too"
    return None


def _quality_items():
    items = [(k, k.title(), f"{v['rays_per_patch']} rays per patch, stop at "
              f"{100 * v['tolerance']:g}% unshot energy; {v['direct_samples']} light samples and "
              f"{v['gather_samples']} gather rays per corner", i) for i, (k, v) in enumerate(PRESETS.items())]
    return tuple(items) + (("CUSTOM", "Custom", "Rays, tolerance and samples set by hand", len(items)),)


def presets_text():
    """The CLI epilog's line: 'Quality presets: draft = 64 rays/patch, tolerance 0.05, 32
    direct, 128 gather samples; ...'."""
    parts = [f"{k.lower()} = {v['rays_per_patch']} rays/patch, tolerance {v['tolerance']:g}, "
             f"{v['direct_samples']} direct, {v['gather_samples']} gather samples" if i == 0 else
             f"{k.lower()} = {v['rays_per_patch']}, {v['tolerance']:g}, {v['direct_samples']}, {v['gather_samples']}"
             for i, (k, v) in enumerate(PRESETS.items())]
    return "Quality presets: " + "; ".join(parts) + "."


S = Setting
#: Every bake setting, in the order of the CLI's --help (and the properties).
SETTINGS = (
    S("quality", "enum", "MEDIUM", "Quality", "Preset for the ray budget, the stopping threshold and the corners' samples",
      items=_quality_items(), presets=PRESETS, bake=False,
      flag="--quality", help="preset for rays, tolerance and samples",
      choices={k.lower(): k for k in sorted(PRESETS)}),
    S("method", "enum", "PROGRESSIVE", "Solver", "How the radiosity system is solved",
      items=(("PROGRESSIVE", "Progressive", "Progressive refinement (shooting); scales to large scenes"),
             ("JACOBI", "Jacobi", "Jacobi iteration on the full form-factor matrix (small scenes)"),
             ("GAUSS_SEIDEL", "Gauss-Seidel",
              "Gauss-Seidel iteration on the full form-factor matrix (small scenes)"),
             ("SOR", "SOR", "Successive over-relaxation on the full form-factor matrix (small scenes)")),
      error="unknown solver {value!r} (one of {choices})", flag="--method", help="solver"),
    S("form_factors", "enum", "MONTECARLO", "Form Factors", "How form factors are estimated",
      items=(("MONTECARLO", "Monte Carlo", "Cosine-weighted random rays (Nusselt analogy)"),
             ("HEMICUBE", "Hemicube", "One ray per hemicube cell, weighted by its delta form factor")),
      error="unknown form-factor method {value!r}", flag="--form-factors"),
    S("rays_per_patch", "int", 256, "Rays per Patch", "Rays cast per shooting patch and shot",
      min=1, ui=dict(soft_max=8192), error="rays per patch must be at least 1",
      flag="--rays", metavar="N", help="rays per patch (overrides --quality)"),
    S("tolerance", "float", 0.01, "Tolerance", "Stop when this fraction of the emitted energy is left unshot",
      min=0.0, max=1.0, ui=dict(precision=4), error="tolerance must lie in [0, 1]",
      flag="--tolerance", help="stop at this unshot energy fraction (overrides --quality)"),
    S("direct_samples", "int", 64, "Direct Samples",
      "Shadow-ray samples per light source at every corner for the direct light "
      "(more: smoother soft shadows)",
      min=1, ui=dict(soft_max=1024), error="direct light samples must be at least 1",
      flag="--direct-samples", metavar="N",
      help="shadow-ray samples per light source and corner for the direct light"),
    S("final_gather", "bool", True, "Final Gather",
      "Gather the indirect light at every corner with rays (accurate at room corners and edges); "
      "off: interpolate it from the patches (faster)",
      flag="--final-gather", help="gather indirect light at the corners with rays (default: on)"),
    S("gather_samples", "int", 256, "Gather Samples",
      "Cosine-weighted rays per corner for the final gather and for light from large emitting "
      "surfaces next to the corner",
      min=1, ui=dict(soft_max=4096), error="gather samples must be at least 1",
      flag="--gather-samples", metavar="N", help="rays per corner for the final gather"),
    S("gather_bounces", "int", 2, "Gather Passes",
      "Final-gather passes; each reads the corner colors of the previous one (2 removes most of "
      "the error at room corners and edges)",
      min=1, ui=dict(soft_max=4), error="gather bounces must be at least 1",
      flag="--gather-passes", metavar="N", help="final-gather passes (default 2)"),
    S("element_size", "float", 0.0, "Element Size",
      "Split patches into receiving elements of about this size for the solve (better indirect "
      "light on coarse meshes; the mesh is not changed). 0: off",
      min=0.0, ui=dict(subtype="DISTANCE", unit="LENGTH"), error="element size must be >= 0 (0: off)",
      flag="--element-size", metavar="SIZE",
      help="split patches into receiving elements of this size (0: off)"),
    S("auto_elements", "bool", True, "Auto Elements",
      "When Element Size is 0, split faces that are large for the scene (longer than an eighth of "
      "its size: a low-poly room's one-quad walls) into internal elements for the light; the mesh "
      "is not changed",
      flag="--auto-elements",
      help="split faces large for the scene into internal elements (default: on)"),
    S("two_sided_emission", "bool", True, "Two-Sided Emission",
      "Glowing faces also emit from their back, as in Cycles (a panel facing the floor lights the "
      "ceiling above it too); off: only toward their normal",
      flag="--two-sided-emission",
      help="glowing faces emit from their backs too, as in Cycles (default: on)"),
    S("two_sided", "bool", True, "Two-Sided Surfaces",
      "Faces reflect light on both sides, as in Cycles (a plane whose normal points away still "
      "bounces light into the room); the color written is the side the normal points to, as "
      "Cycles bakes it. Off: light reaching a back face is absorbed",
      flag="--two-sided", help="faces reflect light on both sides, as in Cycles (default: on)"),
    S("max_seconds", "float", 0.0, "Time Limit", "Stop the solve after this many seconds (0: no limit)",
      min=0.0, ui=dict(subtype="TIME_ABSOLUTE", unit="TIME_ABSOLUTE"),
      error="the time limit must be >= 0 seconds (0: no limit)",
      flag="--time-limit", metavar="SECONDS", help="stop the solve after this long (0: none)"),
    S("seed", "int", 0, "Seed", "Random seed: the same seed gives the same colors",
      min=0, error="the seed must be >= 0", flag="--seed", metavar="N"),
    S("attribute_name", "str", "Radiosity", "Attribute", "Name of the color attribute to write",
      valid=bool, error="the attribute name is empty",
      flag="--attribute", metavar="NAME", help="color attribute name"),
    S("content", "enum", "FULL", "Content", "What the baked attribute holds",
      items=(("FULL", "Full", "The color a diffuse surface shows: its albedo (textures included) "
              "times the light, plus its emission"),
             ("LIGHT", "Light Only", "The light arriving, as a white surface shows it (Cycles' "
              "Diffuse bake with Color off): to be multiplied by the textures, which keep their detail")),
      error="unknown bake content {value!r} (one of {choices})", flag="--content",
      help="full: the color a diffuse surface shows (albedo x light + emission); "
      "light: the light only, as a white surface shows it (multiply by the textures)"),
    S("domain", "enum", "CORNER", "Domain",
      items=(("CORNER", "Face Corner", "One color per face corner: keeps creases and room corners sharp"),
             ("POINT", "Vertex", "One color per vertex (the mean of its face corners, as Cycles bakes it)")),
      error="unknown domain {value!r} (CORNER or POINT)", flag="--domain"),
    S("data_type", "enum", "FLOAT_COLOR", "Type",
      items=(("FLOAT_COLOR", "Float", "Linear float color, unclipped (HDR)"),
             ("BYTE_COLOR", "Byte (sRGB)", "8-bit sRGB for game export; values above 1 are clipped")),
      error="unknown attribute type {value!r}", flag="--type",
      choices={"float": "FLOAT_COLOR", "byte": "BYTE_COLOR"},
      help="FLOAT_COLOR (linear) or BYTE_COLOR (sRGB, clipped)"),
    S("exposure", "float", 0.0, "Exposure", "Scale written colors by 2^exposure",
      min=-EXPOSURE_LIMIT, max=EXPOSURE_LIMIT, ui=dict(soft_min=-10.0, soft_max=10.0),
      error="exposure must lie in [{min:g}, {max:g}] (colors are scaled by 2^exposure), got {value}",
      flag="--exposure", metavar="STOPS"),
    S("smoothing_angle", "float", math.radians(30.0), "Smoothing Angle",
      "Corners of faces whose normals differ by more than this keep separate colors",
      min=0.0, max=math.pi, ui=dict(subtype="ANGLE"),
      error="the smoothing angle must lie in [0, 180] degrees",
      flag="--smoothing-angle", metavar="DEGREES", from_cli=math.radians),
    S("selected_only", "bool", False, "Selected Only",
      "Only selected objects receive baked colors; the rest of the scene still casts and reflects light",
      flag="--selected-only", help="only selected objects receive colors"),
    S("show_in_viewport", "bool", True, "Show in Viewport",
      "After a bake, switch 3D views to Solid shading showing the attribute, flat lit",
      headless=False),   # the CLI leaves the file's view settings alone
    S("apply_modifiers", "bool", False, "Apply Topology Modifiers",
      "Apply the modifiers of objects whose modifiers change the face-corner count, so they can be "
      "baked (otherwise such objects are skipped with a warning)",
      flag="--apply-modifiers",
      help="apply modifiers that change the corner count so those objects can be baked"),
    S("max_memory_gb", "float", 0.0, "Memory Limit",
      "Refuse bakes whose estimated memory exceeds this (0: available memory)",
      min=0.0, ui=dict(unit="NONE"), error="the memory limit must be >= 0 GB (0: the memory available)",
      flag="--max-memory-gb", metavar="GB", help="refuse bakes estimated above this"),
    S("threads", "int", 0, "Threads",
      "Ray-tracing threads (0: all cores). The colors are the same for any number of threads",
      min=0, max=MAX_THREADS, error="threads must lie in [{min}, {max}] (0: all cores), got {value}",
      flag="--threads", metavar="N",
      help="ray-tracing threads (0: all cores); the colors do not depend on it"),
    # Mesh refinement (blender/refine.py).
    S("refine", "enum", "OFF", "Refine Mesh",
      "Add vertices where the baked light changes, so vertex colors can hold it",
      items=(("OFF", "Off", "Bake the meshes as they are"),
             ("COPY", "Refined Copy", "Bake refined copies beside the originals, which are hidden and "
              "left untouched (baking again replaces the copies)"),
             ("IN_PLACE", "In Place", "Refine the objects' own meshes (undo restores them)")),
      error="unknown refine mode {value!r} (one of {choices})", relation=_refine_relation,
      group="refine", flag="--refine",
      choices={"off": "OFF", "copy": "COPY", "in-place": "IN_PLACE",
               "uniform": {"refine": "COPY", "refine_method": "UNIFORM"}},
      help="off: bake the meshes as they are; copy: bake refined copies, originals hidden and "
      "untouched; in-place: refine the meshes themselves; uniform: a copy split uniformly to --max-edge"),
    S("refine_method", "enum", "ADAPTIVE", "Method",
      items=(("ADAPTIVE", "Adaptive", "Split the edges across which the baked light changes, bake "
              "again, and repeat"),
             ("UNIFORM", "Uniform", "Split every edge longer than the maximum edge length, then bake")),
      error="unknown refine method {value!r} (ADAPTIVE or UNIFORM)",
      group="refine", flag="--refine-method",
      help="adaptive (default) or uniform, with --refine copy/in-place"),
    S("refine_threshold", "float", 0.05, "Threshold",
      "Split edges along which the displayed color (after exposure and the sRGB curve, 0-1) "
      "changes by more than this; 0.05 is a visible step",
      min=0.0, finite=True, ui=dict(soft_max=0.5, precision=3),
      error="refine threshold must be >= 0 (a display-space step, e.g. 0.05), got {value:g}",
      group="refine", flag="--refine-threshold", metavar="STEP",
      help="split edges whose displayed color (after exposure and sRGB, 0-1) changes by more than "
      "this (0.05: a visible step)"),
    S("refine_min_edge", "float", 0.05, "Minimum Edge", "Never split an edge into halves shorter than this",
      min=1e-6, valid=_positive_finite, ui=dict(soft_max=1.0, subtype="DISTANCE", unit="LENGTH", precision=4),
      error="minimum edge length must be > 0 (world units), got {value:g}",
      group="refine", flag="--min-edge", metavar="LENGTH",
      help="never split edges into halves shorter than this (world units, > 0)"),
    S("refine_max_vertices", "int", 10000, "Max Added Vertices",
      "Vertex budget: at most this many vertices are added over all refined meshes (0: no limit)",
      min=0, ui=dict(soft_max=1000000),
      error="vertex budget must be >= 0 (vertices added; 0: no limit), got {value}",
      group="refine", flag="--max-vertices", metavar="N",
      help="vertex budget: at most N vertices added over all refined meshes (0: no limit)"),
    S("refine_max_edge", "float", 0.0, "Maximum Edge",
      "Uniform: split edges until none is longer than this (with Adaptive: a uniform "
      "pre-subdivision; 0: none)",
      min=0.0, finite=True, ui=dict(soft_max=10.0, subtype="DISTANCE", unit="LENGTH", precision=4),
      error="maximum edge length must be >= 0 (world units; 0: no uniform pre-subdivision), got {value:g}",
      group="refine", flag="--max-edge", metavar="LENGTH",
      help="uniform: split until no edge is longer (with adaptive: a pre-subdivision)"),
    S("refine_passes", "int", 5, "Passes", "Adaptive: split-and-bake passes at most",
      min=1, ui=dict(soft_max=20), error="refine passes must be at least 1, got {value}",
      group="refine", flag="--refine-passes", metavar="N", help="adaptive split-and-bake passes at most"),
)
del S

BY_NAME = {s.name: s for s in SETTINGS}


# ---------------------------------------------------------------- made from the schema
def values_class(settings=SETTINGS, name="BakeValues"):
    """A dataclass with one field per bake setting (its default), and ``validate()``."""
    cls = make_dataclass(name, [(s.name, _KINDS[s.kind], field(default=s.default))
                                for s in settings if s.bake],
                         namespace={"validate": lambda self: validate(self, settings)})
    cls.__module__ = __name__
    cls.__doc__ = "The bake settings' values (one field per settings.SETTINGS entry)."
    return cls


def validate(values, settings=SETTINGS):
    """Raise SettingsError if a value of ``values`` (an object with one attribute per
    setting) is outside its range, or the values do not go together."""
    for s in settings:
        if s.bake:
            value = getattr(values, s.name)
            if not s.is_valid(value):
                raise SettingsError(s.message(value))
    for s in settings:
        if s.relation is not None:
            problem = s.relation(values)
            if problem:
                raise SettingsError(problem)


def bpy_properties(settings=SETTINGS):
    """{name: (bpy.props function name, keyword arguments)} without bpy: the caller adds
    the ``update`` callbacks of the presets."""
    func = {"bool": "BoolProperty", "int": "IntProperty", "float": "FloatProperty",
            "str": "StringProperty", "enum": "EnumProperty"}
    out = {}
    for s in settings:
        kw = {"name": s.label}
        if s.description:
            kw["description"] = s.description
        if s.kind == "enum":
            kw["items"] = [tuple(item) for item in s.items]
        kw["default"] = s.default
        for key in ("min", "max"):
            if getattr(s, key) is not None:
                kw[key] = getattr(s, key)
        kw.update(s.ui)
        out[s.name] = (func[s.kind], kw)
    return out


def add_cli_options(groups, settings=SETTINGS):
    """Add one option per setting with a flag to ``groups[setting.group]`` (argparse
    parsers or argument groups); each option's dest is the setting's name."""
    for s in settings:
        if not s.flag:
            continue
        kw = {"dest": s.name, "help": s.help}
        if s.kind == "bool":
            kw.update(action=argparse.BooleanOptionalAction, default=None)
        elif s.kind == "enum":
            kw["choices"] = list(s.cli_choices)
        else:
            kw["metavar"] = s.metavar or s.flag.lstrip("-").replace("-", "_").upper()
            if s.kind in ("int", "float"):
                kw["type"] = _KINDS[s.kind]
        groups[s.group].add_argument(s.flag, **kw)


def cli_overrides(args, settings=SETTINGS):
    """{setting: value} set by the parsed command line ``args`` (and the values the CLI
    always sets); a later option overrides an earlier one (--rays over --quality)."""
    out = {}
    for s in settings:
        if s.headless is not None:
            out[s.name] = s.headless
        value = getattr(args, s.name, None) if s.flag else None
        if value is None:
            continue
        if s.kind == "enum":
            value = s.cli_choices[value]
        if isinstance(value, dict):
            out.update(value)
        elif s.presets is not None:
            out.update(s.presets[value])
        else:
            out[s.name] = s.from_cli(value) if s.from_cli else value
    return out
