# SPDX-License-Identifier: GPL-3.0-or-later
"""Direct and indirect light per object against Cycles, apart (printed numbers, not a test).

    .venv/bin/python tests/benchmarks/bench_split.py [scene ...] [--samples N]
    make bench-split [SPLIT="cornell_blocks_n8 cornell_blocks_n8_drop50"]

The per-vertex error of bench-real says how far a bake is from Cycles; this says which
half of the light is off.  For each scene (tests/benchmarks/scenes.py, built into
$RSCENES) and each mesh that does not emit:

- Cycles: a full bake (32 bounces) and a direct-only bake (0 bounces), two seeds each,
  POINT domain, cached in $BENCH_CACHE (~/.cache/radiosity-bench/); Cycles' indirect is
  their difference;
- the add-on at default settings, in this process (BakeJob: prepare, solve, shade), its
  direct part from ``corner_radiance(direct_out=...)`` and the rest as its indirect;
- per object: the mean of the vertices' RGB sums of each part, and their ratio.

Scene variants of scenes.py: ``cornell_blocks_n8_drop50`` hangs Cornell's light 5 cm
under the ceiling instead of 0.5 mm, ``cornell_coarse_drop50`` the same for the one-quad
box (2.8 mm as distributed).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
TESTS = os.path.dirname(HERE)
ROOT = os.path.dirname(TESTS)
for p in (HERE, TESTS, ROOT):
    if p not in sys.path:
        sys.path.insert(0, p)

import bpy  # noqa: E402

import scenes  # noqa: E402
from bench_real import CACHE, geometry_key, targets  # noqa: E402
from cycles_ref import cycles_bake  # noqa: E402

SEEDS = (1, 2)
#: Cycles samples per bake; the one-quad box's few vertices are cheap, so it takes more.
SAMPLES = {"cornell_coarse": 8192, "cornell_coarse_drop50": 8192, "cornell_coarse_smooth": 8192}
SPLIT_KEY = 1


def cycles_parts(path, name, samples):
    """{"full" | "direct": {object: (N,3)}} averaged over the seeds, cached."""
    out = {}
    for part, bounces in (("full", 32), ("direct", 0)):
        per_seed = []
        for seed in SEEDS:
            bpy.ops.wm.open_mainfile(filepath=path)
            obs = targets()
            key = hashlib.sha1(f"split{SPLIT_KEY} {part} {geometry_key(obs, samples, seed)}".encode()).hexdigest()[:16]
            f = os.path.join(CACHE, f"split_{name}_{key}.npz")
            if os.path.exists(f):
                z = np.load(f, allow_pickle=False)
                per_seed.append({str(n): z[f"o{i}"] for i, n in enumerate(z["names"])})
                continue
            ref = cycles_bake(bpy, obs, samples=samples, seed=seed, bounces=bounces)
            os.makedirs(CACHE, exist_ok=True)
            names = list(ref)
            np.savez_compressed(f, names=np.array(names), **{f"o{i}": ref[n] for i, n in enumerate(names)})
            per_seed.append(ref)
        out[part] = {n: 0.5 * (per_seed[0][n] + per_seed[1][n]) for n in per_seed[0]}
    return out


def addon_parts(path):
    """{"full" | "direct": {object: (N,3)}}: the add-on's bake at default settings."""
    from radiosity_addon.blender.pipeline import BakeJob, BakeSettings

    bpy.ops.wm.open_mainfile(filepath=path)
    sc = bpy.context.scene
    job = BakeJob(sc, settings=BakeSettings.from_scene(sc, domain="POINT")).prepare()
    sol = job.solve()
    d = {}
    corners = job.shade(sol, direct_out=d)

    def rgb(colors):
        return {k: np.asarray(v, np.float64).reshape(-1, 4)[:, :3] for k, v in colors.items()}

    return {"full": rgb(job.colors(corners=corners)), "direct": rgb(job.colors(corners=d["radiance"]))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenes", nargs="*", default=["cornell_blocks_n8", "cornell_blocks_n8_drop50"])
    ap.add_argument("--samples", type=int, default=0, help="Cycles samples per bake (default 4096)")
    a = ap.parse_args(argv)
    print(f"bench-split: direct and indirect light per object, add-on (default settings) vs Cycles "
          f"(two seeds); Blender {bpy.app.version_string}", flush=True)
    for name in a.scenes:
        path = scenes.ensure(name)
        samples = a.samples or SAMPLES.get(name, 4096)
        cyc = cycles_parts(path, name, samples)
        ours = addon_parts(path)
        print(f"\n== {name} (Cycles {samples} samples per bake)")
        print(f"   {'object':<20} {'direct':>8} {'Cycles':>8} {'ratio':>6} | {'indirect':>8} {'Cycles':>8} {'ratio':>6}")
        tot = np.zeros(4)
        for n in cyc["full"]:
            if n not in ours["full"]:
                continue
            od = ours["direct"][n].sum(1).mean()
            oi = ours["full"][n].sum(1).mean() - od
            cd = cyc["direct"][n].sum(1).mean()
            ci = cyc["full"][n].sum(1).mean() - cd
            tot += [od, cd, oi, ci]
            print(f"   {n:<20} {od:8.4f} {cd:8.4f} {od / cd if cd > 0 else float('nan'):6.3f} | "
                  f"{oi:8.4f} {ci:8.4f} {oi / ci if ci > 0 else float('nan'):6.3f}")
        print(f"   {'all objects':<20} {tot[0]:8.4f} {tot[1]:8.4f} {tot[0] / tot[1]:6.3f} | "
              f"{tot[2]:8.4f} {tot[3]:8.4f} {tot[2] / tot[3]:6.3f}", flush=True)


if __name__ == "__main__":
    main()
