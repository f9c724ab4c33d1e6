"""The one bake pipeline: prepare (export) -> solve -> shade -> write.

:func:`bake` runs it synchronously (the operator's ``execute()`` and the CLI call it).
The modal operator runs the same :class:`BakeJob` stages itself: ``prepare()`` and
``finish()`` (write) on the main thread, ``solve()`` and ``shade()`` (bpy-free) on a
worker thread.  Each stage's seconds and rays go to the report's ``phases``.

Errors the user can fix raise :class:`BakeError` with a one-line message, before anything
in the .blend has been changed.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field, fields

import bpy
import numpy as np

from .. import core
from .. import settings as _schema
from ..core.formfactors import MATRIX_MEMORY_LIMIT, matrix_bytes, matrix_fits
from ..core.geometry import _EPS_COORD, TRACEABLE_LIMIT
from . import export as _export
from . import viewport as _viewport
from . import writeback as _writeback

#: The solver and form-factor items of the settings -> the core's names for them.
METHODS = {"PROGRESSIVE": "progressive", "JACOBI": "jacobi", "GAUSS_SEIDEL": "gauss-seidel", "SOR": "sor"}
FORM_FACTORS = {"MONTECARLO": "montecarlo", "HEMICUBE": "hemicube"}
#: What the attribute holds: FULL, the color a diffuse surface shows (albedo x light +
#: emission); LIGHT, the light arriving as a white surface shows it (irradiance / pi,
#: Cycles' Diffuse bake with Color off), to be multiplied by the textures' albedo.
CONTENTS = _schema.BY_NAME["content"].ids
MAX_THREADS = _schema.MAX_THREADS
EXPOSURE_LIMIT = _schema.EXPOSURE_LIMIT


class BakeError(Exception):
    """A bake that can not run; the message says why, in one line."""


class BakeSettings(_schema.values_class()):
    """Everything a bake needs to know, free of bpy: one field per setting of the schema
    (``radiosity_addon.settings.SETTINGS``), which ``Scene.radiosity`` mirrors."""

    @classmethod
    def from_scene(cls, scene, **overrides):
        st = getattr(scene, "radiosity", None)
        values = {}
        if st is not None:
            for f in fields(cls):
                if hasattr(st, f.name):
                    values[f.name] = getattr(st, f.name)
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values)

    def validate(self):
        """The schema's checks, then Blender's: can a mesh hold this attribute name?"""
        try:
            _schema.validate(self)
        except _schema.SettingsError as exc:
            raise BakeError(str(exc)) from None
        try:
            _writeback.check_name(self.attribute_name, self.data_type, self.domain)
        except _writeback.WriteError as exc:
            raise BakeError(str(exc)) from None


@dataclass
class BakeReport:
    patches: int = 0
    back_patches: int = 0         # Two-Sided Surfaces: faces whose back reflects too
    triangles: int = 0
    degenerate: int = 0
    rays: int = 0
    shots: int = 0
    iterations: int = 0
    seconds: float = 0.0          # whole bake
    solve_seconds: float = 0.0
    solve_rays: int = 0
    shade_seconds: float = 0.0    # direct light and final gather at the shading points
    shade_rays: int = 0
    shading_points: int = 0
    #: where the time went: [{"name", "seconds", "rays"}] for export, solve, each part of
    #: the shade stage (direct light, glowing faces, gather k/n) and write
    phases: list = field(default_factory=list)
    residual: float = 0.0
    cancelled: bool = False
    stop_reason: str = ""
    method: str = ""
    memory_estimate_gb: float = 0.0
    objects: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    refine: dict = field(default_factory=dict)   # refine.py: vertex counts, passes, stop reason
    refine_summary: str = ""                     # refine.py: the refinement in one line

    def to_dict(self):
        return asdict(self)

    def summary(self):
        if self.cancelled:
            return "Radiosity bake cancelled: previous colors restored"
        baked = sum(1 for o in self.objects if o["written"])
        refined = "; " + self.refine_summary if self.refine_summary else ""
        backs = f" ({self.back_patches} two-sided)" if self.back_patches else ""
        return (f"Radiosity: {baked} object(s), {self.patches} patches{backs}, {self.rays / 1e6:.2f}M rays, "
                f"{self.shots} shots, {self.seconds:.1f} s, residual {100 * self.residual:.2f}%{refined}"
                + (f" ({phase_summary(self.phases)})" if self.phases else ""))


def phase_summary(phases):
    """'export 0.4 s, solve 3.1 s / 21M rays, shade 5.2 s / 40M rays, write 0.1 s': the
    shade stage's parts added up."""
    total = {}
    for p in phases:
        name = p["name"] if p["name"] in ("export", "solve", "write") else "shade"
        t = total.setdefault(name, [0.0, 0])
        t[0] += p["seconds"]
        t[1] += int(p.get("rays", 0))
    return ", ".join(f"{k} {v[0]:.1f} s" + (f" / {v[1] / 1e6:.1f}M rays" if v[1] else "")
                     for k, v in total.items())


# ---------------------------------------------------------------- memory
def available_memory():
    """Bytes of memory available now (None when unknown)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        pass
    if os.name == "nt":  # pragma: no cover - Windows
        import ctypes

        class MEMORYSTATUSEX(ctypes.Structure):
            _fields_ = [("dwLength", ctypes.c_ulong), ("dwMemoryLoad", ctypes.c_ulong),
                        ("ullTotalPhys", ctypes.c_ulonglong), ("ullAvailPhys", ctypes.c_ulonglong),
                        ("ullTotalPageFile", ctypes.c_ulonglong), ("ullAvailPageFile", ctypes.c_ulonglong),
                        ("ullTotalVirtual", ctypes.c_ulonglong), ("ullAvailVirtual", ctypes.c_ulonglong),
                        ("sullAvailExtendedVirtual", ctypes.c_ulonglong)]
        st = MEMORYSTATUSEX()
        st.dwLength = ctypes.sizeof(st)
        if ctypes.windll.kernel32.GlobalMemoryStatusEx(ctypes.byref(st)):
            return int(st.ullAvailPhys)
    return None


def memory_parts(triangles, settings, threads=None):
    """Rough peak bytes of a bake of ``triangles`` patches, by what needs them:
    {what: bytes}.  Every buffer that a setting scales is counted, so that any value the
    user can type is either within memory or refused before the bake."""
    T = int(triangles)
    threads = int(settings.threads or threads or os.cpu_count() or 1)
    rpp = max(int(settings.rays_per_patch), 1)
    parts = {"the scene": T * 2000}                 # scene arrays, BVH, solver, writeback
    # The solver's ray batches (about 2^20 rays, 160 bytes each), and the bookkeeping of a
    # batch's shots: the emitters shoot about rays-per-patch x patches rays at once, cut
    # into pieces of 4096 rays or more (160 bytes each).
    parts[f"rays per patch {rpp}"] = min(1 << 20, T * rpp) * 160 + (T * rpp // 4096) * 160
    parts["corner reconstruction"] = min(18 * T, 1 << 23) * 120
    # Corner samples: every point's rays are traced in one chunk (at least 2^17 rays a chunk,
    # about 250 bytes a ray, one chunk per thread), and the sample tables (about 200 bytes
    # per sample while they are built).
    # (The gather samples count without the final gather too: the emitters' MIS rays.)
    samples = [("direct samples", int(settings.direct_samples)),
               ("gather samples", int(settings.gather_samples))]
    name, S = max(samples, key=lambda x: x[1])
    parts[f"{name} {S}"] = threads * max(S, 1 << 17) * 250 + ((1 << 16) + S) * 200
    if settings.method != "PROGRESSIVE":
        parts["the form-factor matrix"] = matrix_bytes(T)
    return parts


def estimate_memory(triangles, settings):
    """Rough peak bytes of a bake of ``triangles`` patches (solver + reconstruction)."""
    return sum(memory_parts(triangles, settings).values())


def check_memory(triangles, settings):
    parts = memory_parts(triangles, settings)
    est = sum(parts.values())
    if settings.method != "PROGRESSIVE" and not matrix_fits(triangles):
        raise BakeError(f"scene too large for the {settings.method.lower()} solver: {triangles} patches "
                        f"need about {est / 1e9:.1f} GB for the form-factor matrix (limit "
                        f"{MATRIX_MEMORY_LIMIT / 1e9:.1f} GB); use the progressive solver")
    if settings.max_memory_gb > 0:
        limit, what = settings.max_memory_gb * 1e9, "the memory limit"
    else:
        avail = available_memory()
        limit, what = (None if avail is None else 0.9 * avail), "available memory"
    if limit is not None and est > limit:
        # A setting whose value alone makes the bake too large is named (what it needs
        # beyond the same bake with that setting at 1).
        from dataclasses import replace
        low = memory_parts(triangles, replace(settings, rays_per_patch=1, direct_samples=1,
                                              gather_samples=1))
        low = dict(zip(parts, low.values()))
        what_needs, excess = max(((k, parts[k] - low[k]) for k in parts), key=lambda kv: kv[1])
        if excess <= 0.5 * est:
            raise BakeError(f"scene too large: {triangles} patches need about {est / 1e9:.2f} GB, "
                            f"more than {what} ({limit / 1e9:.2f} GB)")
        raise BakeError(f"not enough memory for {what_needs}: about {parts[what_needs] / 1e9:.3g} GB "
                        f"({est / 1e9:.3g} GB in all for {triangles} patches), more than {what} "
                        f"({limit / 1e9:.2f} GB); lower it")
    return est


# ---------------------------------------------------------------- the job
def _depsgraph(view_layer):
    ctx = bpy.context
    if getattr(ctx, "view_layer", None) == view_layer:
        return ctx.evaluated_depsgraph_get()
    dg = view_layer.depsgraph
    dg.update()
    return dg


def _leave_edit_mode(view_layer):
    """Flush edit-mode edits of the scene's objects by returning them to Object Mode."""
    # (A view layer not yet resynced after bpy.data.objects.remove() lists None.)
    editing = [ob for ob in view_layer.objects if ob is not None and ob.mode == "EDIT"]
    if not editing:
        return []
    ob = editing[0]
    try:
        with bpy.context.temp_override(view_layer=view_layer, active_object=ob, object=ob,
                                       selected_objects=editing, selected_editable_objects=editing):
            bpy.ops.object.mode_set(mode="OBJECT")
    except RuntimeError as exc:
        pass_exc = exc
    else:
        pass_exc = None
    still = [o.name for o in editing if o.mode == "EDIT"]
    if still:
        raise BakeError(f"objects in Edit Mode could not be switched to Object Mode: {', '.join(still)}"
                        + (f" ({pass_exc})" if pass_exc else ""))
    return [o.name for o in editing]


def _apply_topology_modifiers(depsgraph, view_layer):
    """Replace the mesh of objects whose modifiers change the corner count by the
    evaluated mesh and drop their modifiers (only when the user opted in)."""
    return apply_topology_modifiers(view_layer.objects, depsgraph)


def topology_modifier_objects(objects, depsgraph):
    """The local mesh objects of ``objects`` whose modifiers change their corner count."""
    out = []
    for ob in objects:
        if ob is None or ob.type != "MESH" or not ob.modifiers or ob.library is not None or ob.data.library is not None:
            continue
        if len(ob.evaluated_get(depsgraph).data.loops) != len(ob.data.loops):
            out.append(ob)
    return out


def apply_topology_modifiers(objects, depsgraph):
    """For each local mesh object of ``objects`` whose modifiers change its corner count:
    the evaluated mesh becomes its mesh and the modifiers go.  Returns their names."""
    applied = []
    for ob in topology_modifier_objects(objects, depsgraph):
        ob_eval = ob.evaluated_get(depsgraph)
        mesh = bpy.data.meshes.new_from_object(ob_eval, preserve_all_data_layers=True, depsgraph=depsgraph)
        old = ob.data
        ob.modifiers.clear()
        ob.data = mesh
        if old.users == 0:
            name = old.name
            bpy.data.meshes.remove(old)
            mesh.name = name
        applied.append(ob.name)
    return applied


#: An object whose ray offsets exceed this fraction of its size has run out of precision.
PRECISION_FRACTION = 2e-3


def precision_warnings(ps, emap):
    """Warnings naming the objects where float32 precision runs out: too large or too far
    to ray trace at all (their faces are left out), or so far from the world origin that
    ray offsets are a visible part of their size (corners and contacts unreliable)."""
    huge, coarse, flat = [], [], []
    worst = 0.0
    for o in emap.objects:
        s = slice(o.tri_start, o.tri_stop)
        if o.tri_stop <= o.tri_start:
            continue
        tv = ps.tri_vertices[s]
        with np.errstate(over="ignore", invalid="ignore"):
            big = float(np.abs(tv).max())
            if not np.isfinite(big) or big > TRACEABLE_LIMIT:
                huge.append((o.label, big))
                continue
            ok = ps.valid[s]
            if not ok.any():
                if o.write:
                    flat.append(o.label)
                continue
            size = float(np.linalg.norm(tv[ok].reshape(-1, 3).max(0) - tv[ok].reshape(-1, 3).min(0)))
            # What float32 resolves at its largest coordinate, in any direction (its
            # corners and contacts), and the offsets along its normals.
            eps = max(_EPS_COORD * big, float(ps.tri_epsilon[s][ok].max()))
        if eps > PRECISION_FRACTION * size:
            coarse.append(o.label)
            worst = max(worst, eps / max(size, 1e-300))
    out = []
    if huge:
        out.append("too large or too far from the world origin to ray trace (coordinates up to "
                   f"{max(b for _n, b in huge):.3g}; a scale of inf is clamped to the float maximum): "
                   "they are left out of the bake, casting and receiving no light: "
                   + ", ".join(n for n, _b in huge))
    if flat:
        out.append("only zero-area (degenerate) faces, which receive no light: written black: "
                   + ", ".join(flat))
    if coarse:
        out.append("so far from the world origin, for their size, that float32 precision runs out "
                   f"(ray offsets up to {100 * worst:.2g} % of the object's size): their corners, "
                   "contact shadows and small details are unreliable; move them nearer the origin "
                   "(or scale the scene down): " + ", ".join(coarse))
    return out


class BakeJob:
    """One bake: ``prepare()`` -> ``solve()`` -> ``finish()`` (or ``restore()``)."""

    def __init__(self, scene, view_layer=None, settings=None):
        self.scene = scene
        self.view_layer = view_layer or scene.view_layers[0]
        self.settings = settings or BakeSettings.from_scene(scene)
        self.patch_scene = None
        self.emap = None
        self.snapshots = []
        self.warnings = []
        self.memory_estimate = 0
        self.phases = []
        self.solution = None
        self.shade_stats = {}
        self.t0 = time.perf_counter()

    # -- main thread -------------------------------------------------------
    def prepare(self, progress=None):
        """Stage 1: read the scene (the PatchScene) and check everything that can fail.
        ``progress``: told as the export begins and ends (core.StageProgress)."""
        t = time.perf_counter()
        _tell(progress, "prepare", "export", 0.0, 0.0)
        self._prepare()
        self.phases.append({"name": "export", "seconds": time.perf_counter() - t, "rays": 0})
        _tell(progress, "prepare", f"exported {self.patch_scene.n_triangles} triangles", 1.0,
              time.perf_counter() - t)
        return self

    def _prepare(self):
        st = self.settings
        st.validate()
        flushed = _leave_edit_mode(self.view_layer)
        if flushed:
            self.warnings.append("left Edit Mode to bake (edits kept): " + ", ".join(flushed))
        dg = _depsgraph(self.view_layer)
        if st.apply_modifiers:
            pending = topology_modifier_objects(self.view_layer.objects, dg)
            if pending:
                # Everything that can fail is checked before a mesh is touched (a failed
                # bake must leave the file as it was: no undo step restores the modifiers).
                n_warnings = len(self.warnings)
                self._export_and_check(dg, extra_targets=pending)
                del self.warnings[n_warnings:]          # the export after applying repeats them
                applied = apply_topology_modifiers(pending, dg)
                if applied:
                    self.warnings.append("applied topology-changing modifiers: " + ", ".join(applied))
                    dg = _depsgraph(self.view_layer)
        targets = self._export_and_check(dg)
        self.snapshots = _writeback.snapshot(targets, st.attribute_name)
        return self

    def _export_and_check(self, dg, extra_targets=()):
        """Export the scene and make every check that can fail; the objects to write.
        ``extra_targets``: objects that will receive the bake too (modifiers to apply)."""
        st = self.settings
        try:
            self.patch_scene, self.emap = _export.export_scene(
                dg, view_layer=self.view_layer, selected_only=st.selected_only,
                attribute_name=st.attribute_name, two_sided_emission=st.two_sided_emission,
                two_sided=st.two_sided, light_only=st.content == "LIGHT")
        except ValueError as exc:
            raise BakeError(str(exc)) from None
        self.warnings.extend(self.emap.warnings)
        ps = self.patch_scene
        self.warnings.extend(precision_warnings(ps, self.emap))
        if not np.any(ps.valid):
            raise BakeError("all faces are degenerate (zero area): nothing to bake")
        # Emissive faces, light objects and a non-black World all count.
        if not ps.emits():
            raise BakeError(str(core.NothingEmits()))
        receivers = self.emap.receivers()
        # (Of the objects whose modifiers are to be applied, those the bake will write.)
        waiting = {o.name for o in self.emap.objects
                   if not o.write and (o.skip_reason or "").startswith("its modifiers change")}
        extra_targets = [ob for ob in extra_targets if ob.name in waiting]
        if not receivers and not extra_targets:
            reasons = "; ".join(w for w in self.emap.warnings if w.startswith("not baked")) or \
                "every object is excluded, occluder-only or unselected"
            raise BakeError(f"no object can receive the bake ({reasons})")
        self.memory_estimate = check_memory(int(np.count_nonzero(ps.valid)), st)
        targets = [_writeback.local_object(o.name) for o in receivers]
        try:
            _writeback.check_targets(targets + [ob for ob in extra_targets if ob not in targets],
                                     st.attribute_name)
        except _writeback.WriteError as exc:
            raise BakeError(str(exc)) from None
        return targets

    def write(self, colors):
        st = self.settings
        return _writeback.write_colors(colors, name=st.attribute_name, data_type=st.data_type,
                                       domain=st.domain)

    def restore(self):
        _writeback.restore(self.snapshots)

    def finish(self, solution, colors=None):
        """Stage 4: write the final colors (or restore if the bake was cancelled); the report.

        ``colors``: :meth:`colors` of :meth:`shade`'s corner values, when already computed
        (worker thread); else the shade stage runs here, without progress."""
        stats = solution.stats
        if "two_sided" in stats and self.settings.two_sided:
            self.warnings.append("Two-Sided Surfaces needs the Progressive solver: this bake "
                                 "absorbs the light that reaches the back of a face")
        if not stats.get("cancelled") and colors is None:
            corners = self.shade(solution)
            if corners is not None:
                colors = self.colors(corners=corners)
        self._warn_coarse(solution)
        t = time.perf_counter()
        cancelled = bool(stats.get("cancelled", False))
        if cancelled:
            self.restore()
        else:
            self.write(colors)
            if self.settings.show_in_viewport:
                _viewport.show_in_viewport()
            self.phases.append({"name": "write", "seconds": time.perf_counter() - t, "rays": 0})
        report = self._report(stats)
        report.seconds = time.perf_counter() - self.t0
        self._store_stats(report)
        return report

    # -- any thread (no bpy) -----------------------------------------------
    def solve(self, progress=None):
        """Stage 2: the patch radiosity (core.solve); progress gets its ProgressInfo."""
        t = time.perf_counter()
        sol = self.solution = self._solve(progress)
        self.phases.append({"name": "solve", "seconds": time.perf_counter() - t,
                            "rays": int(sol.stats.get("rays", 0))})
        return sol

    def shade(self, solution, progress=None, direct_out=None):
        """Stage 3: (T,3,3) the colors' radiance at every triangle corner -- direct light
        and final gather at the shading points (core.corner_radiance); progress gets
        core.StageProgress.  None when cancelled (``solution.stats["cancelled"]`` is set).
        ``direct_out`` (dict): receives "radiance", the part that is direct light alone."""
        from ..core.raycast import RayCaster

        st = self.settings
        stats = {}
        try:
            # (A substructured solve is shaded on its element scene.)
            lit = solution.elements[0].scene if solution.elements is not None else self.patch_scene
            _tell(progress, "shade", "building the ray index", 0.0, 0.0)
            with RayCaster(lit, st.threads or None) as caster:
                out = core.corner_radiance(
                    self.patch_scene, solution, float(np.degrees(st.smoothing_angle)),
                    samples=st.direct_samples, seed=st.seed, caster=caster,
                    final_gather=int(st.gather_bounces) if st.final_gather else 0,
                    gather_samples=st.gather_samples, progress=progress, stats=stats,
                    direct_out=direct_out)
        except core.Cancelled:
            solution.stats["cancelled"] = True
            solution.stats["stop_reason"] = "cancelled"
            out = None
        self.phases.extend(stats.get("phases", []))
        self.shade_stats = stats
        return out

    def _solve(self, progress=None):
        st = self.settings
        T = self.patch_scene.n_triangles
        t0 = time.perf_counter()
        size = self.element_size()
        try:
            return core.solve(self.patch_scene, method=METHODS[st.method],
                              form_factors=FORM_FACTORS[st.form_factors], tolerance=st.tolerance,
                              max_seconds=st.max_seconds or None, seed=st.seed, progress=progress,
                              rays_per_patch=st.rays_per_patch, threads=st.threads or None,
                              **({"element_size": size} if size > 0 else {}))
        except core.Cancelled:                # Esc while the patches' light was computed
            z = np.zeros((T, 3))
            return core.Solution(z, z.copy(), {
                "cancelled": True, "stop_reason": "cancelled", "rays": 0, "shots": 0,
                "iterations": 0, "residual": 1.0, "seconds": time.perf_counter() - t0,
                "patches": int(np.count_nonzero(self.patch_scene.valid)),
                "degenerate": self.patch_scene.n_degenerate})
        except core.SceneTooLarge as exc:
            raise BakeError(str(exc)) from None
        except ValueError as exc:
            raise BakeError(str(exc)) from None

    def element_size(self):
        """The solve's element size: the user's, else (Auto Elements) one chosen from the
        scene when some faces are large for it (core.elements.auto_element_size), else 0."""
        st = self.settings
        if st.element_size > 0:
            return float(st.element_size)
        if st.auto_elements and st.method == "PROGRESSIVE":
            from ..core.elements import auto_element_size
            return auto_element_size(self.patch_scene)
        return 0.0

    def colors(self, radiance=None, corners=None):
        """Colors per object: a preview from per-patch ``radiance``, or the final colors
        from :meth:`shade`'s per-corner radiance ``corners``.  NumPy only."""
        st = self.settings
        return _writeback.object_colors(self.patch_scene, self.emap, radiance, domain=st.domain,
                                        exposure=st.exposure, angle_deg=float(np.degrees(st.smoothing_angle)),
                                        data_type=st.data_type, corners=corners,
                                        light_only=st.content == "LIGHT")

    # -- helpers -------------------------------------------------------------
    def _warn_coarse(self, solution):
        """Name the receiving objects with faces too large for the light on them."""
        tris = solution.coarse_faces
        if tris is None or len(tris) == 0 or self.settings.refine != "OFF":
            return
        objs = self.emap.objects
        names = sorted({objs[i].name for i in np.unique(self.emap.tri_object[tris]) if objs[i].write})
        if names:
            from ..core.direct import coarse_cause
            self.warnings.append(
                f"{len(tris)} faces are large for the light on them ({coarse_cause(self.patch_scene)}): "
                "vertex colors cannot hold their light, and the colors around them are approximate; "
                "turn on Refine Mesh or subdivide them: " + ", ".join(names))

    def _report(self, stats):
        ps, emap = self.patch_scene, self.emap
        objs = []
        for o in emap.objects:
            objs.append({"name": o.label, "object": o.name, "triangles": o.triangles,
                         "corners": o.corners, "instance": o.instance, "mode": o.mode,
                         "written": o.write, "skipped": o.skip_reason})
        shade = [p for p in self.phases if p["name"] not in ("export", "solve", "write")]
        shade_rays = sum(int(p["rays"]) for p in shade)
        return BakeReport(
            patches=int(stats.get("patches", 0)), back_patches=int(stats.get("back_patches", 0)),
            triangles=ps.n_triangles,
            degenerate=int(stats.get("degenerate", ps.n_degenerate)),
            rays=int(stats.get("rays", 0)) + shade_rays, solve_rays=int(stats.get("rays", 0)),
            shade_seconds=sum(p["seconds"] for p in shade), shade_rays=shade_rays,
            shading_points=int(self.shade_stats.get("points", 0)),
            phases=[dict(p) for p in self.phases],
            shots=int(stats.get("shots", 0)), iterations=int(stats.get("iterations", 0)),
            solve_seconds=float(stats.get("seconds", 0.0)), residual=float(stats.get("residual", 0.0)),
            cancelled=bool(stats.get("cancelled", False)), stop_reason=str(stats.get("stop_reason", "")),
            method=str(stats.get("method", "")), memory_estimate_gb=self.memory_estimate / 1e9,
            objects=objs, warnings=list(self.warnings))

    def _store_stats(self, report):
        st = getattr(self.scene, "radiosity", None)
        if st is None:
            return
        st.last_status = report.summary()
        st.last_patches = report.patches
        st.last_rays = float(report.rays)
        st.last_shots = report.shots
        st.last_seconds = report.seconds
        st.last_residual = report.residual


def bake(scene=None, view_layer=None, settings=None, progress=None):
    """Bake radiosity into color attributes, synchronously.  Returns a BakeReport.

    ``settings``: a BakeSettings (default: ``BakeSettings.from_scene(scene)``).
    ``progress(info)``: the core's ProgressInfo after every batch; a falsy return other
    than None cancels, and the previous attribute values are restored exactly.
    Raises BakeError with a one-line reason; nothing is changed then.
    """
    scene = scene or bpy.context.scene
    if view_layer is None:
        view_layer = bpy.context.view_layer if bpy.context.scene == scene else scene.view_layers[0]
    settings = settings or BakeSettings.from_scene(scene)
    if settings.refine != "OFF":          # refine.py loops over this module's stages
        if REFINED_BAKE is None:
            raise BakeError("Refine Mesh is not available (radiosity_addon.blender.refine not loaded)")
        return REFINED_BAKE(scene, view_layer, settings, progress)
    return run(BakeJob(scene, view_layer, settings).prepare(progress), progress)


#: refine.bake_refined, set when refine.py is imported (the blender package imports it):
#: the pipeline never imports refine, which drives the pipeline's stages.
REFINED_BAKE = None


def run(job, progress=None):
    """A prepared job's other stages: solve -> shade -> write.  Returns the BakeReport."""
    sol = job.solve(progress)
    colors = None
    if not sol.stats.get("cancelled"):
        corners = job.shade(sol, progress)
        if corners is not None:
            colors = job.colors(corners=corners)
            _tell(progress, "write", "writing the colors", 0.0, 0.0)
    return job.finish(sol, colors)


def _tell(progress, stage, step, fraction, seconds):
    """One core.StageProgress for a stage without rays (prepare, write); its return value
    is not a cancel (those stages are short, and prepare changes nothing yet)."""
    if progress is not None:
        progress(core.StageProgress(stage, step, fraction, seconds, None, 0))
