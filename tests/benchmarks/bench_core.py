"""Core solver benchmark (printed numbers, not a test): `make bench`.

Closed room with boxes at ~1k, 10k, 100k and 1M triangles, progressive refinement to a
1% residual.  Each size runs in its own subprocess so peak memory is per size.
Prints triangles, rays cast, seconds, rays/s, the share of wall time inside Embree calls,
peak RSS and the residual reached.

The share inside Embree is printed two ways (building the scene included in both):
"Embree wall" is the share of wall-clock time during which at least one Embree call was
running, on any thread; "Embree CPU" is the CPU time threads spent inside Embree calls
over cores x wall time -- the stricter one, 100 % only if every core traces all the
time.  Each process first solves a 200-triangle room, so the timed solve does not include
what a process pays once (importing embreex, building the shared sample table: about
20 ms); the solver's own setup is timed.
"""
import json
import os
import resource
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))


def run_one(target, tolerance, rays_per_patch):
    sys.path.insert(0, ROOT)
    from radiosity_addon.core import solve
    from radiosity_addon.core.scenes import room_with_boxes
    solve(room_with_boxes(200), tolerance=0.01, seed=1)      # once per process: imports, tables
    t0 = time.perf_counter()
    sc = room_with_boxes(target)
    t_scene = time.perf_counter() - t0
    sol = solve(sc, tolerance=tolerance, seed=0, rays_per_patch=rays_per_patch)
    st = sol.stats
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # MiB on Linux
    print(json.dumps(dict(triangles=sc.n_triangles, rays=st["rays"], seconds=st["seconds"],
                          embree=st["embree_seconds"], embree_wall=st["embree_wall_seconds"],
                          threads=os.cpu_count(), shots=st["shots"], batches=st["iterations"],
                          residual=st["residual"], peak_mib=peak, scene_seconds=t_scene)))


def main():
    sizes = [int(a) for a in sys.argv[1:]] or [1000, 10000, 100000, 1000000]
    tol = float(os.environ.get("BENCH_TOLERANCE", "0.01"))
    rpp = int(os.environ.get("BENCH_RAYS_PER_PATCH", "256"))
    print(f"progressive refinement to residual {tol}, rays_per_patch={rpp}, "
          f"{os.cpu_count()} cores")
    hdr = f"{'triangles':>10} {'rays':>12} {'seconds':>8} {'Mrays/s':>8} " \
          f"{'Embree wall':>11} {'Embree CPU':>10} " \
          f"{'peak MiB':>9} {'residual':>9} {'shots':>9}"
    print(hdr)
    for n in sizes:
        out = subprocess.run([sys.executable, __file__, "--one", str(n), str(tol), str(rpp)],
                             capture_output=True, text=True)
        if out.returncode:
            print(f"{n:>10} failed: {out.stderr.strip().splitlines()[-1]}")
            continue
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"{r['triangles']:>10} {r['rays']:>12} {r['seconds']:>8.2f} "
              f"{r['rays'] / r['seconds'] / 1e6:>8.2f} {r['embree_wall'] / r['seconds']:>11.0%} "
              f"{r['embree'] / r['seconds'] / r['threads']:>10.0%} "
              f"{r['peak_mib']:>9.0f} {r['residual']:>9.4f} {r['shots']:>9}", flush=True)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--one":
        run_one(int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]))
    else:
        main()
