# SPDX-License-Identifier: GPL-3.0-or-later
"""The progressive solve's own noise in a closed furnace box (printed numbers, not a test).

    .venv/bin/python tests/benchmarks/bench_furnace.py
    make bench-furnace

A closed box, every face glowing with Le = 1 and reflecting rho: the exact radiance is
Le / (1 - rho) everywhere.  ``core.solve`` at its default rays per patch and tolerance
1e-3, no final gather; per-triangle relative RMSE and mean for two seeds, with and
without the patch filter (``patch_filter=False``).
"""
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)

from radiosity_addon.core import scenes, solve  # noqa: E402


def main():
    print("furnace: per-triangle relative RMSE against Le / (1 - rho), default rays, tolerance 1e-3")
    print(f"{'quads':>5} {'tris':>6} {'rho':>4} | {'filtered s0':>11} {'s1':>6} {'mean':>7} | "
          f"{'unfiltered s0':>13} {'s1':>6} | {'rays':>6} {'s':>6}")
    for n in (4, 8, 16):
        for rho in (0.5, 0.8, 0.9):
            sc = scenes.closed_box(n=n, rho=rho, emission=1.0)
            want = 1.0 / (1.0 - rho)
            out = {}
            for filt in (True, False):
                for seed in (0, 1):
                    t = time.perf_counter()
                    sol = solve(sc, tolerance=1e-3, seed=seed, patch_filter=filt)
                    dt = time.perf_counter() - t
                    rel = sol.radiance[:, 0] / want - 1.0
                    out[filt, seed] = (float(np.sqrt(np.mean(rel ** 2))), float(rel.mean()),
                                       sol.stats["rays"], dt)
            f0, f1, u0, u1 = out[True, 0], out[True, 1], out[False, 0], out[False, 1]
            print(f"{n:>5} {sc.n_triangles:>6} {rho:>4} | {f0[0]:>11.2%} {f1[0]:>6.2%} {1 + f0[1]:>7.4f} | "
                  f"{u0[0]:>13.2%} {u1[0]:>6.2%} | {f0[2] / 1e6:>5.1f}M {f0[3]:>6.2f}", flush=True)


if __name__ == "__main__":
    main()
