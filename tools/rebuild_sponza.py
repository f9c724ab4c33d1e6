"""Rebuild the Crytek Sponza glTF (KhronosGroup glTF-Sample-Models 2.0/Sponza/glTF; CC BY
3.0, Frank Meinl / Crytek) for ``make bench-real SCENES=sponza`` where its Sponza.bin
cannot be downloaded whole, from two public copies:

- the scene file and its 69 textures from a fork of glTF-Sample-Models (for example
  katagis/glTF-Sample-Models, 2.0/Sponza/glTF), whose Sponza.bin is missing;
- the geometry from the 103 one-primitive pieces ``Sponza0..102.gltf/.bin`` of
  mavens-lab/webxr_latency (Sponza cut into its primitives by the Granite glTF exporter).

Each primitive of Sponza.gltf is matched to the piece with the same vertex count and
bounds (all 103 match; 262,267 triangles), and the new Sponza.gltf points its accessors
into that piece's buffer; the materials, textures and the node's 0.008 scale are
Sponza.gltf's.  The pieces' normals, UVs and tangents are the Granite exporter's, so the
rebuilt scene need not be bit-identical to the original: its Cycles references are its
own (bench_real keys them by geometry).

    python3 tools/rebuild_sponza.py --samples GITDIR --pieces GITDIR [--out DIR]

``GITDIR``: a git directory (or work tree) of each repository, e.g. from a mirror;
``--out`` defaults to ~/.cache/radiosity-bench/sponza (tests/benchmarks/scenes.py's
SPONZA_GLTF).
"""
import argparse
import json
import os
import subprocess


def show(repo, path):
    return subprocess.run(["git", "--git-dir" if repo.endswith(".git") else "-C", repo, "show", f"HEAD:{path}"],
                          capture_output=True, check=True).stdout


def bounds_key(acc):
    return (acc["count"], tuple(round(x, 3) for x in acc["min"]), tuple(round(x, 3) for x in acc["max"]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", required=True, help="git dir of a glTF-Sample-Models fork")
    ap.add_argument("--pieces", required=True, help="git dir of mavens-lab/webxr_latency")
    ap.add_argument("--out", default=os.path.expanduser("~/.cache/radiosity-bench/sponza"))
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    main_gltf = json.loads(show(a.samples, "2.0/Sponza/glTF/Sponza.gltf"))
    prims = main_gltf["meshes"][0]["primitives"]
    pieces = [json.loads(show(a.pieces, f"Sponza{k}.gltf")) for k in range(len(prims))]
    by_key = {}
    for k, d in enumerate(pieces):
        p = d["meshes"][0]["primitives"][0]
        by_key.setdefault(bounds_key(d["accessors"][p["attributes"]["POSITION"]]), []).append(k)
    new = dict(main_gltf, buffers=[], bufferViews=[], accessors=[])
    used, out_prims = set(), []
    for i, p in enumerate(prims):
        key = bounds_key(main_gltf["accessors"][p["attributes"]["POSITION"]])
        cand = [k for k in by_key.get(key, []) if k not in used]
        if not cand:
            raise SystemExit(f"primitive {i}: no piece with its vertex count and bounds")
        k = cand[0]
        used.add(k)
        d = pieces[k]
        dp = d["meshes"][0]["primitives"][0]
        b = len(new["buffers"])
        new["buffers"].append({"byteLength": d["buffers"][0]["byteLength"], "uri": f"Sponza{k}.bin"})
        views = {}
        for vi, v in enumerate(d["bufferViews"]):
            views[vi] = len(new["bufferViews"])
            new["bufferViews"].append(dict(v, buffer=b))

        def accessor(ai):
            new["accessors"].append(dict(d["accessors"][ai], bufferView=views[d["accessors"][ai]["bufferView"]]))
            return len(new["accessors"]) - 1
        q = dict(p, indices=accessor(dp["indices"]))
        q["attributes"] = {n: accessor(dp["attributes"][n]) for n in p["attributes"]}
        out_prims.append(q)
        with open(os.path.join(a.out, f"Sponza{k}.bin"), "wb") as fh:
            fh.write(show(a.pieces, f"Sponza{k}.bin"))
    new["meshes"] = [dict(main_gltf["meshes"][0], primitives=out_prims)]
    with open(os.path.join(a.out, "Sponza.gltf"), "w") as fh:
        json.dump(new, fh)
    for im in main_gltf["images"]:
        with open(os.path.join(a.out, im["uri"]), "wb") as fh:
            fh.write(show(a.samples, "2.0/Sponza/glTF/" + im["uri"]))
    tris = sum(new["accessors"][p["indices"]]["count"] for p in out_prims) // 3
    print(f"wrote {a.out}/Sponza.gltf: {len(out_prims)} primitives, {tris} triangles, {len(main_gltf['images'])} images")


if __name__ == "__main__":
    main()
