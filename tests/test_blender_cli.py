"""The headless CLI, run in a subprocess with the venv's Python (bpy wheel)."""

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO, color_array, cornell_box, emission, grid_mesh

pytest.importorskip("bpy")
pytestmark = pytest.mark.blender


def run_cli(*args, module=True, timeout=120):
    cmd = [sys.executable, "-m", "radiosity_addon.cli"] if module else \
        [sys.executable, os.path.join(REPO, "radiosity_addon", "cli.py")]
    return subprocess.run(cmd + [str(a) for a in args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


def digest(path):
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).hexdigest()


def save_cornell(bpy, path, **st):
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    cornell_box(bpy, n=4)
    s = bpy.context.scene.radiosity
    s.rays_per_patch = 48
    s.tolerance = 0.03
    for k, v in st.items():
        setattr(s, k, v)
    bpy.ops.wm.save_as_mainfile(filepath=str(path))


def test_cli_output_equals_in_process_bake(bpy_clean, tmp_path):
    from radiosity_addon.blender.pipeline import bake

    bpy = bpy_clean
    src, out, rep = tmp_path / "in.blend", tmp_path / "out.blend", tmp_path / "report.json"
    save_cornell(bpy, src)
    before = digest(src)
    res = run_cli(src, "--output", out, "--report", rep, "--seed", 7)
    assert res.returncode == 0, res.stderr
    assert "energy left" in res.stderr                 # progress on stderr
    assert digest(src) == before                       # input untouched without --in-place

    bpy.ops.wm.open_mainfile(filepath=str(src))
    st = bpy.context.scene.radiosity
    st.seed = 7
    bake()
    ref = {n: color_array(bpy.data.objects[n].data, "Radiosity").copy() for n in ("Floor", "Left", "Light")}
    bpy.ops.wm.open_mainfile(filepath=str(out))
    for n, want in ref.items():
        np.testing.assert_array_equal(color_array(bpy.data.objects[n].data, "Radiosity"), want)

    data = json.loads(rep.read_text())
    assert data["ok"] and data["patches"] == 6 * 32 + 2 and data["rays"] > 0 and data["shots"] > 0
    assert data["residual"] <= 0.03 and data["seconds"] > 0
    per = {o["name"]: o for o in data["objects"]}
    assert per["Floor"]["triangles"] == 32 and per["Floor"]["written"]
    assert data["settings"]["seed"] == 7 and data["settings"]["rays_per_patch"] == 48
    # Where the time went: every stage, with its seconds and rays, in the report and in
    # the final line; and a progress line as each part of the shade stage begins.
    names = [p["name"] for p in data["phases"]]
    assert names[:2] == ["export", "solve"] and names[-1] == "write"
    assert "direct light" in names and any(n.startswith("gather") for n in names)
    assert data["rays"] == data["solve_rays"] + data["shade_rays"] and data["shade_rays"] > 0
    assert data["shade_seconds"] > 0 and data["shading_points"] > 0
    assert "shade (direct light)" in res.stderr and "shade (gather 2/2)" in res.stderr
    assert "prepare: export" in res.stderr and "prepare: exported" in res.stderr
    assert "write: writing the colors" in res.stderr
    assert "shade " in res.stderr.strip().splitlines()[-1] and "solve " in res.stderr.strip().splitlines()[-1]


def test_cli_options_override_saved_settings_and_in_place(bpy_clean, tmp_path):
    bpy = bpy_clean
    src = tmp_path / "in.blend"
    save_cornell(bpy, src, attribute_name="Saved", domain="POINT")
    res = run_cli(src, "--in-place", "--quality", "draft", "--type", "byte", "--quiet", module=False)
    assert res.returncode == 0, res.stderr
    assert "energy left" not in res.stderr
    bpy.ops.wm.open_mainfile(filepath=str(src))
    attr = bpy.data.objects["Floor"].data.color_attributes["Saved"]     # saved name, saved domain
    assert (attr.domain, attr.data_type) == ("POINT", "BYTE_COLOR")
    res = run_cli(src, "--attribute", "Other", "--domain", "corner")     # nothing saved
    assert res.returncode == 0 and "nothing saved" in res.stderr
    bpy.ops.wm.open_mainfile(filepath=str(src))
    assert "Other" not in bpy.data.objects["Floor"].data.color_attributes


def test_cli_help():
    res = run_cli("--help")
    assert res.returncode == 0
    for opt in ("--output", "--in-place", "--report", "--quality", "--seed", "--attribute",
                "--domain", "--selected-only", "--direct-samples"):
        assert opt in res.stdout
    assert "draft = 64 rays/patch" in " ".join(res.stdout.split())


def test_cli_missing_file_and_unknown_option(tmp_path):
    res = run_cli(tmp_path / "nope.blend")
    assert res.returncode == 2 and "file not found" in res.stderr.splitlines()[-1]
    res = run_cli(tmp_path / "nope.blend", "--bogus")
    assert res.returncode == 2 and "unrecognized arguments: --bogus" in res.stderr.splitlines()[-1]
    res = run_cli()
    assert res.returncode == 2 and "no .blend file given" in res.stderr.splitlines()[-1]


@pytest.mark.parametrize("args, message", [
    (["--exposure", "nan"], "exposure must lie in [-30, 30]"),
    (["--exposure", "1e6"], "exposure must lie in [-30, 30]"),
    (["--time-limit", "-1"], "time limit must be >= 0"),
    (["--seed", "-1"], "seed must be >= 0"),
    (["--max-memory-gb", "-1"], "memory limit must be >= 0"),
    (["--smoothing-angle", "400"], "smoothing angle must lie in [0, 180]"),
    (["--attribute", "material_index"], "'material_index' is a name Blender reserves"),
    (["--attribute", ".select_vert"], "starting with '.' are Blender's internal data"),
    (["--attribute", "uv_seam"], "'uv_seam' is a name Blender reserves"),
    (["--report", "{tmp}/missing/r.json"], "does not exist"),
    (["-o", "{tmp}/missing/out.blend"], "does not exist"),
    (["-o", "{tmp}/in.blend"], "--output is the input file; pass --in-place"),
])
def test_cli_bad_settings_fail_before_baking(bpy_clean, tmp_path, args, message):
    """Bad values and unwritable paths are refused up front (exit 2, nothing baked or
    saved), not after a whole bake."""
    bpy = bpy_clean
    cornell_box(bpy, n=2)
    src = tmp_path / "in.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src))
    before = digest(src)
    res = run_cli(src, *[a.format(tmp=tmp_path) for a in args])
    assert res.returncode == 2, res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith("radiosity: error: ") and message in last, last
    assert "energy left" not in res.stderr and digest(src) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.blend"]


def _no_meshes(bpy):
    bpy.context.scene.collection.objects.link(bpy.data.objects.new("Empty", None))


def _nothing_emits(bpy):
    cornell_box(bpy, n=2, light_strength=0.0)


def _degenerate(bpy):
    me = bpy.data.meshes.new("Flat")
    me.from_pydata([(0, 0, 0), (1, 0, 0), (2, 0, 0)], [], [(0, 1, 2)])
    ob = bpy.data.objects.new("Flat", me)
    me.materials.append(emission(bpy, "E", (1, 1, 1), 1.0))
    bpy.context.scene.collection.objects.link(ob)


def _big(bpy):
    cornell_box(bpy, n=2)


@pytest.mark.parametrize("build, args, message", [
    (_no_meshes, [], "no mesh objects"),
    (_nothing_emits, [], "nothing emits: add an emissive material, a light or a world color"),
    (_degenerate, [], "all faces are degenerate"),
    (_big, ["--max-memory-gb", "0.0001"], "scene too large: 50 patches need about"),
])
def test_cli_bad_input_exits_nonzero_and_leaves_file(bpy_clean, tmp_path, build, args, message):
    bpy = bpy_clean
    build(bpy)
    src = tmp_path / "in.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src))
    before = digest(src)
    res = run_cli(src, "--in-place", "--report", tmp_path / "r.json", *args)
    assert res.returncode == 1, res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith("radiosity: error: ") and message in last
    assert digest(src) == before
    assert json.loads((tmp_path / "r.json").read_text())["ok"] is False


def test_cli_linked_object_skipped_with_warning(bpy_clean, tmp_path):
    bpy = bpy_clean
    grid_mesh(bpy, "LinkedWall", (-1, -1, 0), (2, 0, 0), (0, 2, 0), 2, None)
    lib = tmp_path / "lib.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(lib))
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    with bpy.data.libraries.load(str(lib), link=True) as (_src, dst):
        dst.objects = ["LinkedWall"]
    bpy.context.scene.collection.objects.link(dst.objects[0])
    cornell_box(bpy, n=2)
    src, out = tmp_path / "in.blend", tmp_path / "out.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src))
    res = run_cli(src, "--output", out, "--rays", 16)
    assert res.returncode == 0, res.stderr
    assert "warning: not baked (linked from a library (read-only)): LinkedWall" in res.stderr
    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert "Radiosity" in bpy.data.objects["Floor"].data.color_attributes


def test_cli_object_in_edit_mode(bpy_clean, tmp_path):
    bpy = bpy_clean
    obs = cornell_box(bpy, n=2)
    floor = obs["Floor"]
    bpy.context.view_layer.objects.active = floor
    floor.select_set(True)
    bpy.ops.object.mode_set(mode="EDIT")
    src, out = tmp_path / "in.blend", tmp_path / "out.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src))
    res = run_cli(src, "--output", out, "--rays", 16)
    assert res.returncode == 0, res.stderr
    assert "left Edit Mode to bake (edits kept): Floor" in res.stderr
    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert "Radiosity" in bpy.data.objects["Floor"].data.color_attributes


def test_cli_two_sided_emission_flag():
    from radiosity_addon import cli

    p = cli.build_parser()
    assert cli.settings_overrides(p.parse_args(["x.blend", "--no-two-sided-emission"]), {})[
        "two_sided_emission"] is False
    assert cli.settings_overrides(p.parse_args(["x.blend", "--two-sided-emission"]), {})[
        "two_sided_emission"] is True
    assert "two_sided_emission" not in cli.settings_overrides(p.parse_args(["x.blend"]), {})
    assert cli.settings_overrides(p.parse_args(["x.blend", "--no-two-sided"]), {})["two_sided"] is False
    assert "two_sided" not in cli.settings_overrides(p.parse_args(["x.blend"]), {})


@pytest.mark.parametrize("name, meshes", [("cornell_box", 8), ("courtyard", 15)])
def test_demo_files_open_in_this_blender(bpy_clean, name, meshes):
    """The demo files are saved by the oldest supported Blender (4.2), so every
    supported version (test-compat runs this on 4.2 and 5.3 too) can open them."""
    bpy = bpy_clean
    bpy.ops.wm.open_mainfile(filepath=os.path.join(REPO, "demo_blend", f"{name}.blend"))
    assert sum(ob.type == "MESH" for ob in bpy.data.objects) == meshes
    assert bpy.data.version[:2] == (4, 2)
