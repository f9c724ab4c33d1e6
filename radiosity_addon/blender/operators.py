"""Operators: radiosity.bake (sync execute, modal invoke), cancel, clear, previews,
export_gltf.

The modal bake only adds the interactive layer around the pipeline's :class:`BakeJob`:
the bpy-free solve and shade run on a worker thread; progress and preview colors come
back through a queue drained on TIMER events; bpy is touched on the main thread only.
A Refine Mesh bake runs the same way, one bake (pass) at a time: the
:class:`refine.Refinement` steps (scoring, splitting, writing) run on the main thread
between the passes, driven by the timer.
"""

from __future__ import annotations

import queue
import threading
import time

import bpy
from bpy.props import EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from ..core.progress import eta_seconds, progress_fraction  # noqa: F401 (re-exported)
from . import gltf as _gltf
from . import pipeline as _pipeline
from . import refine as _refine
from . import viewport as _viewport
from . import writeback as _writeback

PREVIEW_INTERVAL = 0.5   # seconds between viewport updates while baking
_ACTIVE = None           # the running modal bake (_Runner), if any


def target_objects(context):
    """Mesh objects the clear/preview operators act on (selected ones with Selected Only)."""
    st = getattr(context.scene, "radiosity", None)
    sel_only = bool(st and st.selected_only)
    obs = context.selected_objects if sel_only else context.view_layer.objects
    return [ob for ob in obs if ob.type == "MESH"]


def _report_result(op, report):
    for w in report.warnings:
        op.report({"WARNING"}, w)
    op.report({"INFO"}, report.summary())


#: The progress bar: the solve fills the first part, the shade stage the rest.
SOLVE_SHARE = 0.3


def status_text(item, tolerance, max_seconds=0.0):
    """The status bar's text for a progress item (solve or shade)."""
    bake = ""
    if item.get("bake"):
        of = f" of {item['bakes']}" if item.get("bakes") else ""
        bake = f"refinement pass {item['bake']}{of}: "
    if item.get("step"):
        eta = item.get("eta")
        left = "" if eta is None else f", ~{eta:.0f} s left"
        what = "shading" if item.get("stage", "shade") == "shade" else item["stage"]
        return (f"Radiosity: {bake}{what} ({item['step']}), {100 * item['fraction']:.0f}%, "
                f"{item['seconds']:.1f} s{left}  (Esc / right-click: cancel)")
    eta = eta_seconds(item["residual"], tolerance, item["seconds"], max_seconds)
    left = "" if eta is None else f", ~{eta:.0f} s left"
    return (f"Radiosity: {bake}{item['shots']} shots, {100 * item['residual']:.2f}% energy left, "
            f"{item['seconds']:.1f} s{left}  (Esc / right-click: cancel)")


def bar_fraction(item, tolerance):
    """0..1 for the progress bar: the solve's log-residual share, then the shade's; a
    refinement pass k of n fills the k-th n-th of the bar."""
    if item.get("step") and item.get("stage", "shade") != "shade":
        f = 0.0                                        # the solve's set-up: its start
    elif item.get("step"):
        f = SOLVE_SHARE + (1 - SOLVE_SHARE) * item["fraction"]
    else:
        f = SOLVE_SHARE * progress_fraction(item["residual"], tolerance)
    if item.get("bake") and item.get("bakes"):
        f = (item["bake"] - 1 + f) / item["bakes"]
    return f


class _Runner:
    """Runs BakeJob.solve and shade on a worker thread; the main thread polls it.

    ``refinement``: the :class:`refine.Refinement` this job is a pass of (None: an
    ordinary bake); ``scoring``: instead of a bake, that pass's edge scoring
    (``refine._Scoring.run``, shadow rays at probe points)."""

    def __init__(self, job, refinement=None, scoring=None):
        self.job = job
        self.refinement = refinement
        self.scoring = scoring
        self.bake = refinement.bake_number if refinement is not None else None
        self.bakes = refinement.max_bakes if refinement is not None else None
        self.queue = queue.Queue()
        self.cancel_event = threading.Event()
        self.solution = None
        self.colors = None
        self.error = None
        self.done = threading.Event()
        self._last_preview = 0.0
        self._interval = PREVIEW_INTERVAL
        self.thread = threading.Thread(target=self._run, name="radiosity-bake", daemon=True)

    def start(self):
        self.thread.start()

    def cancel(self):
        self.cancel_event.set()

    def _progress(self, info):
        if self.cancel_event.is_set():
            return False
        if hasattr(info, "step"):                # the shade stage: no previews
            self.queue.put({"stage": info.stage, "step": info.step, "fraction": info.fraction,
                            "seconds": info.seconds,
                            "eta": info.eta, "rays": info.rays, "colors": None,
                            "bake": self.bake, "bakes": self.bakes})
            return not self.cancel_event.is_set()
        item = {"shots": info.shots, "rays": info.rays, "residual": info.residual,
                "seconds": info.seconds, "colors": None, "bake": self.bake, "bakes": self.bakes}
        now = time.perf_counter()
        if now - self._last_preview >= self._interval:
            item["colors"] = self.job.colors(info.radiance())   # NumPy only
            done = time.perf_counter()
            # Big scenes: keep previews to at most a quarter of the solver's time.
            self._interval = max(PREVIEW_INTERVAL, 3.0 * (done - now))
            self._last_preview = done
        self.queue.put(item)
        return not self.cancel_event.is_set()

    def _run(self):
        if self.scoring is not None:
            return self._score()
        try:
            self.solution = self.job.solve(self._progress)
            if not self.solution.stats.get("cancelled", False):
                # The shade stage (direct light and gather at the shading points) off the
                # main thread too.
                corners = self.job.shade(self.solution, self._progress)
                if corners is not None:
                    self.colors = self.job.colors(corners=corners)
                if self.cancel_event.is_set():      # Esc during the final pass
                    self.solution.stats["cancelled"] = True
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread
            self.error = exc
        finally:
            self.done.set()

    def _score(self):
        try:
            self.scoring.run()
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread
            self.error = exc
        finally:
            self.done.set()

    def drain(self):
        """Latest progress item and latest preview colors since the last call."""
        latest, colors = None, None
        while True:
            try:
                item = self.queue.get_nowait()
            except queue.Empty:
                break
            latest = item
            if item["colors"] is not None:
                colors = item["colors"]
        return latest, colors


def start_runner(scene, view_layer):
    """The scene's bake as a :class:`_Runner` (not started): its first pass with Refine
    Mesh.  Main thread; raises BakeError (and changes nothing) on bad input."""
    settings = _pipeline.BakeSettings.from_scene(scene)
    if settings.refine == "OFF":
        return _Runner(_pipeline.BakeJob(scene, view_layer, settings).prepare())
    ref = _refine.Refinement(scene, view_layer, settings)
    try:
        return _Runner(ref.next_job(), ref)
    except BaseException:
        ref.abort()
        raise


def _close(op, context):
    """The modal bake's end: timer, progress bar and status text removed."""
    global _ACTIVE
    wm = context.window_manager
    wm.event_timer_remove(op._timer)
    wm.progress_end()
    context.workspace.status_text_set(None)
    _ACTIVE = None


def _fail(op, context, refinement, msg):
    """End the modal bake with an error; a refinement's meshes are put back."""
    if refinement is not None:
        refinement.abort()
    _close(op, context)
    _viewport.tag_redraw()
    op.report({"ERROR"}, msg)
    return {"CANCELLED"}


def _step(op, context, ref, step):
    """A refinement's main-thread ``step`` (mesh splitting and reading), then its next
    work on a new worker: the pass's edge scoring (the step returned it) or the next bake;
    the end once the refinement is done."""
    global _ACTIVE
    try:
        scoring = step()
        job = None if scoring is not None else ref.next_job()
    except _pipeline.BakeError as exc:
        return _fail(op, context, ref, str(exc))
    except Exception as exc:  # noqa: BLE001 - the meshes are put back first
        return _fail(op, context, ref, f"bake failed: {type(exc).__name__}: {exc}")
    if scoring is None and job is None:
        return _finish(op, context, ref.result())
    op._runner = _ACTIVE = _Runner(job or op._runner.job, ref, scoring)
    if scoring is not None:
        context.workspace.status_text_set(
            f"Radiosity: refinement pass {ref.bake_number - 1} of {ref.max_bakes}: scoring the "
            "edges  (Esc / right-click: cancel)")
    _viewport.tag_redraw()
    op._runner.start()
    return {"RUNNING_MODAL"}


def _finish(op, context, report):
    """End the modal bake with its report."""
    _close(op, context)
    _viewport.tag_redraw()
    if report.cancelled:
        op.report({"WARNING"}, report.summary())
        return {"CANCELLED"}
    _report_result(op, report)
    return {"FINISHED"}


class _WhenIdle:
    """Operators that need a scene and no bake running."""

    @classmethod
    def poll(cls, context):
        return context.scene is not None and _ACTIVE is None


class RADIOSITY_OT_bake(_WhenIdle, bpy.types.Operator):
    """Compute radiosity for the scene and bake it into a color attribute"""
    bl_idname = "radiosity.bake"
    bl_label = "Bake Radiosity"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        try:
            report = _pipeline.bake(context.scene, context.view_layer)
        except _pipeline.BakeError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        _report_result(self, report)
        return {"FINISHED"}

    def invoke(self, context, event):
        global _ACTIVE
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            runner = start_runner(context.scene, context.view_layer)
        except _pipeline.BakeError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        if runner.refinement is None:    # (a refinement's come with its report)
            for w in runner.job.warnings:
                self.report({"WARNING"}, w)
        self._runner = runner
        self._shown = False
        _ACTIVE = self._runner
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.progress_begin(0, 1000)
        wm.modal_handler_add(self)
        self._runner.start()
        context.workspace.status_text_set("Radiosity: starting (Esc / right-click: cancel)")
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        runner = self._runner
        if event.type in {"ESC", "RIGHTMOUSE"} and event.value == "PRESS":
            runner.cancel()
            return {"RUNNING_MODAL"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        job = runner.job
        item, colors = runner.drain()
        if colors is not None and not runner.cancel_event.is_set():
            try:
                job.write(colors)
            except _writeback.WriteError as exc:
                runner.cancel()
                runner.error = _pipeline.BakeError(str(exc))
            if job.settings.show_in_viewport and not self._shown:
                _viewport.show_in_viewport()
                self._shown = True
            _viewport.tag_redraw()
        if item is not None:
            wm = context.window_manager
            wm.progress_update(int(1000 * bar_fraction(item, job.settings.tolerance)))
            context.workspace.status_text_set(status_text(item, job.settings.tolerance, job.settings.max_seconds))
        if not runner.done.is_set():
            return {"RUNNING_MODAL"}
        return self._end(context)

    def _end(self, context):
        """The worker is done: write its bake (or, with Refine Mesh, split the meshes
        after the scoring) and start what follows on the worker, or end."""
        runner, job = self._runner, self._runner.job
        ref = runner.refinement
        if runner.error is not None:
            job.restore()
            msg = str(runner.error) if isinstance(runner.error, _pipeline.BakeError) else \
                f"bake failed: {type(runner.error).__name__}: {runner.error}"
            return _fail(self, context, ref, msg)
        if runner.scoring is not None:            # a refinement pass's edge scores
            if runner.cancel_event.is_set():
                ref.cancel()
                return _finish(self, context, ref.result())
            return _step(self, context, ref, lambda: ref.split(runner.scoring))
        if runner.cancel_event.is_set():          # Esc after the worker's last check
            runner.solution.stats["cancelled"] = True
        try:
            report = job.finish(runner.solution, colors=runner.colors)
        except _writeback.WriteError as exc:
            job.restore()
            return _fail(self, context, ref, str(exc))
        _viewport.tag_redraw()
        if ref is None:
            return _finish(self, context, report)
        return _step(self, context, ref, lambda: ref.bake_written(job, report))


class RADIOSITY_OT_cancel(bpy.types.Operator):
    """Cancel the running radiosity bake and restore the previous colors"""
    bl_idname = "radiosity.cancel"
    bl_label = "Cancel Bake"

    @classmethod
    def poll(cls, context):
        return _ACTIVE is not None

    def execute(self, context):
        if _ACTIVE is not None:
            _ACTIVE.cancel()
        return {"FINISHED"}


class RADIOSITY_OT_clear(_WhenIdle, bpy.types.Operator):
    """Remove the baked color attribute from the objects (the selected ones with Selected Only)"""
    bl_idname = "radiosity.clear"
    bl_label = "Clear Bake"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        name = context.scene.radiosity.attribute_name
        n = _writeback.clear(target_objects(context), name)
        context.scene.radiosity.last_status = ""
        self.report({"INFO"}, f"Removed '{name}' from {n} mesh(es)")
        return {"FINISHED"}


class RADIOSITY_OT_preview_material(bpy.types.Operator):
    """Add (or remove) a Color Attribute -> Emission node setup so Material Preview and EEVEE show the bake"""
    bl_idname = "radiosity.preview_material"
    bl_label = "Material Preview"
    bl_options = {"REGISTER", "UNDO"}

    action: EnumProperty(items=[("ADD", "Add", "Add the preview node setup"),
                                ("REMOVE", "Remove", "Remove the preview node setup")],
                         default="ADD")

    def execute(self, context):
        obs = target_objects(context)
        if self.action == "ADD":
            st = context.scene.radiosity
            n = _viewport.add_preview_to_objects(obs, st.attribute_name,
                                                 light_only=st.content == "LIGHT")
            self.report({"INFO"}, f"Preview added to {n} material(s)")
        else:
            n = _viewport.remove_preview_from_objects(obs)
            self.report({"INFO"}, f"Preview removed from {n} material(s)")
        return {"FINISHED"}


class RADIOSITY_OT_export_gltf(_WhenIdle, bpy.types.Operator, ExportHelper):
    """Export the baked objects as glTF for game engines and web viewers: the baked colors as COLOR_0, unlit materials"""
    bl_idname = "radiosity.export_gltf"
    bl_label = "Export glTF"
    bl_options = {"REGISTER"}

    filename_ext = ".glb"
    filter_glob: StringProperty(default="*.glb;*.gltf", options={"HIDDEN"})
    colors: EnumProperty(
        name="Colors",
        items=[("FLOAT", "Float", "Linear floats: values above 1 survive (glTF allows them)"),
               ("UNORM16", "16-bit", "Normalized 16-bit integers, under an exposure that fits them "
                "(values still above 1 are clipped, and named in a warning)"),
               ("UNORM8", "8-bit", "Normalized 8-bit integers, under an exposure that fits them")],
        default="FLOAT")

    def execute(self, context):
        st = context.scene.radiosity
        try:
            res = _gltf.export_gltf(self.filepath, context.scene, context.view_layer,
                                    attribute_name=st.attribute_name, content=st.content,
                                    colors=self.colors, selected_only=st.selected_only)
        except _gltf.GltfError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        for w in res["warnings"]:
            self.report({"WARNING"}, w)
        self.report({"INFO"}, f"Exported {len(res['objects'])} object(s) to {res['path']}")
        return {"FINISHED"}


class RADIOSITY_OT_show_in_viewport(bpy.types.Operator):
    """Switch 3D views to Solid shading showing the color attribute, flat lit"""
    bl_idname = "radiosity.show_in_viewport"
    bl_label = "Show in Viewport"

    def execute(self, context):
        n = _viewport.show_in_viewport()
        self.report({"INFO"}, f"{n} 3D view(s) switched to Solid / Attribute / Flat")
        return {"FINISHED"}


def is_baking():
    return _ACTIVE is not None


classes = (RADIOSITY_OT_bake, RADIOSITY_OT_cancel, RADIOSITY_OT_clear,
           RADIOSITY_OT_preview_material, RADIOSITY_OT_show_in_viewport, RADIOSITY_OT_export_gltf)
