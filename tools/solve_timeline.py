"""Where a progressive solve's time goes (a profiling aid, not a test).

    .venv/bin/python tools/solve_timeline.py [triangles]

Solves the benchmark room (tests/benchmarks/bench_core.py) three times to warm up, then
once with every Embree call and every batch timed, and prints the wall time, how long the
tracer thread was busy, and where it waited: before the first batch (solver setup),
between batches (the main thread's selection), at a batch's start and end, and inside it.
"""
import importlib
import os
import sys
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from radiosity_addon.core import raycast  # noqa: E402
from radiosity_addon.core.scenes import room_with_boxes  # noqa: E402

S = importlib.import_module("radiosity_addon.core.solve")


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 10000
    sc = room_with_boxes(n)
    for _ in range(3):
        S.solve(sc, tolerance=0.01, seed=0)
    calls, batches = [], []
    traced = raycast.RayCaster._traced
    progressive = S.progressive_refinement

    def timed_trace(self, *a, **k):
        t = time.perf_counter()
        r = traced(self, *a, **k)
        calls.append((threading.get_ident(), t, time.perf_counter()))
        return r

    def timed_progressive(E, rho, area, transport, **kw):
        def timed_transport(*a):
            t = time.perf_counter()
            r = transport(*a)
            batches.append((t, time.perf_counter()))
            return r
        return progressive(E, rho, area, timed_transport, **kw)

    raycast.RayCaster._traced, S.progressive_refinement = timed_trace, timed_progressive
    try:
        t0 = time.perf_counter()
        sol = S.solve(sc, tolerance=0.01, seed=0)
        t1 = time.perf_counter()
    finally:
        raycast.RayCaster._traced, S.progressive_refinement = traced, progressive
    main_id = threading.get_ident()
    tracer = sorted((a, b) for tid, a, b in calls if tid != main_id)
    busy = sum(b - a for a, b in tracer)
    start = end = middle = 0.0
    for a, b in batches:
        inside = [(x, y) for x, y in tracer if x >= a and y <= b]
        if not inside:
            start += b - a
            continue
        start += inside[0][0] - a
        end += b - inside[-1][1]
        middle += sum(inside[i + 1][0] - inside[i][1] for i in range(len(inside) - 1))
    between = sum(batches[i + 1][0] - batches[i][1] for i in range(len(batches) - 1))
    st = sol.stats
    print(f"{sc.n_triangles} triangles, {st['rays']} rays, {len(batches)} batches")
    print(f"wall {t1 - t0:.3f} s; Embree CPU {st['embree_seconds']:.3f} s "
          f"({st['embree_seconds'] / (t1 - t0) / 2:.0%} of 2 cores); an Embree call running "
          f"{st['embree_wall_seconds']:.3f} s ({st['embree_wall_seconds'] / (t1 - t0):.0%} of the wall time)")
    print(f"tracer busy {busy:.3f} s, waiting {t1 - t0 - busy:.3f} s: "
          f"setup {batches[0][0] - t0:.3f}, between batches {between:.3f}, "
          f"batch starts {start:.3f}, batch ends {end:.3f}, inside batches {middle:.3f}, "
          f"after the last {t1 - batches[-1][1]:.3f}")


if __name__ == "__main__":
    main()
