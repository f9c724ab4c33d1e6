"""Headless radiosity bake.

    python -m radiosity_addon.cli scene.blend [options]            (bpy wheel)
    blender --background scene.blend --python-exit-code 1 \\
            --python radiosity_addon/cli.py -- [options]           (Blender binary)

Settings saved in the .blend (Scene.radiosity) are the defaults; options override them.
Without --output the input file is overwritten only with --in-place (with neither, the
bake runs and nothing is saved).  Progress goes to stderr.

Exit codes: 0 success; 1 the bake failed or could not be saved (one-line reason on
stderr); 2 bad command line, missing or unreadable .blend; 130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import signal
import stat
import sys
import time

if __package__:
    from . import settings as _schema
else:  # run as a script file: make `radiosity_addon` importable
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from radiosity_addon import settings as _schema

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.print_usage(sys.stderr)
        self.exit(EXIT_USAGE, f"radiosity: error: {message}\n")


def build_parser(settings=_schema.SETTINGS):
    p = _Parser(
        prog="python -m radiosity_addon.cli", allow_abbrev=False,
        description="Bake radiosity into mesh color attributes of a .blend file, headless.",
        epilog=_schema.presets_text() + "  Exit codes: 0 ok, 1 bake failed, 2 bad arguments or file.",
    )
    p.add_argument("blend", nargs="?", help="the .blend file (omit inside Blender with a file loaded)")
    out = p.add_argument_group("output")
    out.add_argument("--output", "-o", metavar="OUT.blend", help="save the baked file here")
    out.add_argument("--in-place", action="store_true", help="overwrite the input .blend")
    out.add_argument("--report", metavar="REPORT.json", help="write bake statistics as JSON")
    out.add_argument("--export-gltf", metavar="OUT.glb",
                     help="after the bake, write the baked objects as glTF (.glb, or .gltf with "
                     "separate files): baked colors as COLOR_0, unlit materials")
    out.add_argument("--gltf-colors", choices=["float", "16bit", "8bit"], default="float",
                     help="COLOR_0 as linear floats (default; values above 1 survive) or normalized "
                     "integers under an exposure that fits them")
    out.add_argument("--quiet", "-q", action="store_true", help="no progress lines")
    b = p.add_argument_group("bake settings (default: the values saved in the file)")
    b.add_argument("--scene", help="scene name (default: the file's active scene)")
    r = p.add_argument_group("mesh refinement (add vertices where the light changes)")
    # One option per setting of the schema (radiosity_addon/settings.py), dest = its name.
    _schema.add_cli_options({"bake": b, "refine": r}, settings)
    return p


def _argv(argv):
    if argv is not None:
        return list(argv)
    args = sys.argv
    if "--" in args:
        return args[args.index("--") + 1:]
    if os.path.basename(args[0]).lower().startswith("blender"):
        return []   # inside the Blender binary: its own arguments are not ours
    return args[1:]


def _say(msg):
    print(f"radiosity: {msg}", file=sys.stderr, flush=True)


def settings_overrides(args, presets=None, settings=_schema.SETTINGS):
    """BakeSettings fields set on the command line, from the schema's options (and
    ``show_in_viewport`` off: headless, the file's view settings are left alone).
    ``presets``: unused, the schema's quality presets apply (kept for old callers)."""
    return _schema.cli_overrides(args, settings)


def progress_line(info, tolerance, max_seconds=0.0):
    """One progress line: the solve's energy left, or a shade step's share done; with the
    time left when it can be told."""
    from .core import StageProgress, eta_seconds
    bake = getattr(info, "refine_bake", None)
    head = f"refinement bake {bake}: " if bake else ""
    if isinstance(info, StageProgress):
        if info.stage in ("prepare", "write"):             # no rays: its start and end
            return head + f"{info.stage}: {info.step}" + (
                f" ({info.seconds:.1f} s)" if info.fraction >= 1 else " ...")
        left = "" if info.eta is None else f", ~{info.eta:.0f} s left"
        return (head + f"{info.stage} ({info.step}): {100 * info.fraction:3.0f}%, "
                f"{info.rays / 1e6:.1f}M rays, {info.seconds:.1f} s{left}")
    eta = eta_seconds(info.residual, tolerance, info.seconds, max_seconds)
    left = "" if eta is None else f", ~{eta:.0f} s left"
    return (head + f"solve: {100 * info.residual:6.2f}% energy left, {info.shots} shots, "
            f"{info.rays / 1e6:.2f}M rays, {info.seconds:.1f} s{left}")


def _unwritable(path):
    """Why a file cannot be written at ``path`` (None if it can, or if no path)."""
    if not path:
        return None
    path = os.path.abspath(path)
    folder = os.path.dirname(path)
    if os.path.isdir(path):
        return "is a folder"
    if os.path.lexists(path):
        try:
            mode = os.stat(path).st_mode
        except OSError as exc:
            return f"cannot be read ({exc.strerror or exc})"
        if not stat.S_ISREG(mode):
            return "is not a regular file (a device, FIFO or socket): refused"
    if not os.path.isdir(folder):
        return f"the folder {folder} does not exist"
    if not os.access(folder, os.W_OK) or (os.path.exists(path) and not os.access(path, os.W_OK)):
        return "permission denied"
    return None


def _write_report(path, data):
    with open(path, "w") as fh:
        json.dump(data, fh, indent=2, default=float)


class _HeldSignals:
    """SIGINT and SIGTERM held back (and remembered in ``.got``) while a file is written
    and renamed into place, so that the user's file is either the old or the new one."""

    def __enter__(self):
        self.got, self._old = None, {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._note)
            except (ValueError, OSError):      # not the main thread: nothing to hold
                pass
        return self

    def _note(self, signum, _frame):
        self.got = self.got or signum

    def __exit__(self, *exc):
        for sig, handler in self._old.items():
            signal.signal(sig, handler)
        return False


def _temp_name(target):
    folder, name = os.path.split(target)
    return os.path.join(folder, f".{name}.radiosity-{os.getpid()}.tmp.blend")


def _remove_stale_temps(target):
    """Temporary files beside ``target`` left by a killed run (its process is gone)."""
    folder, name = os.path.split(target)
    for p in glob.glob(os.path.join(glob.escape(folder), f".{glob.escape(name)}.radiosity-*.tmp.blend*")):
        try:
            pid = int(os.path.basename(p)[len(name) + 12:].split(".", 1)[0])
        except ValueError:
            continue
        try:
            os.kill(pid, 0)
            continue                           # still running
        except ProcessLookupError:
            pass
        except OSError:
            continue
        try:
            os.remove(p)
        except OSError:
            pass


def save_atomic(bpy, target, backup=False):
    """Save the open file to ``target``: written beside it under a temporary name, then
    renamed over it, so an interrupted or killed save leaves ``target`` as it was.
    ``backup``: keep the old ``target`` as ``target + "1"`` (Blender's Save Versions)."""
    target = os.path.abspath(target)
    _remove_stale_temps(target)
    tmp = _temp_name(target)
    try:
        bpy.ops.wm.save_as_mainfile(filepath=tmp, check_existing=False, copy=True)
        if backup and os.path.isfile(target):
            shutil.copy2(target, tmp + "1")
            os.replace(tmp + "1", target + "1")
        os.replace(tmp, target)
    finally:
        for p in (tmp, tmp + "@", tmp + "1"):
            if os.path.lexists(p):
                try:
                    os.remove(p)
                except OSError:
                    pass


class _Exit(Exception):
    """Leave :func:`main` with this exit code (its message already said)."""

    def __init__(self, code):
        super().__init__(code)
        self.code = code


def _fail(msg, code=EXIT_USAGE):
    _say(msg)
    return _Exit(code)


def main(argv=None):
    args = build_parser().parse_args(_argv(argv))
    try:
        bpy, register, pipeline = _import_blender(args)
        src = _open_blend(bpy, args)
        if not hasattr(bpy.types.Scene, "radiosity"):
            register()
        scene, view_layer = _choose_scene(bpy, args, src)
        settings = pipeline.BakeSettings.from_scene(scene, **settings_overrides(args))
        _check_before_bake(pipeline, args, settings, src)
        t0 = time.perf_counter()
        report = _bake(pipeline, scene, view_layer, settings, args, src)
        for w in report.warnings:
            _say(f"warning: {w}")
        with _HeldSignals() as held:
            saved = _save(bpy, args, src)
        gltf_result = None
        if args.export_gltf and not held.got:
            gltf_result = _export_gltf(args, scene, view_layer, settings)
    except _Exit as done:
        return done.code
    if args.report:
        data = dict(report.to_dict(), ok=held.got is None, input=src, output=saved, gltf=gltf_result,
                    total_seconds=time.perf_counter() - t0,
                    settings={k: v for k, v in vars(settings).items()})
        if held.got:
            data.update(interrupted=True, error="interrupted")
        _write_report(args.report, data)
    _say(report.summary() + (f"; saved {saved}" if saved else ""))
    if held.got:
        _say("error: interrupted" + (f" after the save completed ({saved} is the whole baked file)"
                                     if saved else ""))
        return EXIT_INTERRUPTED
    return EXIT_OK


def _import_blender(args):
    """(bpy, register, pipeline), or _Exit when bpy is missing or the options clash."""
    if args.output and args.in_place:
        raise _fail("error: --output and --in-place exclude each other")
    try:
        import bpy
    except ImportError as exc:
        raise _fail(f"error: bpy is not available ({exc}); run inside Blender or install the bpy wheel")
    if __package__:
        from . import register
        from .blender import pipeline
    else:
        from radiosity_addon import register
        from radiosity_addon.blender import pipeline
    return bpy, register, pipeline


def _open_blend(bpy, args):
    """Open ``args.blend`` (or keep the file Blender has loaded): its path."""
    if args.blend:
        path = os.path.abspath(args.blend)
        if os.path.isdir(path):
            raise _fail(f"error: {args.blend} is a folder, not a .blend file")
        if not os.path.isfile(path):
            raise _fail(f"error: file not found: {args.blend}" if not os.path.lexists(path) else
                        f"error: {args.blend} is not a regular file")
        try:
            bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
        except RuntimeError as exc:
            raise _fail(f"error: cannot open {args.blend}: {str(exc).strip().splitlines()[-1]}")
    elif not bpy.data.filepath:
        raise _fail("error: no .blend file given")
    return bpy.data.filepath


def _choose_scene(bpy, args, src):
    """(scene, view layer) to bake: ``--scene`` or the file's active one."""
    scene = bpy.context.scene
    if args.scene:
        scene = bpy.data.scenes.get(args.scene)
        if scene is None:
            raise _fail(f"error: no scene named {args.scene!r} in {os.path.basename(src)}")
    view_layer = bpy.context.view_layer if scene == bpy.context.scene else scene.view_layers[0]
    return scene, view_layer


def _check_before_bake(pipeline, args, settings, src):
    """Bad settings and unwritable paths fail now, before the bake, not after it."""
    try:
        settings.validate()
    except pipeline.BakeError as exc:
        _say(f"error: {exc}")
        if args.report and not _unwritable(args.report):
            _write_report(args.report, {"ok": False, "error": str(exc), "input": src})
        raise _Exit(EXIT_USAGE)
    if args.export_gltf and args.gltf_colors != "float" and not args.export_gltf.lower().endswith(".glb"):
        raise _fail("error: --gltf-colors 16bit/8bit need a .glb file for --export-gltf")
    if args.output and os.path.abspath(args.output) == os.path.abspath(src) and not args.in_place:
        raise _fail("error: --output is the input file; pass --in-place to overwrite it")
    for opt, target in (("--output", args.output), ("--report", args.report),
                        ("--export-gltf", args.export_gltf)):
        problem = _unwritable(target)
        if problem:
            raise _fail(f"error: {opt} {target}: {problem}")


def _progress_printer(args, settings):
    """The bake's progress callback: a line every 2 s, and one as each part begins."""
    last = [0.0, ""]

    def progress(info):
        now = time.perf_counter()
        step = getattr(info, "step", "solve")
        if not args.quiet and (now - last[0] >= 2.0 or step != last[1]):
            last[0], last[1] = now, step
            _say(progress_line(info, settings.tolerance, settings.max_seconds))
        return None
    return progress


def _bake(pipeline, scene, view_layer, settings, args, src):
    """The bake's report; a failed or interrupted bake writes its report and exits."""
    try:
        return pipeline.bake(scene, view_layer, settings, _progress_printer(args, settings))
    except pipeline.BakeError as exc:
        _say(f"error: {exc}")
        if args.report:
            _write_report(args.report, {"ok": False, "error": str(exc), "input": src})
        raise _Exit(EXIT_FAILED)
    except KeyboardInterrupt:
        _say("error: interrupted; nothing saved")
        if args.report:
            _write_report(args.report, {"ok": False, "error": "interrupted", "interrupted": True,
                                        "input": src, "output": None})
        raise _Exit(EXIT_INTERRUPTED)


def _save(bpy, args, src):
    """Save the baked file (``--output`` or ``--in-place``): its path, or None."""
    saved = None
    try:
        if args.output:
            saved = os.path.abspath(args.output)
            save_atomic(bpy, saved)
        elif args.in_place:
            saved = src
            versions = getattr(getattr(bpy.context.preferences, "filepaths", None), "save_version", 0)
            save_atomic(bpy, src, backup=bool(versions))
        else:
            _say("note: nothing saved (pass --output FILE or --in-place)")
    except (RuntimeError, OSError) as exc:
        raise _fail(f"error: cannot save {saved}: {str(exc).strip().splitlines()[-1]}", EXIT_FAILED)
    return saved


def _export_gltf(args, scene, view_layer, settings):
    """``--export-gltf``: the exporter's result (path, warnings, ...)."""
    if __package__:
        from .blender import gltf as _gltf
    else:
        from radiosity_addon.blender import gltf as _gltf
    try:
        gltf_result = _gltf.export_gltf(
            args.export_gltf, scene, view_layer, attribute_name=settings.attribute_name,
            content=settings.content, selected_only=settings.selected_only,
            colors={"float": "FLOAT", "16bit": "UNORM16", "8bit": "UNORM8"}[args.gltf_colors])
    except _gltf.GltfError as exc:
        raise _fail(f"error: {exc}", EXIT_FAILED)
    for w in gltf_result["warnings"]:
        _say(f"warning: {w}")
    _say(f"exported glTF {gltf_result['path']}")
    return gltf_result


def run(argv=None):
    """main(), with Ctrl-C anywhere (opening the file, registering) exiting 130."""
    try:
        return main(argv)
    except KeyboardInterrupt:
        _say("error: interrupted; nothing saved")
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    code = run()
    if "bpy" in sys.modules and not sys.modules["bpy"].app.binary_path:
        # The bpy 4.2 wheel crashes at interpreter exit once a property with an update/get
        # callback was registered (5.0 and 5.3 exit cleanly): leave without the teardown.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)
