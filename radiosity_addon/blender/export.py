"""Blender scene -> PatchScene, plus the map from triangles back to Blender.

Geometry comes from the evaluated depsgraph (modifiers, world transforms, instances;
curves, text and metaballs that evaluate to meshes) and is read with ``foreach_get``: no
Python loops over faces, corners or vertices, only over objects and materials.  A mesh
shared by several instances is read once and transformed per instance.

Light sources: emissive faces, the visible light objects (point, spot, sun, area, also
instanced) and the World's background color, converted by :mod:`.lights`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core import AlphaCutout, PatchScene
from ..core import principled as _principled
from ..core.color import srgb_mean_linear, srgb_to_linear
from ..core.terms import evaluate, evaluate_scalar
from ..core.textures import sample_image
from ..core import textures as _textures
from . import lights as _lights
from . import materials as _materials
from .visibility import Visibility

#: Object types whose evaluated geometry can be read as a mesh.
MESHLIKE = {"MESH", "CURVE", "SURFACE", "FONT", "META"}


@dataclass
class ExportedObject:
    """One exported object or instance: a contiguous slice of the PatchScene."""
    name: str                 # original object name (bpy.data.objects key); instancer for instances
    label: str                # what reports show ("Chair (instance of Leg)")
    mesh: str                 # original mesh datablock name ("" when none)
    instance: bool
    mode: str                 # "INCLUDE" | "OCCLUDER"
    tri_start: int
    tri_stop: int
    vert_start: int
    vert_stop: int
    corners: int              # corner count of the evaluated mesh
    write: bool = False       # receives baked colors
    skip_reason: str = ""     # why it is not written (empty when written or an instance)

    @property
    def triangles(self) -> int:
        return self.tri_stop - self.tri_start


@dataclass
class ExportMap:
    """PatchScene triangle -> Blender object / polygon / corners, as arrays."""
    objects: list                     # [ExportedObject]
    tri_object: np.ndarray            # (T,) index into objects
    tri_polygon: np.ndarray           # (T,) polygon index in that object's mesh
    tri_loops: np.ndarray             # (T, 3) corner (loop) indices in that object's mesh
    materials: list                   # material names by PatchScene.material_index
    warnings: list = field(default_factory=list)
    emissive_triangles: int = 0
    lights: int = 0                   # light objects exported
    sky: object = None                # (3,) world radiance or None

    def receivers(self) -> list:
        return [o for o in self.objects if o.write]


#: Barycentric weights of the 3 points at which a triangle's mean texture color is read.
_INNER_POINTS = np.array([[2 / 3, 1 / 6, 1 / 6], [1 / 6, 2 / 3, 1 / 6], [1 / 6, 1 / 6, 2 / 3]])


class _MeshData:
    """Arrays of one evaluated mesh, read with foreach_get; UVs/colors read lazily."""

    def __init__(self, me):
        self.me = me
        self.name = me.name
        nv, nl = len(me.vertices), len(me.loops)
        self.n_verts, self.n_corners = nv, nl
        self._uv = {}
        self.broken_uv = []       # UV maps with NaN or infinite coordinates (read as 0)
        self._colors = {}
        if nv == 0 or nl == 0:          # no faces (an empty mesh has no position attribute)
            self.positions = np.zeros((nv, 3))
            self.loops = self.tris = np.zeros((0, 3), np.int32)
            self.polys = self.tri_material = np.zeros(0, np.int32)
            self.corner_vert = np.zeros(nl, np.int32)
            return
        pos = np.empty(nv * 3, np.float32)
        me.attributes["position"].data.foreach_get("vector", pos)
        self.positions = pos.reshape(nv, 3).astype(np.float64)
        me.calc_loop_triangles()
        nt = len(me.loop_triangles)
        loops = np.empty(nt * 3, np.int32)
        me.loop_triangles.foreach_get("loops", loops)
        self.loops = loops.reshape(nt, 3)
        polys = np.empty(nt, np.int32)
        me.loop_triangle_polygons.foreach_get("value", polys)
        self.polys = polys
        corner_vert = np.empty(nl, np.int32)
        cv = me.attributes.get(".corner_vert")
        if cv is not None:
            cv.data.foreach_get("value", corner_vert)
        else:  # pragma: no cover - older Blender
            me.loops.foreach_get("vertex_index", corner_vert)
        self.corner_vert = corner_vert
        self.tris = corner_vert[self.loops] if nt else np.zeros((0, 3), np.int32)
        mi = me.attributes.get("material_index")
        if mi is not None and mi.domain == "FACE" and len(me.polygons):
            face_mat = np.empty(len(me.polygons), np.int32)
            mi.data.foreach_get("value", face_mat)
            self.tri_material = face_mat[polys]
        else:
            self.tri_material = np.zeros(nt, np.int32)

    @property
    def n_tris(self):
        return len(self.tris)

    def corner_normals(self):
        """(corners, 3) the mesh's corner normals (object space): the vertex normal on
        smooth faces, the face normal on flat ones and across sharp edges, custom normals
        included -- the normals Cycles shades with.  None when the mesh has none."""
        me, nl = self.me, self.n_corners
        out = np.empty(nl * 3, np.float32)
        cn = getattr(me, "corner_normals", None)          # Blender 4.1+
        try:
            if cn is not None and len(cn) == nl:
                cn.foreach_get("vector", out)
            else:  # pragma: no cover - older Blender
                if hasattr(me, "calc_normals_split"):
                    me.calc_normals_split()
                me.loops.foreach_get("normal", out)
        except (RuntimeError, AttributeError):  # pragma: no cover
            return None
        return out.reshape(nl, 3).astype(np.float64)

    def uv_corners(self, name):
        """(T, 3, 2) UV per triangle corner, or None when the mesh has no such UV map."""
        if name not in self._uv:
            layers = self.me.uv_layers
            if not name:
                layer = next((u for u in layers if u.active_render), None) or layers.active
            else:
                layer = layers.get(name)
            if layer is None:
                self._uv[name] = None
            else:
                buf = np.empty(self.n_corners * 2, np.float32)
                layer.uv.foreach_get("vector", buf)
                uv = buf.reshape(-1, 2).astype(np.float64)
                bad = ~np.isfinite(uv)
                if bad.any():             # (a broken import): some texel, never NaN colors
                    uv[bad] = 0.0
                    self.broken_uv.append(layer.name)
                self._uv[name] = uv[self.loops]
        return self._uv[name]

    def uv_points(self, name):
        """(T, 3, 2) UVs of 3 points inside each triangle (barycentric (2/3, 1/6, 1/6) and
        its turns: with equal weights, the mean of a texture over the triangle is exact
        where the texture is quadratic), or None when the mesh has no such UV map."""
        uv = self.uv_corners(name)
        if uv is None:
            return None
        return np.einsum("pk,tkc->tpc", _INNER_POINTS, uv)

    def attribute_colors(self, name, exclude="", corners=False):
        """(T, 3) mean linear color of a color attribute over each triangle's corners, or
        with ``corners`` (T, 3, 3), the color at each corner.

        ``name`` "" means the render color attribute (never ``exclude``, the bake target:
        the bake must not read its own output back as albedo). None when absent.
        """
        key = (name, exclude)
        if key not in self._colors:
            ca = self.me.color_attributes
            attr = None
            if name:
                attr = ca.get(name)
            else:
                idx = ca.render_color_index
                if 0 <= idx < len(ca) and ca[idx].name != exclude:
                    attr = ca[idx]
                else:
                    attr = next((a for a in ca if a.name != exclude), None)
            if attr is None or attr.domain not in ("POINT", "CORNER"):
                self._colors[key] = None
            else:
                n = len(attr.data)
                buf = np.empty(n * 4, np.float32)
                attr.data.foreach_get("color", buf)
                col = buf.reshape(n, 4)[:, :3].astype(np.float64)
                self._colors[key] = col[self.tris if attr.domain == "POINT" else self.loops]
        per_corner = self._colors[key]
        if per_corner is None or corners:
            return per_corner
        return per_corner.mean(axis=1)


def _object_settings(ob):
    """(mode, settings or None) of an original object (Object.radiosity when registered)."""
    st = getattr(ob, "radiosity", None)
    if st is None:
        return "INCLUDE", None
    return st.mode, st


def _stricter(a, b):
    order = {"INCLUDE": 0, "OCCLUDER": 1, "EXCLUDE": 2}
    return a if order[a] >= order[b] else b


class _HitTerms:
    """Material expressions at ray hits, NumPy only: groups of triangles (one material
    slot on one mesh) with their resolved expressions (:meth:`_Sampler.resolve`)."""

    def __init__(self, n_tris):
        self.group = np.full(n_tris, -1, np.int64)
        self.local = np.zeros(n_tris, np.int64)
        self.exprs = []

    def add(self, tris, expr):
        self.group[tris] = len(self.exprs)
        self.local[tris] = np.arange(len(tris))
        self.exprs.append(expr)

    def _groups(self, tri, u, v):
        """(group, rows of the query, the samplers there) for each group the points
        (1-u-v, u, v) of triangles ``tri`` fall in."""
        w = np.column_stack([1.0 - np.asarray(u, np.float64) - v, u, v])
        g_of = self.group[tri]
        order = np.argsort(g_of, kind="stable")
        gs, first = np.unique(g_of[order], return_index=True)
        bounds = np.r_[first, len(order)]
        for g, a, b in zip(gs, bounds[:-1], bounds[1:]):
            if g >= 0:
                m = order[a:b]
                yield g, m, _hit_sampler(w[m], self.local[tri[m]], closest=self.closest)


class _HitAlpha(_HitTerms):
    """The alpha of alpha-tested triangles at ray hits (``AlphaCutout.lookup``)."""
    closest = False                       # (bilinear, as Cycles: a cut-out's edge)

    def lookup(self, tri, u, v):
        tri = np.asarray(tri, np.int64)
        out = np.ones(len(tri))
        for g, m, (sample, sample_alpha) in self._groups(tri, u, v):
            out[m] = evaluate_scalar(self.exprs[g], len(m), sample, sample_alpha)
        return np.clip(out, 0.0, 1.0)


class _HitReflectance(_HitTerms):
    """The reflectance at ray hits on the big textured faces (``ReflectanceGrid.lookup``),
    as Cycles reads the texels where a ray lands: the groups' term lists (resolved with
    ``rgb``: 8-bit images kept as bytes, a 1024 x 1024 texture 3 MB, not 25)."""
    closest = True

    def lookup(self, tri, u, v):
        """(n, 3) the reflectance at the points (1-u-v, u, v) of triangles ``tri`` (1 off
        the groups)."""
        tri = np.asarray(tri, np.int64)
        out = np.ones((len(tri), 3))
        for g, m, (sample, _alpha) in self._groups(tri, u, v):
            out[m] = np.clip(evaluate(self.exprs[g], len(m), sample), 0.0, 1.0)
        return out


def _hit_sampler(wm, loc, closest=True):
    """(``sample(source)``, ``sample_alpha(source)``) for resolved sources
    (:meth:`_Sampler.resolve`) at the points of barycentric weights ``wm`` (n, 3) of the
    group's triangles ``loc``; each source and UV
    map read once (a Principled BSDF's Metallic and Roughness are two channels of one
    image).  ``closest``: the texel under each point, not the bilinear blend of four (a
    ray hit anywhere in a texel reads it: the same mean over the hits, a quarter of the
    reads)."""
    n = len(wm)
    seen, uvs, bsdfs = {}, {}, {}

    def at_uv(src):
        uv = src[4]
        if uv is None:
            return None
        if id(uv) not in uvs:
            uvs[id(uv)] = (1.0 - wm[:, 1:].sum(axis=1))[:, None] * uv[loc, 0] + \
                wm[:, 1:2] * uv[loc, 1] + wm[:, 2:3] * uv[loc, 2]
        return uvs[id(uv)]

    def sample_alpha(src):
        alpha = src[3]
        if alpha is None:
            return np.ones(n)
        uv = at_uv(src)
        if uv is None:
            return np.full(n, float(alpha.mean()))
        return sample_image(alpha, uv, src[5], src[6])[:, 0]

    def sample(src):
        key = id(src)
        if key not in seen:
            seen[key] = _sample(src)
        return seen[key]

    def _sample(src):
        if src[0] == "PRINCIPLED":
            return _principled_share(src, n, sample, sample_alpha, bsdfs)
        if src[0] == "HIT_IMAGE":
            _, pix, mean, _alpha, _uv, interp, ext = src
            if pix is None:
                return np.ones((n, 3))
            uv = at_uv(src)
            if uv is None:
                return np.broadcast_to(mean, (n, 3))
            img, srgb = pix
            interp = "Closest" if closest else interp
            if img.dtype == np.uint8:                     # (as stored: bytes / 255)
                val = sample_image(img, uv, interp, ext) * (1.0 / 255.0)
                return srgb_to_linear(np.clip(val, 0.0, 1.0)) if srgb else val
            return sample_image(img, uv, interp, ext, srgb=srgb)
        col = src[1]
        return np.ones((n, 3)) if col is None else np.einsum("nk,nkc->nc", wm, col[loc])
    return sample, sample_alpha


class _MaterialTable:
    """Interprets each material once; hands out global ids for PatchScene.material_index."""

    def __init__(self):
        self.infos = {}          # key -> (id, MaterialInfo)
        self.names = ["(no material)"]
        self.default = _materials.default_material()
        self.not_understood = []
        self.unread = []         # "material: node: input" not read (their own value used)

    def get(self, material):
        if material is None:
            return 0, self.default
        orig = material.original or material
        key = orig.as_pointer()
        if key not in self.infos:
            info = _materials.interpret(orig)
            if not info.understood:
                self.not_understood.append(orig.name)
            self.unread.extend(f"'{orig.name}' ({u})" for u in info.unread)
            self.infos[key] = (len(self.names), info)
            self.names.append(orig.name)
        return self.infos[key]


class _Sampler:
    """Samples material sources (image textures, color attributes) on a triangle subset."""

    def __init__(self, exclude_attribute, warnings):
        self.exclude = exclude_attribute
        self.warnings = warnings
        self._pixels = {}
        self._means = {}
        self._sat = {}

    def pixels(self, image):
        """(pixels as stored, whether they are 8-bit sRGB), and the linear mean color."""
        key = (image.original or image).as_pointer()
        if key not in self._pixels:
            got = _materials.image_pixels(image, as_stored=True)
            if got is None:
                self.warnings.append(f"image '{image.name}' has no pixels (missing file?): "
                                     "textured faces use white")
                self._pixels[key], self._means[key] = None, None
            else:
                pix, srgb = got
                self._pixels[key] = got
                self._means[key] = (srgb_mean_linear(pix.reshape(-1, 3)) if srgb
                                    else pix.reshape(-1, 3).mean(axis=0))
        return self._pixels[key], self._means[key]

    def alpha(self, image):
        """(h, w, 1) alpha values of an image as stored (1 without an alpha channel), or None."""
        key = ("alpha", (image.original or image).as_pointer())
        if key not in self._pixels:
            self._pixels[key] = _materials.image_alpha(image)
        return self._pixels[key]

    def compact_pixels(self, image):
        """:meth:`pixels`, 8-bit images as bytes (uint8, the stored value x 255) to keep
        past the export; float images as float32."""
        key = ("compact", (image.original or image).as_pointer())
        if key not in self._pixels:
            (got, mean) = self.pixels(image)
            if got is not None:
                pix, srgb = got
                pix = (np.rint(np.clip(pix, 0.0, 1.0) * 255.0).astype(np.uint8)
                       if not image.is_float else pix.astype(np.float32))
                got = (pix, srgb)
            self._pixels[key] = (got, mean)
        return self._pixels[key]

    def resolve(self, expr, mesh: _MeshData, tri_sel, mirrored, rgb=False):
        """A scalar expression (with ``rgb``, a term list; its images compact,
        :meth:`compact_pixels`) with its image and attribute sources replaced by arrays
        (pixels; UVs / colors at the corners of the ``tri_sel`` triangles, in the
        PatchScene's corner order): evaluated later, without bpy, at ray hits."""
        order = [0, 2, 1] if mirrored else [0, 1, 2]
        done, uvs = {}, {}              # (one array per image and per UV map: read once)

        def source(src):
            if src[0] == "PRINCIPLED":
                if id(src[2]) not in done:
                    done[id(src[2])] = (src[2], tuple(walk(e) for e in src[2]))
                return ("PRINCIPLED", src[1], done[id(src[2])][1])
            if src[0] == "IMAGE":
                _, image, uvname, interp, ext = src
                key = ((image.original or image).as_pointer(), uvname, interp, ext)
                if key not in done:
                    pix, mean = self.compact_pixels(image) if rgb else self.pixels(image)
                    alpha = None if rgb else self.alpha(image)
                    if uvname not in uvs:
                        uv = mesh.uv_corners(uvname)
                        uvs[uvname] = None if uv is None else uv[tri_sel][:, order]
                    done[key] = ("HIT_IMAGE", pix, mean, alpha, uvs[uvname], interp, ext)
                return done[key]
            col = mesh.attribute_colors(src[1], self.exclude, corners=True)
            return ("HIT_ATTR", None if col is None else col[tri_sel][:, order])

        def terms(ts):
            return [(c, tuple(source(x) for x in srcs)) for c, srcs in ts]

        def walk(e):
            kind = e[0]
            if kind == "CONST":
                return e
            if kind == "ALPHA":
                return ("ALPHA", source(e[1]))
            if kind == "CHAN":
                return ("CHAN", terms(e[1]), e[2])
            return ("MATH", e[1], walk(e[2]), walk(e[3]), e[4])
        return terms(expr) if rgb else walk(expr)

    def bind(self, mesh: _MeshData, tri_sel, corners=False):
        """``sample(source)``: (n, 3) values per selected triangle, or with ``corners``
        (3n, 3) per corner (corner k of triangle i at row 3i + k)."""
        n = len(tri_sel) * (3 if corners else 1)
        # A Principled BSDF's sources (transport, gloss, display, its lobe's three) read
        # its textured inputs once for these triangles.
        memo = {}

        def sample_alpha(src):
            _, image, uvname, interp, ext = src
            alpha = self.alpha(image)
            if alpha is None:
                return np.ones(n)
            uv = mesh.uv_corners(uvname) if corners else mesh.uv_points(uvname)
            if uv is None:
                return np.full(n, float(alpha.mean()))
            val = sample_image(alpha, uv[tri_sel].reshape(-1, 2), interp, ext)[:, 0]
            return val if corners else val.reshape(-1, 3).mean(axis=1)

        def sample(src):
            if src[0] == "PRINCIPLED":
                return _principled_share(src, n, sample, sample_alpha, memo)
            if src[0] == "IMAGE":
                _, image, uvname, interp, ext = src
                pix, mean = self.pixels(image)
                if pix is None:
                    return np.ones((n, 3))
                uv = mesh.uv_corners(uvname) if corners else mesh.uv_points(uvname)
                if uv is None:
                    return np.broadcast_to(mean, (n, 3))
                val = sample_image(pix[0], uv[tri_sel].reshape(-1, 2), interp, ext,
                                              srgb=pix[1])
                # Per corner, or the mean over each triangle (for the light it reflects).
                return val if corners else val.reshape(-1, 3, 3).mean(axis=1)
            _, name = src
            col = mesh.attribute_colors(name, self.exclude, corners=corners)
            if col is None:
                msg = (f"mesh '{mesh.name}' has no color attribute "
                       f"{repr(name) if name else '(render color)'}: using white")
                if msg not in self.warnings:
                    self.warnings.append(msg)
                return np.ones((n, 3))
            return col[tri_sel].reshape(n, 3)
        return sample

    def summed_area(self, image, alpha=False):
        """The image's (linear) :func:`core.textures.summed_area` table, or None; the last
        few kept."""
        key = ("sat", alpha, (image.original or image).as_pointer())
        if key not in self._sat:
            if alpha:
                a = self.alpha(image)
                sat = None if a is None else _textures.summed_area(a, step=GRID_TEXEL_STEP)
            else:
                pix, _mean = self.pixels(image)
                sat = None if pix is None else _textures.summed_area(pix[0], srgb=pix[1], step=GRID_TEXEL_STEP)
            if len(self._sat) >= 4:
                self._sat.pop(next(iter(self._sat)))
            self._sat[key] = sat
        return self._sat[key]

    def bind_cells(self, mesh: _MeshData, tri_sel, C):
        """``sample(source)``: (K n, 3) the mean of each source over the K sub-triangles
        ``C`` ((K, 3, 3) the barycentric weights of their corners, mesh corner order) of
        every selected triangle (cell k of triangle i at row K i + k): an image's texels
        over the cell's UV box (summed-area tables), a color attribute at its centroid."""
        K = len(C)
        n = len(tri_sel) * K
        P = C.mean(axis=1)

        def boxes(uvname):
            uv = mesh.uv_corners(uvname)
            if uv is None:
                return None, None
            uvc = np.matmul(C[None], uv[tri_sel][:, None]).reshape(n, 3, 2)     # (n, 3 corners, 2)
            # Huge UVs (broken meshes; NaN and inf are 0 already, _MeshData.uv_corners)
            # read some texel, never garbage indices.
            uvc = np.clip(uvc, -1e6, 1e6)
            a, b, c = uvc[:, 0], uvc[:, 1], uvc[:, 2]
            return np.minimum(np.minimum(a, b), c), np.maximum(np.maximum(a, b), c)

        def sample_alpha(src):
            _, image, uvname, _interp, ext = src
            sat = self.summed_area(image, alpha=True)
            if sat is None:
                return np.ones(n)
            lo, hi = boxes(uvname)
            if lo is None:
                return np.full(n, float(self.alpha(image).mean()))
            return _textures.box_mean(sat, lo, hi, ext)[:, 0]

        def sample(src):
            if src[0] == "PRINCIPLED":
                return _principled_share(src, n, sample, sample_alpha)
            if src[0] == "IMAGE":
                _, image, uvname, _interp, ext = src
                pix, mean = self.pixels(image)
                if pix is None:
                    return np.ones((n, 3))
                lo, hi = boxes(uvname)
                if lo is None:
                    return np.broadcast_to(mean, (n, 3))
                return _textures.box_mean(self.summed_area(image), lo, hi, ext)
            col = mesh.attribute_colors(src[1], self.exclude, corners=True)
            if col is None:
                return np.ones((n, 3))
            return np.einsum("pk,tkc->tpc", P, col[tri_sel]).reshape(-1, 3)
        sample.alpha = sample_alpha
        return sample


#: Texture detail inside the faces (core.textures.ReflectanceGrid): each textured face's
#: mean reflectance over each of its GRID_SPLIT**2 sub-triangles (the texels under its UV
#: box, from summed-area tables; one texel, a point sample's brick or mortar line, would
#: bias every near hit that lands in the cell), read where a gather ray lands beside
#: its point.  4: 16 values a face.  Only faces longer than 1 / GRID_MIN_FRACTION of the
#: scene's size (the diagonal of its bounds) take one: a small face's texture varies too
#: little across it for its mean to mislead (Sponza: 22k of its 262k triangles).
GRID_SPLIT = 4
GRID_MIN_FRACTION = 100.0
#: ... and a gather ray that lands near its point on such a face reads the texels where it
#: lands (``ReflectanceGrid.lookup``), as Cycles does: a wall's top beside a big roof
#: face sees a strip a few centimetres wide along the roof's edge, finer than any cell
#: (Sponza: the wall tops 2-3x off Cycles' indirect light with the cells' means).
HIT_TEXELS = True
#: ... over blocks of GRID_TEXEL_STEP x GRID_TEXEL_STEP texels (a big face's cells cover
#: many; Sponza's 1024 x 1024 images: 256 x 256 tables, 1/16 of the work).
GRID_TEXEL_STEP = 4


def _principled_share(src, n, sample, sample_alpha, memo=None):
    """(n, 3) a Principled BSDF's share of its base color (a PRINCIPLED source), from its
    textured inputs read by ``sample`` / ``sample_alpha``.  ``memo`` (dict): the inputs'
    values and the layers' lookups kept for the BSDF's other sources at the same points
    (its reflectance is transport x base + gloss: two sources, one BSDF)."""
    _, which, exprs = src
    if memo is None:
        memo = {}
    if id(exprs) not in memo:
        memo[id(exprs)] = ([evaluate_scalar(e, n, sample, sample_alpha) for e in exprs], {})
    vals, layers = memo[id(exprs)]
    return np.repeat(_principled.factor_array(which, vals, layers)[:, None], 3, axis=1)


def _is_editable(ob):
    """False for objects or meshes linked from a library (read-only here)."""
    data = ob.data
    if data is None or ob.library is not None or data.library is not None:
        return False
    return bool(getattr(data, "is_editable", True))


def export_scene(depsgraph, *, view_layer=None, selected_only=False, attribute_name="Radiosity",
                 two_sided_emission=True, two_sided=True, light_only=False):
    """Export the visible mesh-like objects of an evaluated depsgraph.

    ``light_only``: the baked colors show the light arriving, as on a white surface
    (display reflectance 1; the writeback leaves out the emission).

    Returns ``(PatchScene, ExportMap)``.  ``selected_only``: only selected objects receive
    colors; the rest of the scene still casts and reflects light.  Raises ValueError when
    there is no mesh geometry at all.
    """
    ex = _Exporter(view_layer or depsgraph.view_layer, attribute_name, selected_only, light_only)
    for item in ex.instances(depsgraph):
        ex.add(*item)
    ex.check_objects()
    return ex.finish(depsgraph, two_sided_emission, two_sided)


class _Exporter:
    """:func:`export_scene`'s state: the objects read so far, their arrays (one entry per
    object or instance, concatenated by :meth:`finish`) and the warnings."""

    def __init__(self, view_layer, attribute_name, selected_only, light_only):
        self.view_layer, self.selected_only, self.light_only = view_layer, selected_only, light_only
        self.warnings = []
        self.vis = Visibility(view_layer)
        self.mats = _MaterialTable()
        self.sampler = _Sampler(attribute_name, self.warnings)
        self.cache = {}
        self.objects = []
        self.parts = {k: [] for k in ("verts", "tris", "rho", "lobe", "metal", "le", "mid", "rec", "rhod",
                                      "tri_obj", "poly", "loops", "cn")}
        self.alpha = []             # (global triangles, resolved alpha expression)
        self.alpha_refl = []        # (global triangles, resolved reflectance) of textured cut-outs
        self._cutout_refl = []      # (the current mesh's, until its overrides are known)
        # textured slots for the ReflectanceGrid: (mesh data, triangles, material, mirrored,
        # first global triangle, longest edges)
        self.grid = []
        self.n_verts = self.n_tris = 0
        self.faceless = []          # mesh objects without faces (only vertices or edges)
        self.ray_vis_off = []       # objects with Cycles' Shadow or Diffuse ray visibility off

    @staticmethod
    def _own_meshes(depsgraph):
        """Curves, text and metaballs also come back as an instance of their own evaluated
        mesh (parent: the object itself): read that one only, or their faces would count
        twice.  The pointers of those objects."""
        own_mesh = set()
        for inst in depsgraph.object_instances:
            if inst.is_instance and inst.parent is not None and inst.object.type == "MESH":
                p = inst.parent.original
                if p.type != "MESH" and p.type in MESHLIKE and inst.object.original == p:
                    own_mesh.add(p.as_pointer())
        return own_mesh

    def instances(self, depsgraph):
        """Yields (instance, evaluated object, original, instancer or None, is an instance,
        mode, object settings) for each object or instance a render would show and the
        bake takes."""
        own_mesh = self._own_meshes(depsgraph)
        view_layer, vis = self.view_layer, self.vis
        for inst in depsgraph.object_instances:
            ob_eval = inst.object
            if ob_eval.type not in MESHLIKE:
                continue
            is_inst = bool(inst.is_instance)
            orig = ob_eval.original
            parent = inst.parent.original if is_inst and inst.parent is not None else None
            if not is_inst and orig.as_pointer() in own_mesh:
                continue                                  # its mesh comes as its own instance
            if is_inst and parent is not None and parent == orig and orig.as_pointer() in own_mesh:
                is_inst, parent = False, None             # not an instance: the object's own mesh
            mode, st = _object_settings(orig)
            if parent is not None:
                pmode, _ = _object_settings(parent)
                mode = _stricter(mode, pmode)
                if not parent.visible_get(view_layer=view_layer):
                    continue
            elif not inst.show_self or not orig.visible_get(view_layer=view_layer):
                continue
            if mode == "EXCLUDE":
                continue
            # As a render would show it (its instancer too, for an instance).
            if is_inst:
                if (parent is not None and not vis.take(parent, instancer=True)) \
                        or not vis.renders(orig, instanced=True):
                    continue
            elif not vis.take(orig):
                continue
            if not (getattr(orig, "visible_shadow", True) and getattr(orig, "visible_diffuse", True)) \
                    and orig.name not in self.ray_vis_off:
                self.ray_vis_off.append(orig.name)
            yield inst, ob_eval, orig, parent, is_inst, mode, st

    def add(self, inst, ob_eval, orig, parent, is_inst, mode, st):
        """Read the evaluated mesh (once per shared mesh) and add its triangles."""
        temp = None
        if ob_eval.type == "MESH":
            me = ob_eval.data
            key = me.as_pointer()
            md = self.cache.get(key)
            if md is None:
                md = self.cache[key] = _MeshData(me)
        else:
            try:
                temp = ob_eval.to_mesh()
            except RuntimeError:
                temp = None
            if temp is None:
                return
            md = _MeshData(temp)
        try:
            if md.n_tris == 0:
                if not is_inst and ob_eval.type == "MESH" and orig.name not in self.faceless:
                    self.faceless.append(orig.name)
                return
            self._add_mesh(md, inst, ob_eval, orig, parent, is_inst, mode, st)
        finally:
            if temp is not None:
                ob_eval.to_mesh_clear()

    def _add_mesh(self, md, inst, ob_eval, orig, parent, is_inst, mode, st):
        M = np.array(inst.matrix_world, np.float64)
        wpos = md.positions @ M[:3, :3].T + M[:3, 3]
        if not np.isfinite(wpos).all():
            bad = int(np.count_nonzero(~np.isfinite(wpos).all(axis=1)))
            raise ValueError(f"object '{orig.name}' has {bad} vertices at NaN or infinite "
                             "coordinates (or an infinite transform): fix them, or set the "
                             "object to Exclude in the Radiosity panel")
        tri_v = md.tris
        loops = md.loops
        mirrored = np.linalg.det(M[:3, :3]) < 0
        if mirrored:                      # keep normals pointing outward
            tri_v = tri_v[:, [0, 2, 1]]
            loops = loops[:, [0, 2, 1]]
        nt = md.n_tris
        rho, rho_d, le, mid, textured, grid, lobe, metal = self._slot_colors(md, ob_eval, mirrored)
        receives = mode == "INCLUDE"
        rho_d = _shown_colors(rho, rho_d, le, textured, st, self.light_only, receives, mirrored)
        if not receives or (st is not None and st.override_reflectance):
            lobe[:] = 0.0                 # (an occluder reflects nothing; an override is diffuse)
            metal[:] = 0.0
        else:                             # (their textures' own colors: see _cutout_means)
            self.alpha_refl.extend(self._cutout_refl)
        self._cutout_refl = []
        if receives and not (st is not None and st.override_reflectance):
            if ob_eval.type == "MESH" and grid:           # (md stays in the mesh cache)
                tv = wpos[tri_v]
                size = np.linalg.norm(tv - np.roll(tv, 1, axis=1), axis=2).max(axis=1)
                self.grid.extend((md, sel, info, mirrored, self.n_tris, size[sel]) for sel, info in grid)
        entry = self._entry(orig, parent, is_inst, mode, md)
        self.objects.append(entry)
        p = self.parts
        p["verts"].append(wpos)
        p["tris"].append(tri_v.astype(np.int64) + self.n_verts)
        p["rho"].append(rho)
        p["lobe"].append(lobe)
        p["metal"].append(metal)
        p["rhod"].append(rho_d)
        p["le"].append(le)
        p["mid"].append(mid)
        p["rec"].append(np.full(nt, receives))
        p["tri_obj"].append(np.full(nt, len(self.objects) - 1, np.int32))
        p["poly"].append(md.polys)
        p["loops"].append(loops)
        p["cn"].append(_world_corner_normals(md, loops, M, nt))
        self.n_verts += md.n_verts
        self.n_tris += nt

    def _slot_colors(self, md, ob_eval, mirrored):
        """Per triangle: reflectance, display reflectance, emission, material index, and
        the (triangles, colors per corner) of textured slots.  A loop over material
        slots, not faces."""
        nt = md.n_tris
        slots = [s.material for s in ob_eval.material_slots]
        if not slots and ob_eval.type == "MESH":
            slots = list(ob_eval.data.materials)
        rho = np.empty((nt, 3))
        rho_d = np.empty((nt, 3))
        le = np.empty((nt, 3))
        lobe = np.zeros((nt, 3))
        metal = np.zeros((nt, 3))
        mid = np.zeros(nt, np.int64)
        textured = []
        grid = []
        if not slots:
            slot_of_tri = np.zeros(nt, np.int64)
            slots = [None]
        else:
            slot_of_tri = np.clip(md.tri_material, 0, len(slots) - 1)
        for s, mat in enumerate(slots):
            sel = np.flatnonzero(slot_of_tri == s) if len(slots) > 1 else np.arange(nt)
            if len(sel) == 0:
                continue
            gid, info = self.mats.get(mat)
            sample = self.sampler.bind(md, sel)
            rho[sel] = evaluate(info.reflectance, len(sel), sample)
            rho_d[sel] = (rho[sel] if info.display is None
                          else evaluate(info.display, len(sel), sample))
            shown = info.reflectance if info.display is None else info.display
            if any(srcs for _, srcs in shown):
                # Textures and color attributes: the baked colors read them at each
                # corner, as Cycles' bake reads them at each vertex.
                textured.append((sel, evaluate(
                    shown, 3 * len(sel), self.sampler.bind(md, sel, corners=True)).reshape(-1, 3, 3)))
            le[sel] = evaluate(info.emission, len(sel), sample)
            if info.lobe or info.metal:
                # (w, (w + m) x roughness, w x F0) and m -> (w, roughness, F0).  (A smooth
                # metal's first list is all zeros, pruned away.)
                lb = evaluate(info.lobe, len(sel), sample)
                w = lb[:, 0]
                m = evaluate(info.lobe2, len(sel), sample)[:, 0] if info.lobe2 else 0.0
                lobe[sel, 0] = w
                lobe[sel, 1] = lb[:, 1] / np.maximum(w + m, 1e-12)
                lobe[sel, 2] = lb[:, 2] / np.maximum(w, 1e-12)
                if info.metal:
                    metal[sel] = evaluate(info.metal, len(sel), sample)
            mid[sel] = gid
            if GRID_SPLIT > 1 and any(srcs for _, srcs in info.reflectance):
                grid.append((sel, info))
            if info.alpha is not None:
                self.alpha.append((sel + self.n_tris, self.sampler.resolve(info.alpha, md, sel, mirrored)))
                if any(srcs for _, srcs in info.reflectance):
                    self._cutout_refl.append((sel + self.n_tris, self.sampler.resolve(
                        info.reflectance, md, sel, mirrored, rgb=True)))
        return rho, rho_d, le, mid, textured, grid, lobe, metal

    def _cutout_means(self, scene, alpha_at, k=6):
        """(T,3) ``scene.reflectance`` with the textured cut-outs' faces reflecting the mean
        over the part of them that is there: texels and alpha read at k x k points spread
        over each (grid_points, as AlphaCutout.coverage), weighted by the alpha.  The clear texels'
        colors are never seen (a foliage texture's background is often white or black;
        two of Sponza's three cut-out textures are 1.5-2.3x as bright in a channel there):
        a wall beside a sunlit leaf quad whose clear texels are white baked 3.7x Cycles."""
        hits = _HitReflectance(self.n_tris)
        for t, expr in self.alpha_refl:
            hits.add(t, expr)
        tris = np.concatenate([t for t, _ in self.alpha_refl])
        P = _textures.grid_points(k)
        u, v, m = P[:, 1], P[:, 2], len(P)
        rho = scene.reflectance.copy()               # (a new array: none shares it)
        for a in range(0, len(tris), 1024):          # (36k points a call: ~90 MB at most)
            t = tris[a:a + 1024]
            tt, uu, vv = np.repeat(t, m), np.tile(u, len(t)), np.tile(v, len(t))
            al = np.clip(np.nan_to_num(alpha_at(tt, uu, vv)), 0.0, 1.0).reshape(len(t), m)
            c = np.nan_to_num(hits.lookup(tt, uu, vv)).reshape(len(t), m, 3)
            rho[t] = np.clip(_textures.alpha_weighted_mean(al, c, rho[t]), 0.0, 1.0)
        return rho

    def _reflectance_grid(self, scene):
        """The ReflectanceGrid of the textured faces larger than 1 / GRID_MIN_FRACTION of
        the scene's size (None if there are none)."""
        if not self.grid or GRID_SPLIT < 2:
            return None
        v = scene.vertices
        diag = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0))) if len(v) else 0.0
        tris, ratios = [], []
        hits = _HitReflectance(self.n_tris) if HIT_TEXELS else None
        for md, sel, info, mirrored, start, size in self.grid:
            big = sel[size > diag / GRID_MIN_FRACTION]
            if len(big):
                tris.append(big + start)
                ratios.append(self._grid(info, md, big, mirrored))
                if hits is not None:
                    hits.add(big + start, self.sampler.resolve(info.reflectance, md, big, mirrored, rgb=True))
        if not tris:
            return None
        tris = np.concatenate(tris)
        grid = _textures.ReflectanceGrid(self.n_tris, tris, np.concatenate([r for r, _ in ratios]), GRID_SPLIT)
        # These faces reflect the mean of their texture over all of them (the cells' box
        # means), not at 3 points inside (a thin bright strip along an edge: missed).
        means = np.concatenate([m for _, m in ratios])
        ok = np.isfinite(means).all(axis=1)
        rho = scene.reflectance.copy()               # (a new array: none shares it)
        rho[tris[ok]] = np.clip(means[ok], 0.0, 1.0)
        scene.reflectance = rho
        if hits is not None:
            grid.lookup = hits.lookup
        return grid

    def _grid(self, info, md, sel, mirrored):
        """((len(sel), K, 3) float32, (len(sel), 3)): each triangle's reflectance over the
        cells of its grid (the PatchScene's corner order) over its mean over them (1 where
        that is 0), and that mean (NaN where a cell is not finite)."""
        C = _textures.grid_cell_corners(GRID_SPLIT)
        if mirrored:                      # the PatchScene's corners 1 and 2 are the mesh's 2 and 1
            C = C[:, :, [0, 2, 1]]
        K = len(C)
        out = np.empty((len(sel), K, 3), np.float32)
        means = np.full((len(sel), 3), np.nan)
        for a in range(0, len(sel), 32768):
            part = sel[a:a + 32768]
            sample = self.sampler.bind_cells(md, part, C)
            g = np.asarray(evaluate(info.reflectance, K * len(part), sample),
                           np.float64).reshape(len(part), K, 3)
            ok = np.isfinite(g).all(axis=(1, 2))          # (a face with a NaN keeps its mean)
            g = np.clip(np.nan_to_num(g), 0.0, 1.0)
            mean = g.mean(axis=1, keepdims=True)
            if info.alpha is not None:
                # Cut-outs: the mean over the cells weighted by the part of each that is
                # there (the cells' ratios to it; the face's mean: _cutout_means).
                al = np.clip(np.nan_to_num(evaluate_scalar(info.alpha, K * len(part), sample, sample.alpha)),
                             0.0, 1.0).reshape(len(part), K)
                mean = _textures.alpha_weighted_mean(al, g, mean[:, 0])[:, None]
            r = np.where(mean > 1e-6, g / np.maximum(mean, 1e-6), 1.0)
            r[~ok] = 1.0
            out[a:a + 32768] = r
            means[a:a + 32768][ok] = mean[ok, 0]
        return out, means

    def _entry(self, orig, parent, is_inst, mode, md):
        if is_inst:
            name = parent.name if parent is not None else orig.name
            label = f"{name} (instance of {orig.name})"
            mesh_name = ""
        else:
            name = label = orig.name
            mesh_name = orig.data.name if orig.type == "MESH" and orig.data is not None else ""
        entry = ExportedObject(name=name, label=label, mesh=mesh_name, instance=is_inst, mode=mode,
                               tri_start=self.n_tris, tri_stop=self.n_tris + md.n_tris,
                               vert_start=self.n_verts, vert_stop=self.n_verts + md.n_verts,
                               corners=md.n_corners)
        if not is_inst:
            _decide_write(entry, orig, self.selected_only, self.view_layer)
        return entry

    def check_objects(self):
        """The warnings about what was left out, not understood or not baked; raises when
        there is nothing to bake."""
        warnings, vis, mats = self.warnings, self.vis, self.mats
        warnings.extend(vis.warnings(MESHLIKE))
        if self.faceless:
            warnings.append("left out, no faces (only vertices or edges, or empty): "
                            + ", ".join(self.faceless))
        if self.ray_vis_off:
            warnings.append("Shadow or Diffuse ray visibility (Object > Visibility) is not "
                            "followed: these still cast shadows and reflect light: "
                            + ", ".join(self.ray_vis_off))
        if not self.objects:
            raise ValueError("no mesh objects to bake: the view layer has no visible, included "
                             "mesh geometry" + "".join(f" ({w})" for w in vis.warnings(MESHLIKE)))
        broken = sorted({f"'{md.name}' ({', '.join(md.broken_uv)})" for md in self.cache.values() if md.broken_uv})
        if broken:
            warnings.append("UV maps with NaN or infinite coordinates, read as 0 there (fix or "
                            "re-unwrap them): " + ", ".join(broken))
        _dedupe_shared_meshes(self.objects, warnings)
        if mats.not_understood:
            warnings.insert(0, "materials not understood, using their viewport color: "
                            + ", ".join(sorted(set(mats.not_understood))))
        if mats.unread:
            warnings.insert(0, "material inputs driven by nodes the bake does not read (their own "
                            "values used): " + ", ".join(mats.unread))
        _warn_skipped(self.objects, warnings)

    def finish(self, depsgraph, two_sided_emission, two_sided):
        """(PatchScene, ExportMap) with the scene's lights and sky."""
        warnings, p = self.warnings, self.parts
        lights = _lights.export_lights(depsgraph, self.view_layer, warnings)
        scene_bl = getattr(depsgraph, "scene", None)
        sky = _lights.world_radiance(scene_bl.world if scene_bl is not None else None, warnings)
        le = np.concatenate(p["le"])
        alpha = None
        if self.alpha:
            hit_alpha = _HitAlpha(self.n_tris)
            for tris_a, expr in self.alpha:
                hit_alpha.add(tris_a, expr)
            alpha = AlphaCutout(hit_alpha.group >= 0, hit_alpha.lookup)
        scene = PatchScene(np.concatenate(p["verts"]), np.concatenate(p["tris"]),
                           np.concatenate(p["rho"]), le,
                           material_index=np.concatenate(p["mid"]), receives=np.concatenate(p["rec"]),
                           lights=lights, sky=sky, two_sided_emission=two_sided_emission,
                           two_sided=two_sided,
                           display_reflectance=_display_reflectance(p["rhod"]), alpha=alpha,
                           corner_normal=np.concatenate(p["cn"]), lobe=np.concatenate(p["lobe"]), metal=np.concatenate(p["metal"]))
        scene.reflectance_grid = self._reflectance_grid(scene)
        # Cycles' Filter Glossy, which its bake's paths see every gloss through (core.gloss).
        cyc = getattr(scene_bl, "cycles", None) if scene_bl is not None else None
        scene.glossy_blur = float(getattr(cyc, "blur_glossy", 1.0)) if cyc is not None else 1.0
        if self.alpha_refl:
            scene.reflectance = self._cutout_means(scene, hit_alpha.lookup)
        scene.corner_weight = _loop_corner_weights(np.concatenate(p["tri_obj"]),
                                                   np.concatenate(p["loops"]), scene.valid)
        emap = ExportMap(objects=self.objects, tri_object=np.concatenate(p["tri_obj"]),
                         tri_polygon=np.concatenate(p["poly"]), tri_loops=np.concatenate(p["loops"]),
                         materials=self.mats.names, warnings=warnings,
                         emissive_triangles=int(np.count_nonzero(le.max(axis=1) > 0)),
                         lights=len(lights), sky=sky)
        return scene, emap


def _loop_corner_weights(tri_obj, loops, valid):
    """(T, 3) 1 for the triangle corner that stands for its face corner (loop) in
    Cycles' vertex bake -- the first valid triangle of the loop (``first triangle wins``
    in Blender's bake_targets_populate_pixels_color_attributes) -- else 0: a quad's
    corner on its diagonal lies in two triangles, and Cycles' vertex value is the mean
    over the face corners of that one triangle's value."""
    T = len(loops)
    w = np.zeros(3 * T)
    ok = np.repeat(np.asarray(valid, bool), 3)
    key = (np.repeat(np.asarray(tri_obj, np.int64), 3) << 32) | np.asarray(loops, np.int64).ravel()
    idx = np.flatnonzero(ok)
    if len(idx):
        _, first = np.unique(key[idx], return_index=True)
        w[idx[first]] = 1.0
    return w.reshape(T, 3)


def _shown_colors(rho, rho_d, le, textured, st, light_only, receives, mirrored):
    """The object's overrides, light-only and occluder rules applied to ``rho``, ``rho_d``
    and ``le`` (in place, clipped); returns the display reflectance to keep: ``rho_d``, or
    (nt,3,3) per corner where a slot is textured."""
    if st is not None and st.override_reflectance:
        rho[:] = np.asarray(st.reflectance, np.float64)
        rho_d[:] = rho
        textured = []
    if light_only:                    # shown as a white surface would show it
        rho_d[:] = 1.0
        textured = []
    if st is not None and st.override_emission:
        le[:] = np.asarray(st.emission, np.float64) * st.emission_strength
    np.clip(rho, 0.0, 1.0, out=rho)
    np.clip(rho_d, 0.0, 1.0, out=rho_d)
    np.maximum(le, 0.0, out=le)
    if not receives:   # occluder only: blocks light, reflects and emits nothing
        rho[:] = 0.0
        rho_d[:] = 0.0
        le[:] = 0.0
        textured = []
    if not textured:
        return rho_d
    rho_dc = np.repeat(rho_d[:, None, :], 3, axis=1)
    for sel, vals in textured:
        rho_dc[sel] = np.clip(vals, 0.0, 1.0)
    if mirrored:                                     # corners as in tri_v
        rho_dc = rho_dc[:, [0, 2, 1]]
    return rho_dc


def _world_corner_normals(md, loops, M, nt):
    """(nt, 3, 3) world-space unit corner normals of the triangles (corners ``loops``),
    or zeros (then the face normal is used) where the mesh has none or the transform
    cannot carry normals (a zero scale)."""
    cn = md.corner_normals()
    M3 = M[:3, :3]
    if cn is None or abs(np.linalg.det(M3)) < 1e-300:
        return np.zeros((nt, 3, 3))
    w = cn[loops.ravel()] @ np.linalg.inv(M3)         # normals: by the inverse transpose
    ln = np.linalg.norm(w, axis=1, keepdims=True)
    w = np.where(ln > 0, w / np.maximum(ln, 1e-300), 0.0)
    w[~np.isfinite(w).all(axis=1)] = 0.0
    return w.reshape(nt, 3, 3)


def _display_reflectance(parts):
    """One (T,3) array, or (T,3,3) per corner if any object's colors show a texture."""
    if all(p.ndim == 2 for p in parts):
        return np.concatenate(parts)
    return np.concatenate([p if p.ndim == 3 else np.repeat(p[:, None, :], 3, axis=1) for p in parts])


def _decide_write(entry, ob, selected_only, view_layer):
    if entry.mode != "INCLUDE":
        entry.skip_reason = "occluder only"
    elif selected_only and not ob.select_get(view_layer=view_layer):
        entry.skip_reason = "not selected"
    elif ob.type != "MESH":
        entry.skip_reason = f"is a {ob.type.lower()} object (convert it to a mesh to bake it)"
    elif not _is_editable(ob):
        entry.skip_reason = "linked from a library (read-only)"
    elif len(ob.data.loops) != entry.corners:
        entry.skip_reason = (f"its modifiers change the face-corner count ({len(ob.data.loops)} -> "
                             f"{entry.corners}); apply them or enable 'Apply Topology Modifiers'")
    else:
        entry.write = True


def _dedupe_shared_meshes(objects, warnings):
    first = {}
    for o in objects:
        if not o.write:
            continue
        if o.mesh in first:
            o.write = False
            o.skip_reason = (f"its mesh '{o.mesh}' is also object '{first[o.mesh]}''s, which is "
                             "baked; make the mesh single-user to bake both")
        else:
            first[o.mesh] = o.name


def _warn_skipped(objects, warnings):
    by_reason = {}
    instancers = []
    for o in objects:
        if o.instance:
            if o.mode == "INCLUDE" and o.name not in instancers:
                instancers.append(o.name)
        elif not o.write and o.skip_reason not in ("occluder only", "not selected"):
            by_reason.setdefault(o.skip_reason, []).append(o.name)
    for reason, names in by_reason.items():
        warnings.append(f"not baked ({reason}): " + ", ".join(names))
    if instancers:
        warnings.append("instances cast and reflect light but receive no colors (to bake "
                        "them, select their instancer and use Object > Apply > Make Instances "
                        "Real): " + ", ".join(instancers))
