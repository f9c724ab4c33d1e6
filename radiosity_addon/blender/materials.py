"""Materials -> diffuse reflectance and emitted radiance.

A material is read once into a :class:`MaterialInfo`: reflectance and emission as sums of
*terms* ``coef * source_1 * source_2 ...`` where a source is an image texture or a color
attribute of the mesh (both sampled per triangle by the exporter) and ``coef`` an RGB
constant.  Understood nodes: Principled BSDF (Base Color times what metallic,
transmission, the specular layer and the coat leave of it, as Cycles bakes it; Emission
Color x Emission Strength), Diffuse BSDF (Color), Emission (Color x Strength), Mix Shader and Add Shader of
these; on color inputs: RGB, Image Texture (optionally through a UV Map node), Color
Attribute, Attribute (geometry), Mix Color (Mix / Multiply) with a constant factor, and
Reroutes.  On the Principled BSDF's Metallic, Roughness, IOR, Specular IOR Level,
Transmission and Coat inputs (and Alpha): those color sources' luminance, an Image
Texture's Alpha, Separate Color channels and Math nodes (scalar expressions, read per
corner and face; what drives them otherwise is named in ``MaterialInfo.unread``).
Alpha cut-outs: the Principled BSDF's Alpha and Mix Shaders with a Transparent BSDF
(``MaterialInfo.alpha``; the exporter makes them a ``core.AlphaCutout``).  Anything else makes the material *not understood*: it falls back to its
viewport color, and the exporter lists it in one warning.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import bpy
import numpy as np

from ..core import principled as _principled_math
from ..core.color import srgb_to_linear

DEFAULT_REFLECTANCE = (0.8, 0.8, 0.8)
#: Prefix of the node names the preview-material operator adds (see viewport.py), and
#: the material property that remembers the output node it replaced.
PREVIEW_TAG = "Radiosity Preview"
PREVIEW_KEY = "radiosity_preview_output"

# A source is ("IMAGE", image, uv_map_name, interpolation, extension) or
# ("ATTR", attribute_name); "" = default.
# A term is (coef (3,) ndarray, tuple of sources).


@dataclass
class MaterialInfo:
    name: str
    reflectance: list = field(default_factory=list)   # terms: what the surface reflects
    emission: list = field(default_factory=list)      # terms
    understood: bool = True
    #: terms of what the baked color shows (Cycles bakes the diffuse lobe only); None:
    #: the same as ``reflectance``
    display: list | None = None
    #: inputs driven by nodes the add-on cannot read (their own values stand in): names
    #: like "Principled BSDF: Normal", for the bake's warning
    unread: list = field(default_factory=list)
    #: scalar expression of the alpha (cut-outs: light passes where it is below 1), or
    #: None for an opaque material
    alpha: tuple | None = None
    #: terms of a Principled BSDF's specular lobes, one channel each: the dielectric
    #: layer's weight w, (w + m) x roughness, w x F0; ``lobe2`` the metal's weight m;
    #: ``metal`` its color m x base (core.gloss); empty: none
    lobe: list = field(default_factory=list)
    lobe2: list = field(default_factory=list)
    metal: list = field(default_factory=list)

    @property
    def emits(self) -> bool:
        return any(np.any(c > 0) for c, _ in self.emission)


def constant(rgb) -> list:
    return [(np.asarray(rgb, np.float64)[:3].copy(), ())]


def default_material() -> MaterialInfo:
    return MaterialInfo("(no material)", constant(DEFAULT_REFLECTANCE), [])


class _NotUnderstood(Exception):
    pass


def _scale(terms, k):
    return [(c * k, s) for c, s in terms]


def _product(a, b):
    return [(ca * cb, sa + sb) for ca, sa in a for cb, sb in b]


def _linked_from(socket, strict=True):
    """(node, output socket) feeding ``socket``, skipping reroutes; None if unlinked or
    the link is muted or invalid.  ``strict`` (materials): a muted node, or a chain of
    more than 256 reroutes, is not understood (raises _NotUnderstood); otherwise (light
    and World node trees) a muted node is read as any other and such a chain is
    unlinked."""
    seen = 0
    while socket.is_linked:
        link = socket.links[0]
        if link.is_muted or not link.is_valid:
            return None
        node, out = link.from_node, link.from_socket
        if strict and node.mute:
            raise _NotUnderstood
        if node.bl_idname != "NodeReroute":
            return node, out
        socket = node.inputs[0]
        seen += 1
        if seen > 256:
            if strict:
                raise _NotUnderstood
            return None
    return None


def _value(socket) -> float:
    if _linked_from(socket) is not None:
        raise _NotUnderstood
    return float(socket.default_value)


def _input(node, *names):
    """The first input whose identifier or (failing that) name is one of ``names``."""
    for name in names:
        for sock in node.inputs:
            if sock.identifier == name and sock.enabled:
                return sock
    for name in names:
        sock = node.inputs.get(name)
        if sock is not None:
            return sock
    raise _NotUnderstood


def _image_source(node):
    """("IMAGE", image, uv map, interpolation, extension) of an Image Texture node."""
    if node.image is None:
        raise _NotUnderstood
    uv = ""
    vec = _linked_from(node.inputs["Vector"])
    if vec is not None:
        if vec[0].bl_idname != "ShaderNodeUVMap":
            raise _NotUnderstood
        uv = vec[0].uv_map
    return ("IMAGE", node.image, uv, getattr(node, "interpolation", "Linear"),
            getattr(node, "extension", "REPEAT"))


def _color(socket) -> list:
    src = _linked_from(socket)
    if src is None:
        return constant(socket.default_value)
    return _color_node(*src)


def _color_node(node, out) -> list:
    """Terms of a color output socket ``out`` of ``node``."""
    kind = node.bl_idname
    if kind == "ShaderNodeRGB":
        return constant(node.outputs[0].default_value)
    if kind == "ShaderNodeTexImage":
        if out.name != "Color":
            raise _NotUnderstood
        return [(np.ones(3), (_image_source(node),))]
    if kind == "ShaderNodeVertexColor":
        if out.name != "Color":
            raise _NotUnderstood
        return [(np.ones(3), (("ATTR", node.layer_name),))]
    if kind == "ShaderNodeAttribute":
        if node.attribute_type != "GEOMETRY" or out.name != "Color" or not node.attribute_name:
            raise _NotUnderstood
        return [(np.ones(3), (("ATTR", node.attribute_name),))]
    if kind == "ShaderNodeMix":
        if node.data_type != "RGBA" or node.blend_type not in ("MIX", "MULTIPLY"):
            raise _NotUnderstood
        f = _value(_input(node, "Factor_Float"))
        if node.clamp_factor:
            f = min(max(f, 0.0), 1.0)
        a = _color(_input(node, "A_Color"))
        b = _color(_input(node, "B_Color"))
        if node.blend_type == "MIX":
            return _scale(a, 1.0 - f) + _scale(b, f)
        return _scale(a, 1.0 - f) + _scale(_product(a, b), f)
    raise _NotUnderstood


# A scalar expression, read per corner / per face like a color term (core/terms.py
# evaluates both):
#   ("CONST", v) | ("CHAN", terms, channel 0..2 or "LUM") | ("ALPHA", image source)
#   | ("MATH", operation, a, b, clamp)
_MATH = {"ADD", "SUBTRACT", "MULTIPLY", "DIVIDE", "MINIMUM", "MAXIMUM", "POWER",
         "LESS_THAN", "GREATER_THAN"}     # (the glTF importer's alpha mask: 1 - (a < cutoff))


def _scalar_expr(socket):
    """The scalar expression feeding a float input; raises _NotUnderstood."""
    src = _linked_from(socket)
    if src is None:
        return ("CONST", float(socket.default_value))
    node, out = src
    kind = node.bl_idname
    if kind == "ShaderNodeValue":
        return ("CONST", float(node.outputs[0].default_value))
    if kind == "ShaderNodeTexImage" and out.name == "Alpha":
        return ("ALPHA", _image_source(node))
    if kind in ("ShaderNodeSeparateColor", "ShaderNodeSeparateRGB"):
        if getattr(node, "mode", "RGB") != "RGB":
            raise _NotUnderstood
        ch = {"Red": 0, "R": 0, "Green": 1, "G": 1, "Blue": 2, "B": 2}.get(out.name)
        if ch is None:
            raise _NotUnderstood
        return ("CHAN", _color(node.inputs[0]), ch)
    if kind == "ShaderNodeMath":
        if node.operation not in _MATH:
            raise _NotUnderstood
        return ("MATH", node.operation, _scalar_expr(node.inputs[0]), _scalar_expr(node.inputs[1]),
                bool(node.use_clamp))
    if out.type == "RGBA":          # a color into a float input: its luminance
        return ("CHAN", _color_node(node, out), "LUM")
    raise _NotUnderstood


def _is_const(expr):
    return expr[0] == "CONST"


#: Principled BSDF inputs that set the share of the base color Cycles bakes, in the
#: order :mod:`..core.principled` takes them, with their names (4.x, 3.x) and defaults.
_PRINCIPLED_INPUTS = (
    ("Metallic", ("Metallic",), 0.0),
    ("Transmission", ("Transmission Weight", "Transmission"), 0.0),
    ("Roughness", ("Roughness",), 0.5),
    ("IOR", ("IOR",), 1.5),
    ("Specular IOR Level", ("Specular IOR Level",), 0.5),
    ("Coat", ("Coat Weight",), 0.0),
    ("Coat Roughness", ("Coat Roughness",), 0.03),
    ("Coat IOR", ("Coat IOR",), 1.5),
)
#: Inputs that do not change the diffuse color Cycles bakes (or are read elsewhere).
_PRINCIPLED_IGNORED = {"Base Color", "Emission Color", "Emission", "Emission Strength",
                       "Tangent", "Anisotropic", "Anisotropic Rotation", "Weight", "Alpha"}


def _principled_inputs(node, unread):
    """Scalar expressions of the _PRINCIPLED_INPUTS; a linked input that cannot be read
    keeps its own value and is named in ``unread``."""
    exprs = []
    for label, names, default in _PRINCIPLED_INPUTS:
        sock = next((node.inputs.get(n) for n in names if node.inputs.get(n) is not None), None)
        if sock is None:
            exprs.append(("CONST", default))
            continue
        try:
            exprs.append(_scalar_expr(sock))
        except _NotUnderstood:
            unread.append(label)
            exprs.append(("CONST", float(sock.default_value)))
    known = {n for _, names, _ in _PRINCIPLED_INPUTS for n in names} | _PRINCIPLED_IGNORED
    for sock in node.inputs:
        if sock.enabled and sock.is_linked and sock.name not in known and sock.name not in unread:
            unread.append(sock.name)
    return exprs


def _principled_terms(node, base, unread):
    """(transport terms, display terms) of a Principled BSDF with base color terms
    ``base``: constant factors (core.principled.factors) unless a texture drives one of
    its inputs; then a ("PRINCIPLED", which, expressions) source read per corner and face.

    Display: what metallic, transmission, the specular layer seen from the normal and
    the coat leave of the diffuse base -- what Cycles' bake shows (pinned by a test
    against Cycles).  Transport, the light passed on to the rest of the scene: what the
    diffuse base keeps under the specular layer times the base color, plus the layer's
    own reflection, white (core.principled.GLOSS, measured in Cycles); a metal passes its
    base color on as gloss.  (Until 12-24 the base color itself: a sunlit room of base
    0.15 baked its walls 10 % dark.)

    Lobes (core.gloss: where the suns' gloss goes): the dielectric layer's weight w,
    (w + m) x roughness and w x F0, one color channel each; the metal's weight m; and
    the metal's color m x base."""
    exprs = _principled_inputs(node, unread)
    if all(_is_const(e) for e in exprs):
        t, d, g = _principled_math.factors([e[1] for e in exprs])
        gloss = [(np.full(3, g), ())] if g > 0 else []
        w, r, f, m = _principled_math.lobe([e[1] for e in exprs])
        lobe = [(np.array([w, (w + m) * r, w * f]), ())] if w + m > 0 else []
        lobe2 = [(np.array([m, 0.0, 0.0]), ())] if m > 0 else []
        return _scale(base, t) + gloss, _scale(base, d), lobe, lobe2, _scale(base, m)
    exprs = tuple(exprs)
    transport, display = (_product(base, [(np.ones(3), (("PRINCIPLED", which, exprs),))])
                          for which in ("transport", "display"))
    lobe = [(np.eye(3)[k], (("PRINCIPLED", which, exprs),)) for k, which in enumerate(_principled_math.LOBE[:3])]
    lobe2 = [(np.eye(3)[0], (("PRINCIPLED", "lobe_m", exprs),))]
    metal = _product(base, [(np.ones(3), (("PRINCIPLED", "lobe_m", exprs),))])
    # The specular layer's own reflection, white, passed on besides the base color's.
    return transport + [(np.ones(3), (("PRINCIPLED", "gloss", exprs),))], display, lobe, lobe2, metal


def _shader(socket, unread=None):
    """(reflectance, display reflectance, emission, lobe, lobe2, metal terms) of a shader socket.

    ``unread``: a list that receives "Node: Input" for linked inputs not read."""
    unread = [] if unread is None else unread
    src = _linked_from(socket)
    if src is None:
        return [], [], [], [], [], []  # nothing connected: black, as in Cycles
    node, _out = src
    kind = node.bl_idname
    if kind == "ShaderNodeBsdfPrincipled":
        base = _color(_input(node, "Base Color"))
        names = []
        rho, rho_d, *lobes = _principled_terms(node, base, names)
        unread.extend(f"{node.name}: {n}" for n in names if f"{node.name}: {n}" not in unread)
        le = _scale(_color(_input(node, "Emission Color", "Emission")),
                    _value(_input(node, "Emission Strength")))
        return (rho, rho_d, le, *lobes)
    if kind == "ShaderNodeBsdfDiffuse":
        c = _color(_input(node, "Color"))
        for sock in node.inputs:
            if sock.enabled and sock.is_linked and sock.name not in ("Color", "Weight"):
                unread.append(f"{node.name}: {sock.name}")
        return c, c, [], [], [], []
    if kind == "ShaderNodeEmission":
        return [], [], _scale(_color(_input(node, "Color")), _value(_input(node, "Strength"))), [], [], []
    if kind == "ShaderNodeMixShader":
        other = _transparent_mix(node)
        if other is not None:
            # Mixed with a Transparent BSDF: the mix is the alpha (see _alpha_expr); where
            # the surface is there, it is the other shader.
            return _shader(node.inputs[other], unread)
        f = min(max(_value(_input(node, "Fac", "Factor")), 0.0), 1.0)
        a = _shader(node.inputs[1], unread)
        b = _shader(node.inputs[2], unread)
        return tuple(_scale(x, 1.0 - f) + _scale(y, f) for x, y in zip(a, b))
    if kind == "ShaderNodeAddShader":
        a = _shader(node.inputs[0], unread)
        b = _shader(node.inputs[1], unread)
        return tuple(x + y for x, y in zip(a, b))
    raise _NotUnderstood


def _transparent_mix(node):
    """For a Mix Shader with a (white) Transparent BSDF on one side: the index of the
    input on the other side (1 or 2); else None."""
    for t, other in ((1, 2), (2, 1)):
        src = _linked_from(node.inputs[t])
        if src is not None and src[0].bl_idname == "ShaderNodeBsdfTransparent":
            return other
    return None


def _alpha_expr(socket):
    """Scalar expression of the alpha of the shader feeding ``socket`` (None: opaque):
    a Principled BSDF's Alpha, and Mix Shaders with a Transparent BSDF (Fac, or 1 - Fac
    when the Transparent BSDF is the second shader), multiplied along the way."""
    src = _linked_from(socket)
    if src is None:
        return None
    node = src[0]
    if node.bl_idname == "ShaderNodeBsdfPrincipled":
        sock = node.inputs.get("Alpha")
        if sock is None:
            return None
        expr = _scalar_expr(sock)
        return None if expr == ("CONST", 1.0) or (expr[0] == "CONST" and expr[1] >= 1.0) else expr
    if node.bl_idname == "ShaderNodeMixShader":
        other = _transparent_mix(node)
        if other is None:
            return None
        fac = _scalar_expr(_input(node, "Fac", "Factor"))
        fac = ("MATH", "MINIMUM", ("MATH", "MAXIMUM", fac, ("CONST", 0.0), False), ("CONST", 1.0), False)
        here = fac if other == 2 else ("MATH", "SUBTRACT", ("CONST", 1.0), fac, False)
        inner = _alpha_expr(node.inputs[other])
        return here if inner is None else ("MATH", "MULTIPLY", here, inner, False)
    return None


def _prune(terms):
    return [(c, s) for c, s in terms if np.any(c != 0)]


def interpret(material) -> MaterialInfo:
    """Read a bpy Material (or None) into a MaterialInfo.

    While the preview node setup (viewport.py) is active, the output it replaced is read
    instead, so a bake never takes its own previous result for emitted light.
    """
    if material is None:
        return default_material()
    name = material.name
    viewport = MaterialInfo(name, constant(material.diffuse_color), [])
    tree = material.node_tree
    # Blender < 5.0: a material can keep a node tree with "Use Nodes" off.
    if tree is None or (bpy.app.version < (5, 0, 0) and not material.use_nodes):
        return viewport
    output = tree.get_output_node("CYCLES") or tree.get_output_node("ALL")
    if output is not None and output.name.startswith(PREVIEW_TAG):
        output = tree.nodes.get(material.get(PREVIEW_KEY, "") or "")
    if output is None:
        viewport.understood = False
        return viewport
    unread = []
    try:
        rho, rho_d, le, lobe, lobe2, metal = _shader(output.inputs["Surface"], unread)
    except (_NotUnderstood, KeyError, AttributeError, TypeError, ValueError):
        viewport.understood = False
        return viewport
    try:
        alpha = _alpha_expr(output.inputs["Surface"])
    except (_NotUnderstood, KeyError, AttributeError, TypeError, ValueError):
        alpha = None
        unread.append("Alpha")
    return MaterialInfo(name, _prune(rho), _prune(le), display=_prune(rho_d), unread=unread,
                        alpha=alpha, lobe=_prune(lobe), lobe2=_prune(lobe2), metal=_prune(metal))


# ---------------------------------------------------------------- images
def image_pixels(image, as_stored=False):
    """(h, w, 3) linear RGB of a bpy Image, or None if it has no pixels.

    ``as_stored``: ``(pixels, srgb)`` instead, the values as the image stores them and
    whether they are 8-bit sRGB -- which Cycles interpolates as stored and turns linear
    after the lookup (float images are linear before it)."""
    w, h = image.size
    if w == 0 or h == 0:
        return None
    buf = np.empty(w * h * image.channels, np.float32)
    image.pixels.foreach_get(buf)
    pix = buf.reshape(h, w, image.channels)
    if image.channels >= 3:
        rgb = pix[..., :3].astype(np.float64)
    else:
        rgb = np.repeat(pix[..., :1], 3, axis=2).astype(np.float64)
    cs = image.colorspace_settings.name
    data = bool(getattr(image.colorspace_settings, "is_data", False)) or cs in ("Non-Color", "Raw")
    if image.channels >= 4 and getattr(image, "alpha_mode", "STRAIGHT") == "STRAIGHT" and not data:
        # Cycles associates a straight alpha with a color image before it reads it: its
        # Color output is black where the alpha is 0, whatever the stored color
        # (measured: a quad's clear white texels bake 0; 1 with the alpha Channel Packed
        # or the image Non-Color data).  A foliage texture's clear background is often
        # white: a wall beside a sunlit leaf quad of one baked 3.7x Cycles.
        rgb[pix[..., 3] <= 0.0] = 0.0
    srgb = not image.is_float and cs in ("sRGB", "sRGB OETF")
    if as_stored:
        return rgb, srgb
    return srgb_to_linear(rgb) if srgb else rgb


def image_alpha(image):
    """(h, w, 1) alpha of a bpy Image as stored (all 1 without an alpha channel), or None
    if it has no pixels."""
    w, h = image.size
    if w == 0 or h == 0:
        return None
    if image.channels < 4:
        return np.ones((h, w, 1))
    buf = np.empty(w * h * image.channels, np.float32)
    image.pixels.foreach_get(buf)
    return buf.reshape(h, w, image.channels)[..., 3:4].astype(np.float64)
