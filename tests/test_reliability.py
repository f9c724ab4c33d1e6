"""Issue 16: no silent wrong bakes, no lost edits, the same colors on every machine.

Fault injection through the core, the CLI (a subprocess with the venv's Python) and the
operator: each case asserts the exit status or error, the message, the input file's bytes
and any existing attribute.  Core tests run without bpy; the others skip without it.
"""

import hashlib
import importlib.util
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO, color_array, cornell_box, emission, grid_mesh

from radiosity_addon.core import PatchScene, PointLight, corner_radiance, solve
from radiosity_addon.core.raycast import RayCaster
from radiosity_addon.core.scenes import _box_faces, grid, merge, room_with_boxes

needs_embree = pytest.mark.skipif(importlib.util.find_spec("embreex") is None,
                                  reason="embreex is not installed")


# ---------------------------------------------------------------- helpers
def run_cli(*args, timeout=180, env=None):
    cmd = [sys.executable, "-m", "radiosity_addon.cli"] + [str(a) for a in args]
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout,
                          env=env)


def digest(path):
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).hexdigest()


def last_line(res):
    return res.stderr.strip().splitlines()[-1] if res.stderr.strip() else ""


# ---------------------------------------------------------------- 1. far and huge geometry
def _room_on_ground(ground=None, shift=(0.0, 0.0, 0.0)):
    """A closed 2 m room lit by a panel under its ceiling, on a ground plane of half-size
    ``ground`` 1 cm below its floor (None: no ground); (scene, part of each triangle)."""
    parts = _box_faces([-1, -1, 0], [1, 1, 2], 4, inward=True)
    parts.append(grid([-0.25, -0.25, 1.9], [0, 0.5, 0], [0.5, 0, 0], 1, 1))   # faces down
    if ground:
        parts.append(grid([-ground, -ground, -0.01], [2 * ground, 0, 0], [0, 2 * ground, 0], 1, 1))
    v, t, part = merge(parts)
    rho, em = np.full((len(t), 3), 0.7), np.zeros((len(t), 3))
    em[part == 6], rho[part == 6] = 10.0, 0.0
    return PatchScene(v + np.asarray(shift), t, rho, em, two_sided=True), part


def _wall_means(ps, part):
    sol = solve(ps, seed=1, rays_per_patch=256, tolerance=0.01)
    L = corner_radiance(ps, sol, 30.0, samples=32, seed=1, final_gather=2, gather_samples=64)
    assert np.isfinite(L).all()
    return np.array([L[part == k].mean() for k in range(6)])


@needs_embree
@pytest.mark.parametrize("half_size", [1e5, 1e6])
def test_far_ground_does_not_change_the_room(half_size):
    """Ray offsets follow each point's own precision: a 100 km (or 1000 km) ground under a
    2 m room bakes the room as if the ground were not there, within 1 % (the old offset,
    2e-6 of the largest coordinate, lifted the room's rays 0.2 m / 2 m: ceiling black)."""
    alone = _wall_means(*_room_on_ground())
    with_ground = _wall_means(*_room_on_ground(half_size))
    assert alone.min() > 0.1
    np.testing.assert_allclose(with_ground, alone, rtol=0.01)


@needs_embree
def test_ray_offsets_are_per_point():
    ps, part = _room_on_ground(1e5)
    room = ps.tri_epsilon[part < 6]
    assert room.max() < 1e-5                     # the room's own precision, not the ground's
    pts = np.array([[0.0, 0.0, 1.0], [5e4, 0.0, 0.0], [5e4, 0.0, 0.0]])
    nrm = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    eps = ps.ray_epsilon(pts, nrm)
    assert eps[0] < 1e-5 and eps[1] < 1e-5       # a flat ground is exact in z, far or not
    assert 0.05 < eps[2] < 0.2                   # along x, 5e4 m out: 17 float32 steps

def _open_room():
    """Lights, an emissive panel, a sky (the room has no ceiling) and two-sided faces."""
    ps = room_with_boxes(1200, seed=1)
    keep = ps.centroid[:, 2] < 2.99                      # drop the ceiling: the sky comes in
    keep |= ps.emission.max(axis=1) > 0
    t = ps.triangles[keep]
    return PatchScene(ps.vertices, t, ps.reflectance[keep], ps.emission[keep],
                      lights=[PointLight(position=[5.0, 4.0, 2.0], power=[300.0, 250.0, 200.0])],
                      sky=[0.2, 0.3, 0.4], two_sided=True, two_sided_emission=True)


@needs_embree
def test_colors_do_not_depend_on_thread_count():
    """The same scene, settings and seed give bit-identical patch radiosity and corner
    colors with 1, 2, 3 and 8 threads (lights, sky, emitters, two-sided, final gather)."""
    ps = _open_room()
    ref = None
    for threads in (1, 2, 3, 8):
        sol = solve(ps, seed=3, threads=threads, rays_per_patch=32, tolerance=0.05)
        with RayCaster(ps, threads) as caster:
            L = corner_radiance(ps, sol, 30.0, samples=4, seed=3, caster=caster,
                                final_gather=2, gather_samples=8)
        assert np.isfinite(L).all() and L.max() > 0
        if ref is None:
            ref = (sol.radiosity, L)
            continue
        np.testing.assert_array_equal(sol.radiosity, ref[0], err_msg=f"{threads} threads: radiosity")
        np.testing.assert_array_equal(L, ref[1], err_msg=f"{threads} threads: corner colors")


def _lit_open_box(bpy, n=8):
    """The Cornell box without its front wall, a point lamp and a blue-grey World."""
    obs = cornell_box(bpy, n=n)
    bpy.data.objects.remove(obs.pop("Front"))
    lamp = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "POINT"))
    lamp.data.energy = 40.0
    lamp.location = (0.3, -0.2, 1.2)
    bpy.context.scene.collection.objects.link(lamp)
    world = bpy.data.worlds.new("Sky")
    world.color = (0.2, 0.25, 0.3)
    bpy.context.scene.world = world
    return obs


@pytest.mark.blender
def test_bake_threads_setting_gives_identical_colors(bpy_clean):
    from radiosity_addon.blender.pipeline import BakeError, BakeSettings, bake

    bpy = bpy_clean
    obs = _lit_open_box(bpy)
    scene = bpy.context.scene
    ref = None
    for threads in (1, 2, 3, 8):
        st = BakeSettings.from_scene(scene, rays_per_patch=32, tolerance=0.05, direct_samples=8,
                                     gather_samples=16, show_in_viewport=False, threads=threads)
        bake(scene, settings=st)
        got = {n: color_array(ob.data, "Radiosity").copy() for n, ob in obs.items()}
        if ref is None:
            ref = got
        for n in ref:
            np.testing.assert_array_equal(got[n], ref[n], err_msg=f"{n}, {threads} threads")
    assert hasattr(scene.radiosity, "threads") and scene.radiosity.threads == 0
    with pytest.raises(BakeError, match=r"threads must lie in \[0, 1024\]"):
        BakeSettings.from_scene(scene, threads=-1).validate()


@pytest.mark.blender
@pytest.mark.parametrize("case", ["inf", "1e20", "far"])
def test_precision_running_out_is_named(bpy_clean, case):
    """An object scaled by inf (Blender clamps it to the float maximum), by 1e20, or a room
    1000 km from the origin: the bake warns naming them, never a silent black bake."""
    import math

    from radiosity_addon.blender.pipeline import BakeSettings, bake

    bpy = bpy_clean
    obs = cornell_box(bpy, n=2)
    odd = grid_mesh(bpy, "Odd", (-1, -1, -0.5), (2, 0, 0), (0, 2, 0), 1)
    if case == "far":
        for ob in obs.values():
            ob.location = (1e6, 0.0, 0.0)
    else:
        odd.scale = (math.inf if case == "inf" else 1e20,) * 3
    scene = bpy.context.scene
    report = bake(scene, settings=BakeSettings.from_scene(scene, rays_per_patch=32,
                                                            show_in_viewport=False))
    text = " ".join(report.warnings)
    if case == "far":
        assert "float32 precision runs out" in text and "Floor" in text and "Ceiling" in text
        assert "Odd" not in text.split("runs out")[1]
    else:
        assert "too large or too far from the world origin to ray trace" in text and "Odd" in text
        floor = color_array(obs["Floor"].data, "Radiosity")[:, :3]
        assert np.isfinite(floor).all() and floor.mean() > 0.05      # the room is baked


# ---------------------------------------------------------------- CLI fault injection
@pytest.fixture
def box_file(bpy_clean, tmp_path):
    """A small Cornell box saved as in.blend, with fast settings."""
    bpy = bpy_clean
    cornell_box(bpy, n=2)
    st = bpy.context.scene.radiosity
    st.rays_per_patch, st.tolerance, st.direct_samples, st.gather_samples = 32, 0.05, 8, 16
    src = tmp_path / "in.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src))
    return src


@pytest.mark.blender
@pytest.mark.parametrize("args, message", [
    (["--rays", "99999999999"], "not enough memory for rays per patch 99999999999"),
    (["--direct-samples", "999999999"], "not enough memory for direct samples 999999999"),
    (["--gather-samples", "99999999", "--no-final-gather"], "not enough memory for gather samples"),
])
def test_cli_huge_ray_counts_refused_before_the_bake(box_file, args, message):
    before = digest(box_file)
    res = run_cli(box_file, "--in-place", *args)
    assert res.returncode == 1, res.stderr
    assert message in last_line(res) and "energy left" not in res.stderr
    assert digest(box_file) == before


def run_cli_with(setup, *args, timeout=180):
    """The CLI in a subprocess, after ``setup`` (Python source) ran there: fault injection."""
    code = ("import os, signal, sys, time, bpy\n" + setup +
            "\nfrom radiosity_addon import cli\nsys.stdout.flush()\n"
            "code = getattr(cli, 'run', cli.main)(sys.argv[1:])\nsys.stderr.flush()\nos._exit(code)\n")
    return subprocess.run([sys.executable, "-c", code] + [str(a) for a in args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


_SIGNAL_IN_SAVE = """
@bpy.app.handlers.persistent          # (kept when the CLI opens the file)
def _hit(*_a):
    os.kill(os.getpid(), signal.{sig})
    time.sleep(0.2)
bpy.app.handlers.save_pre.append(_hit)
"""


@pytest.mark.blender
@pytest.mark.parametrize("mode", ["--in-place", "--output"])
def test_cli_ctrl_c_while_saving_exits_130_with_report(box_file, tmp_path, mode):
    target = box_file if mode == "--in-place" else tmp_path / "out.blend"
    args = [mode] if mode == "--in-place" else [mode, target]
    rep = tmp_path / "r.json"
    res = run_cli_with(_SIGNAL_IN_SAVE.format(sig="SIGINT"), box_file, *args, "--report", rep)
    assert res.returncode == 130, res.stderr
    assert "Traceback" not in res.stderr and "KeyboardInterrupt" not in res.stderr
    assert "interrupted" in last_line(res)
    data = json.loads(rep.read_text())
    assert data["interrupted"] is True and data["output"] == str(target)
    # The save completed atomically: the target is a whole baked file, no temporaries.
    assert not [p.name for p in tmp_path.iterdir() if p.name.endswith("@") or ".tmp." in p.name]
    res = run_cli(target, "--quiet", "--rays", "8", "--no-final-gather")   # it opens
    assert res.returncode == 0, res.stderr


@pytest.mark.blender
def test_cli_sigkill_while_saving_leaves_the_file(bpy_clean, tmp_path):
    """SIGKILL while the file is being written (Blender's NAME@ temporary exists): the
    input keeps its bytes, no NAME.blend@ is left, and the next run removes its temporary."""
    import time

    bpy = bpy_clean
    cornell_box(bpy, n=2)
    st = bpy.context.scene.radiosity
    st.rays_per_patch, st.tolerance, st.direct_samples, st.gather_samples = 16, 0.1, 4, 8
    # A big vertex cloud (no faces: not baked) makes the write last long enough to catch.
    me = bpy.data.meshes.new("Cloud")
    me.vertices.add(1_500_000)
    me.vertices.foreach_set("co", np.random.default_rng(0).random(4_500_000).astype(np.float32))
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("Cloud", me))
    src = tmp_path / "in.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src))
    before = digest(src)
    caught = False
    for _attempt in range(3):
        proc = subprocess.Popen([sys.executable, "-m", "radiosity_addon.cli", str(src), "--in-place",
                                 "--quiet"], cwd=REPO, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        while proc.poll() is None:
            if any(n.endswith("@") for n in os.listdir(tmp_path)):
                proc.kill()
                caught = True
                break
            time.sleep(0.0005)
        proc.wait()
        if caught:
            break
        before = digest(src)            # that run completed: its save is the new reference
    assert caught, "the save was never caught in progress"
    assert digest(src) == before
    assert not (tmp_path / "in.blend@").exists()
    res = run_cli(src, "--in-place", "--quiet", "--rays", "8", "--no-final-gather")
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) in (["in.blend"], ["in.blend", "in.blend1"])


@pytest.mark.blender
@pytest.mark.parametrize("target", ["device", "link to /dev/null", "fifo", "dangling"])
def test_cli_output_onto_a_device_or_fifo_is_refused(box_file, tmp_path, target):
    """Never the real /dev/null: code with the bug (run as root) renames it and writes a
    .blend in its place.  A device node of its own (root only), a link to /dev/null (the
    bug moves the link, not the device), a FIFO, a dangling link."""
    import stat

    path = tmp_path / "out.blend"
    if target == "device":
        try:
            os.mknod(path, stat.S_IFCHR | 0o666, os.makedev(1, 3))     # a null device
        except (PermissionError, OSError) as exc:
            pytest.skip(f"cannot make a device node here ({exc})")
    elif target == "link to /dev/null":
        os.symlink("/dev/null", path)
    elif target == "fifo":
        os.mkfifo(path)
    else:
        os.symlink(tmp_path / "missing" / "x.blend", path)
    for opt in ("--output", "--report"):
        res = run_cli(box_file, opt, path, timeout=60)
        assert res.returncode == 2, res.stderr
        assert f"error: {opt} {path}:" in last_line(res), last_line(res)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.blend", "out.blend"]
    kind = os.lstat(path).st_mode
    assert {"device": stat.S_ISCHR, "fifo": stat.S_ISFIFO}.get(target, stat.S_ISLNK)(kind)




# ---------------------------------------------------------------- 5. failed bakes
def _box_with_subsurf(bpy, failure):
    """The Cornell box, Apply Topology Modifiers on, a Subdivision modifier on 'Sub'
    (96 corners -> 384), and one reason for the bake to fail."""
    obs = cornell_box(bpy, n=2, light_strength=0.0 if failure == "nothing emits" else 8.0)
    sub = grid_mesh(bpy, "Sub", (-0.5, -0.5, 0.5), (1, 0, 0), (0, 1, 0), 4)
    sub.modifiers.new("Subdivision", "SUBSURF").levels = 1
    st = bpy.context.scene.radiosity
    st.apply_modifiers, st.rays_per_patch, st.show_in_viewport = True, 16, False
    if failure == "attribute conflict":
        sub.data.attributes.new("Radiosity", "FLOAT", "POINT")
    elif failure == "nan":
        obs["Back"].data.vertices[0].co = (float("nan"), 0.0, 0.0)
    return sub


@pytest.mark.blender
@pytest.mark.parametrize("failure, message", [
    ("nothing emits", "nothing emits"),
    ("attribute conflict", "already has a non-color attribute named 'Radiosity'"),
    ("nan", "NaN"),
])
@pytest.mark.parametrize("how", ["bake", "operator", "refine in place"])
def test_failed_bake_leaves_modifiers_and_meshes(bpy_clean, failure, message, how):
    from radiosity_addon.blender.pipeline import BakeError, bake

    bpy = bpy_clean
    sub = _box_with_subsurf(bpy, failure)
    if how == "refine in place":
        bpy.context.scene.radiosity.refine = "IN_PLACE"
    mesh, corners = sub.data.name, len(sub.data.loops)
    assert corners == 64
    if how == "operator":
        with pytest.raises(RuntimeError, match=message):
            bpy.ops.radiosity.bake()
    else:
        with pytest.raises(BakeError, match=message):
            bake()
    assert [m.type for m in sub.modifiers] == ["SUBSURF"]
    assert sub.data.name == mesh and len(sub.data.loops) == corners
    if failure == "attribute conflict":
        attr = sub.data.attributes["Radiosity"]
        assert (attr.data_type, attr.domain) == ("FLOAT", "POINT")


@pytest.mark.blender
def test_apply_modifiers_still_bakes(bpy_clean):
    from radiosity_addon.blender.pipeline import bake

    bpy = bpy_clean
    sub = _box_with_subsurf(bpy, None)
    report = bake()
    assert not sub.modifiers and len(sub.data.loops) == 256
    assert "applied topology-changing modifiers: Sub" in report.warnings
    assert color_array(sub.data, "Radiosity")[:, :3].max() > 0


# ---------------------------------------------------------------- 8. and the cases that held
@pytest.fixture
def baked_file(bpy_clean, tmp_path):
    """A box whose Floor already holds a 'Radiosity' attribute of known values."""
    bpy = bpy_clean
    obs = cornell_box(bpy, n=2)
    st = bpy.context.scene.radiosity
    st.rays_per_patch, st.tolerance, st.direct_samples, st.gather_samples = 16, 0.1, 4, 8
    me = obs["Floor"].data
    attr = me.color_attributes.new("Radiosity", "FLOAT_COLOR", "CORNER")
    attr.data.foreach_set("color", np.full(len(me.loops) * 4, 0.25, np.float32))
    src = tmp_path / "in.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src))
    return src


def _nan_vertex(bpy):
    bpy.data.objects["Back"].data.vertices[0].co = (float("nan"), 0.0, 0.0)


def _no_light(bpy):
    bpy.data.objects["Light"].data.materials[0].node_tree.nodes["Emission"].inputs[
        "Strength"].default_value = 0.0


def _edit_mode(bpy):
    ob = bpy.data.objects["Floor"]
    bpy.context.view_layer.objects.active = ob
    ob.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    _no_light(bpy)                        # and then a failure: the file is still untouched


@pytest.mark.blender
@pytest.mark.parametrize("change, args, status, message", [
    (None, ["--attribute", "a" * 64], 2, "the attribute name is too long: 64 bytes, at most 63"),
    (None, ["--attribute", "é" * 32], 2, "the attribute name is too long: 64 bytes"),
    (None, ["--ray", "10"], 2, "unrecognized arguments: --ray 10"),
    (None, ["--thread", "2"], 2, "unrecognized arguments: --thread 2"),
    (None, ["--threads", "-1"], 2, "threads must lie in [0, 1024]"),
    (None, ["--rays", "0"], 2, "rays per patch must be at least 1"),
    (None, ["--exposure", "nan"], 2, "exposure must lie in [-30, 30]"),
    (None, ["--attribute", "position"], 2, "'position' is a name Blender reserves"),
    (None, ["--max-memory-gb", "0.00001"], 1, "scene too large"),
    (_nan_vertex, [], 1, "NaN"),
    (_no_light, [], 1, "nothing emits"),
    (_edit_mode, [], 1, "nothing emits"),
])
def test_cli_failures_leave_file_and_attribute(bpy_clean, baked_file, change, args, status, message):
    bpy = bpy_clean
    if change is not None:
        bpy.ops.wm.open_mainfile(filepath=str(baked_file))
        change(bpy)
        bpy.ops.wm.save_mainfile()
    before = digest(baked_file)
    res = run_cli(baked_file, "--in-place", *args)
    assert res.returncode == status, res.stderr
    assert message in last_line(res), last_line(res)
    assert "Traceback" not in res.stderr
    assert digest(baked_file) == before
    bpy.ops.wm.open_mainfile(filepath=str(baked_file))
    np.testing.assert_array_equal(color_array(bpy.data.objects["Floor"].data, "Radiosity"), 0.25)


@pytest.mark.blender
@pytest.mark.parametrize("what, message", [
    ("folder", "is a folder, not a .blend file"),
    ("missing", "file not found"),
    ("corrupt", "cannot open"),
    ("empty", "cannot open"),
])
def test_cli_bad_input_paths(tmp_path, what, message):
    path = tmp_path / ("in.blend" if what != "folder" else "scenes.blend")
    if what == "folder":
        path.mkdir()
    elif what == "corrupt":
        path.write_bytes(b"BLENDER-v300" + os.urandom(2000))
    elif what == "empty":
        path.write_bytes(b"")
    res = run_cli(path, "--in-place")
    assert res.returncode == 2, res.stderr
    assert message in last_line(res) and "Traceback" not in res.stderr
    if what in ("corrupt", "empty"):
        assert sorted(p.name for p in tmp_path.iterdir()) == ["in.blend"]


# ---------------------------------------------------------------- 7. set-up without 3.11
@pytest.mark.skipif(not os.path.exists("/usr/bin/make") and not os.path.exists("/bin/make"),
                    reason="no make")
@pytest.mark.parametrize("pythons, expect", [
    ({"python3.11": "3.11", "python3": "3.12"}, "make: Python 3.11 (python3.11) with requirements.txt"),
    ({"python3": "3.11"}, "make: Python 3.11 (python3) with requirements.txt"),
    ({"python3": "3.12", "python3.13": "3.13"},
     "make: Python 3.13 (python3.13) with requirements-bpy53.txt"),
    ({"python3": "3.13"}, "make: Python 3.13 (python3) with requirements-bpy53.txt"),
    ({"python3": "3.12"}, "no Python 3.11 or 3.13 found: install Python 3.11 (for bpy 5.0) or "
                          "Python 3.13 (for bpy 5.3)"),
    ({}, "no Python 3.11 or 3.13 found: install"),
])
def test_makefile_picks_python_and_requirements(tmp_path, pythons, expect):
    """`make` takes Python 3.11 with requirements.txt, else Python 3.13 with the bpy 5.3
    requirements, else stops with one line saying what to install (fake interpreters on
    an otherwise empty PATH)."""
    for name, version in pythons.items():
        p = tmp_path / name
        p.write_text(f"#!/bin/sh\necho {version}\n")
        p.chmod(0o755)
    make = "/usr/bin/make" if os.path.exists("/usr/bin/make") else "/bin/make"
    res = subprocess.run([make, "-s", "-C", REPO, "which-python"], capture_output=True, text=True,
                         env={"PATH": str(tmp_path), "HOME": str(tmp_path)}, timeout=60)
    out = (res.stdout + res.stderr).strip().splitlines()
    assert len(out) == 1, out
    assert expect in out[0]
    assert res.returncode == (0 if expect.startswith("make: Python") else 2)


@pytest.mark.blender
def test_object_of_only_degenerate_faces_is_named(bpy_clean):
    """Found by `make fuzz`: such an object was written black without a word."""
    from radiosity_addon.blender.pipeline import BakeSettings, bake

    bpy = bpy_clean
    cornell_box(bpy, n=2)
    me = bpy.data.meshes.new("Sliver")
    me.from_pydata([(0, 0, 1), (0.5, 0, 1), (1, 0, 1)], [], [(0, 1, 2)])
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("Sliver", me))
    scene = bpy.context.scene
    report = bake(scene, settings=BakeSettings.from_scene(scene, rays_per_patch=16,
                                                            show_in_viewport=False))
    assert any("only zero-area (degenerate) faces" in w and "Sliver" in w for w in report.warnings)
