# SPDX-License-Identifier: GPL-3.0-or-later
"""Production-scale bakes: where the time and memory go (printed numbers, not a test).

    .venv/bin/python tests/benchmarks/bench_scale.py [--scenes atrium_250k,atrium_1m]
        [--json out.json] [--timeout SECONDS] [CLI options after --, e.g. -- --quality draft]
    make bench-scale [SCALE=atrium_250k] [JSON=out.json]

Each scene (tests/benchmarks/scenes.py: a procedural Sponza-like atrium, ~100 objects of
pillars, arches, friezes, gallery slabs, curtains, vases, statues; a courtyard floor with a
packed Image Texture; sun + sky; ~250k and ~1M triangles; built into $RSCENES, default
/tmp/rscenes, when missing) is baked by the add-on's CLI at default settings in a child
process:

    python -m radiosity_addon.cli IN.blend -o OUT.blend --domain point --report R.json

Printed: every ``*_seconds`` key of the JSON report and every entry of its ``phases``
(whatever the add-on reports; per-phase keys are being added), the whole CLI process's
wall time, rays and rays per second of the solve, the child's peak memory (ru_maxrss from
``os.wait4`` of that child, which is the RUSAGE_CHILDREN figure for one child), and the
longest stretch without a line on the CLI's output (issue 13: progress all the way).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
RSCENES = os.environ.get("RSCENES", "/tmp/rscenes")


def ensure_scene(name):
    """Build the scene in a child process (scenes.py needs bpy; this process stays light)."""
    code = (f"import sys; sys.path.insert(0, {HERE!r}); import scenes; "
            f"print(scenes.ensure({name!r}, {RSCENES!r}))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        raise RuntimeError(f"building {name} failed:\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    path = r.stdout.strip().splitlines()[-1]
    with open(os.path.splitext(path)[0] + ".labels.json") as fh:
        meta = json.load(fh)
    return path, meta


def run_cli(path, name, workdir, extra, timeout):
    outb = os.path.join(workdir, name + "_baked.blend")
    rep = os.path.join(workdir, name + "_report.json")
    if os.path.exists(rep):
        os.remove(rep)
    cmd = [sys.executable, "-m", "radiosity_addon.cli", path, "-o", outb, "--domain", "point",
           "--report", rep] + list(extra)
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
    lines = []          # (seconds since start, line)

    def reader():
        for line in p.stdout:
            lines.append((time.perf_counter() - t0, line.rstrip("\n")))

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    timed_out = False
    killer = None
    if timeout:
        def kill():
            nonlocal timed_out
            if p.poll() is None:
                timed_out = True
                p.kill()
        killer = threading.Timer(timeout, kill)
        killer.start()
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    if killer:
        killer.cancel()
    th.join(5)
    report = None
    if os.path.exists(rep):
        with open(rep) as fh:
            report = json.load(fh)
    stamps = [0.0] + [t for t, _ in lines] + [wall]
    gaps = [(b - a, i) for i, (a, b) in enumerate(zip(stamps[:-1], stamps[1:]))]
    gap, gi = max(gaps) if gaps else (wall, 0)
    after = lines[gi - 1][1] if gi >= 1 and gi - 1 < len(lines) else "(start)"
    return {"cmd": " ".join(cmd), "exit": p.returncode, "timed_out": timed_out, "wall_seconds": wall,
            "peak_rss_gb": ru.ru_maxrss / 1024 ** 2, "user_seconds": ru.ru_utime, "sys_seconds": ru.ru_stime,
            "longest_silence_seconds": gap, "silence_after": after, "output_lines": len(lines),
            "tail": [l for _, l in lines[-8:]], "report": report}


def phase_rows(report):
    """(name, seconds, rays or None) from the report's *_seconds keys and its phases."""
    rows = []
    if not report:
        return rows
    for k, v in report.items():
        if k.endswith("_seconds") and isinstance(v, (int, float)):
            rows.append((k, float(v), None))
    if isinstance(report.get("seconds"), (int, float)):
        rows.append(("seconds (whole bake)", float(report["seconds"]), None))
    ph = report.get("phases")
    if isinstance(ph, dict):
        for k, v in ph.items():
            if isinstance(v, (int, float)):
                rows.append((f"phases.{k}", float(v), None))
            elif isinstance(v, dict):
                sec = next((v[s] for s in ("seconds", "s", "time") if isinstance(v.get(s), (int, float))), None)
                rays = v.get("rays") if isinstance(v.get("rays"), (int, float)) else None
                rows.append((f"phases.{k}", float(sec) if sec is not None else float("nan"), rays))
    elif isinstance(ph, list):
        for i, v in enumerate(ph):
            if isinstance(v, dict):
                nm = v.get("name", str(i))
                sec = next((v[s] for s in ("seconds", "s", "time") if isinstance(v.get(s), (int, float))), float("nan"))
                rows.append((f"phases.{nm}", float(sec), v.get("rays")))
    return rows


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default="atrium_250k,atrium_1m")
    ap.add_argument("--json", metavar="PATH")
    ap.add_argument("--timeout", type=float, default=float(os.environ.get("BENCH_SCALE_TIMEOUT", "0")) or None,
                    help="kill a bake after this many seconds (default: none)")
    ap.add_argument("--keep", metavar="DIR", help="keep baked files and reports here")
    a = ap.parse_args(argv)
    workdir = a.keep or tempfile.mkdtemp(prefix="bench_scale_")
    os.makedirs(workdir, exist_ok=True)
    print(f"bench-scale: add-on CLI at default settings{' ' + ' '.join(extra) if extra else ''}; "
          f"{os.cpu_count()} cores; load average {os.getloadavg()[0]:.1f}", flush=True)
    results = []
    for name in [s.strip() for s in a.scenes.split(",") if s.strip()]:
        path, meta = ensure_scene(name)
        print(f"\n== {name}: {meta['triangles']} triangles, {meta['objects']} mesh objects, "
              f"{meta['vertices']} vertices ({path})", flush=True)
        r = run_cli(path, name, workdir, extra, a.timeout)
        r.update(scene=name, blend=path, triangles=meta["triangles"], objects=meta["objects"])
        rep = r["report"] or {}
        if r["timed_out"]:
            print(f"   TIMED OUT after {a.timeout:.0f} s (killed); last lines:")
            for l in r["tail"]:
                print(f"     | {l}")
        elif r["exit"] != 0 or not rep.get("ok", False):
            print(f"   FAILED (exit {r['exit']}): {rep.get('error', '')}")
            for l in r["tail"]:
                print(f"     | {l}")
        for k, s, rays in phase_rows(rep):
            extra_r = f"  {rays / 1e6:8.1f}M rays  {rays / s / 1e6:6.2f}M rays/s" if rays and s == s and s > 0 else ""
            print(f"   {k:<34} {s:8.1f} s{extra_r}")
        rays = rep.get("rays")
        ss = rep.get("solve_seconds")
        if isinstance(rep.get("seconds"), (int, float)) and isinstance(ss, (int, float)):
            print(f"   {'bake minus solve (not broken down)' if not rep.get('phases') else 'bake minus solve':<34} "
                  f"{rep['seconds'] - ss:8.1f} s")
        if rays:
            rps = f", {rays / ss / 1e6:.2f}M rays/s in the solve" if ss else ""
            print(f"   rays (report)                      {rays / 1e6:8.1f}M{rps}")
        print(f"   CLI process wall                   {r['wall_seconds']:8.1f} s  "
              f"(user {r['user_seconds']:.0f} s, sys {r['sys_seconds']:.0f} s)")
        print(f"   peak memory (child ru_maxrss)      {r['peak_rss_gb']:8.2f} GB")
        print(f"   longest silence on the CLI output  {r['longest_silence_seconds']:8.1f} s, after: "
              f"{r['silence_after'][:90]!r}")
        for w in rep.get("warnings", []):
            print(f"   warning: {w[:160]}")
        sys.stdout.flush()
        results.append(r)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"date": time.strftime("%Y-%m-%d %H:%M:%S"), "results": results}, fh, indent=1)
        print(f"wrote {a.json}")
    return 0 if all(r["exit"] == 0 for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
