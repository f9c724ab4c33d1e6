#!/usr/bin/env python3
# SPDX-License-Identifier: GPL-3.0-or-later
"""Run the Blender-facing tests against other bpy wheels (``make test-compat``).

One pytest process per Blender version, each in its own pinned venv:

=========  ======  ==============  =======================
target     Python  venv            requirements
=========  ======  ==============  =======================
bpy 4.2    3.11    .venv-bpy42     requirements-bpy42.txt
bpy 5.3    3.13    .venv-bpy53     requirements-bpy53.txt
=========  ======  ==============  =======================

The tests are ``tests/test_blender_*.py`` and ``tests/test_extension_install.py``.
A version whose interpreter is not found is skipped with a message saying so (Python 3.13
is looked up as ``PYENV_VERSION=3.13.0 python``, then ``python3.13``; override with
``COMPAT_PY311=/path/python3.11`` / ``COMPAT_PY313=...``). A venv is (re)built when it is
missing or older than its requirements file. Everything else is a failure: the venv cannot
be built, bpy does not import or is the wrong version, pytest fails, collects no tests
(status 5) or skips every test.

    python3 tools/test_compat.py [--only bpy42|bpy53] [--require-all] [-- PYTEST ARGS]

``--require-all`` (or ``COMPAT_REQUIRE_ALL=1``) turns a missing interpreter into a failure.
Exit status: 0 when every version that ran passed, 1 otherwise.
"""

from __future__ import annotations

import argparse
import glob
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

TARGETS = [
    {
        "name": "bpy42", "label": "bpy 4.2 LTS", "python": (3, 11), "bpy": "4.2.",
        "venv": ".venv-bpy42", "requirements": "requirements-bpy42.txt",
        "env_override": "COMPAT_PY311",
        "candidates": [(["python3.11"], {}), (["python"], {"PYENV_VERSION": "3.11.7"}),
                       (["python3"], {})],
    },
    {
        "name": "bpy53", "label": "bpy 5.3", "python": (3, 13), "bpy": "5.3.",
        "venv": ".venv-bpy53", "requirements": "requirements-bpy53.txt",
        "env_override": "COMPAT_PY313",
        "candidates": [(["python"], {"PYENV_VERSION": "3.13.0"}), (["python3.13"], {})],
    },
]


def say(msg: str) -> None:
    print(f"test-compat: {msg}", flush=True)


def python_version(cmd, extra_env):
    """(major, minor) of an interpreter command, or None if it does not run."""
    if shutil.which(cmd[0]) is None and not os.path.isfile(cmd[0]):
        return None
    try:
        out = subprocess.run(cmd + ["-c", "import sys; print('%d.%d' % sys.version_info[:2])"],
                             env=dict(os.environ, **extra_env), capture_output=True, text=True,
                             timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if out.returncode != 0:
        return None
    try:
        major, minor = out.stdout.strip().split(".")
        return int(major), int(minor)
    except ValueError:
        return None


def pyenv_pythons(want):
    """Interpreters of pyenv's installed versions ``want`` (x.y), newest first.

    Under ``make`` the shell may run inside ``pyenv exec`` (PATH starts with the active
    version's bin), where ``PYENV_VERSION=... python`` finds that version, not the asked
    one; pyenv's own version list does not depend on PATH order."""
    if shutil.which("pyenv") is None:
        return []
    try:
        out = subprocess.run(["pyenv", "versions", "--bare", "--skip-aliases"],
                             capture_output=True, text=True, timeout=60)
        root = subprocess.run(["pyenv", "root"], capture_output=True, text=True,
                              timeout=60).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        return []
    prefix = "%d.%d." % want
    found = []
    for v in out.stdout.split():
        if v.startswith(prefix) and v[len(prefix):].isdigit():
            py = os.path.join(root, "versions", v, "bin", "python")
            if os.path.isfile(py):
                found.append((int(v[len(prefix):]), [py]))
    return [([py[0]], {}) for _n, py in sorted(found, reverse=True)]


def find_interpreter(target):
    override = os.environ.get(target["env_override"])
    candidates = (([([override], {})] if override else []) + target["candidates"]
                  + pyenv_pythons(target["python"]))
    for cmd, extra in candidates:
        if python_version(cmd, extra) == target["python"]:
            return cmd, extra
    return None


def venv_python(venv: str) -> str:
    sub = "Scripts/python.exe" if os.name == "nt" else "bin/python"
    return os.path.join(ROOT, venv, sub)


def pip_install(py, args, attempts=3):
    """pip install, tried again after a failure: a bpy wheel is 200-350 MB, and a
    download cut off by the network is the usual reason a fresh venv fails.  Each venv
    takes about 1 GB: with less free disk than that, say so first."""
    free = shutil.disk_usage(ROOT).free
    if free < 2 * 1024 ** 3:
        say(f"warning: only {free / 1024 ** 3:.1f} GB free on the disk of {ROOT}; "
            "a bpy venv needs about 1 GB")
    for k in range(attempts):
        r = subprocess.run([py, "-m", "pip", "install", "--quiet", *args])
        if r.returncode == 0:
            return
        if k + 1 < attempts:
            say(f"pip install {' '.join(args)} failed (exit {r.returncode}); trying again")
            time.sleep(5 * (k + 1))
    raise subprocess.CalledProcessError(r.returncode, [py, "-m", "pip", "install", *args])


def ensure_venv(target, interp) -> str:
    """Build or refresh the target's venv; return its python. Raises on failure."""
    venv = os.path.join(ROOT, target["venv"])
    req = os.path.join(ROOT, target["requirements"])
    stamp = os.path.join(venv, ".installed")
    py = venv_python(target["venv"])
    fresh = (os.path.isfile(stamp) and os.path.isfile(py)
             and os.path.getmtime(stamp) >= os.path.getmtime(req)
             and python_version([py], {}) == target["python"])
    if fresh:
        return py
    cmd, extra = interp
    env = dict(os.environ, **extra)
    say(f"{target['label']}: building {target['venv']} from {target['requirements']}")
    if os.path.isdir(venv):
        shutil.rmtree(venv)
    subprocess.run(cmd + ["-m", "venv", venv], env=env, check=True)
    pip_install(py, ["--upgrade", "pip"])
    pip_install(py, ["-r", req])
    with open(stamp, "w"):
        pass
    return py


def bpy_version(py: str):
    out = subprocess.run([py, "-c", "import bpy, os, sys; print(bpy.app.version_string); "
                                    "sys.stdout.flush(); os._exit(0)"],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    if out.returncode != 0:
        return None, (out.stderr or out.stdout).strip()
    lines = out.stdout.strip().splitlines()
    return (lines[-1] if lines else ""), ""


def count_junit(path: str):
    """(tests, failures + errors, skipped) from a junit xml file."""
    root = ET.parse(path).getroot()
    suites = [root] if root.tag == "testsuite" else list(root.iter("testsuite"))
    tests = sum(int(s.get("tests", 0)) for s in suites)
    bad = sum(int(s.get("failures", 0)) + int(s.get("errors", 0)) for s in suites)
    skipped = sum(int(s.get("skipped", 0)) for s in suites)
    return tests, bad, skipped


def run_target(target, pytest_args):
    """Returns (status, detail): status is 'passed', 'FAILED' or 'skipped'."""
    interp = find_interpreter(target)
    want = "%d.%d" % target["python"]
    if interp is None:
        tried = ", ".join(" ".join([f"{k}={v}" for k, v in extra.items()] + cmd)
                          for cmd, extra in target["candidates"])
        return "skipped", (f"no Python {want} interpreter found (tried {tried} and pyenv's "
                           f"{want}.x; or set {target['env_override']}=/path/to/python{want})")
    try:
        py = ensure_venv(target, interp)
    except (subprocess.CalledProcessError, OSError) as exc:
        return "FAILED", f"could not build {target['venv']}: {exc}"
    version, err = bpy_version(py)
    if version is None:
        return "FAILED", f"bpy does not import in {target['venv']}: {err.splitlines()[-1] if err else ''}"
    if not version.startswith(target["bpy"]):
        return "FAILED", f"{target['venv']} has bpy {version}, expected {target['bpy']}x"
    say(f"{target['label']}: Blender {version}, Python {want}, {target['venv']}")

    tests = sorted(glob.glob(os.path.join("tests", "test_blender_*.py")))
    tests.append(os.path.join("tests", "test_extension_install.py"))
    with tempfile.TemporaryDirectory() as tmp:
        junit = os.path.join(tmp, "junit.xml")
        cmd = [py, os.path.join("tools", "run_pytest.py"), "-q", "-rfEs", "-p", "no:cacheprovider",
               f"--junitxml={junit}", *pytest_args, *tests]
        rc = subprocess.run(cmd, cwd=ROOT).returncode
        counts = count_junit(junit) if os.path.isfile(junit) else None
    if rc == 5:
        return "FAILED", "pytest collected no tests (exit status 5)"
    if rc != 0:
        return "FAILED", f"pytest exit status {rc}" + (
            f" ({counts[1]} failed or errored of {counts[0]})" if counts else "")
    if counts is None:
        return "FAILED", "pytest wrote no report"
    n, _bad, skipped = counts
    if n == 0 or skipped >= n:
        return "FAILED", f"every test was skipped ({skipped} of {n})"
    return "passed", f"{n - skipped} passed, {skipped} skipped"


def main(argv) -> int:
    pytest_args = []
    if "--" in argv:
        i = argv.index("--")
        argv, pytest_args = argv[:i], argv[i + 1:]
    p = argparse.ArgumentParser(description="Blender-facing tests on bpy 4.2 and 5.3.")
    p.add_argument("--only", choices=[t["name"] for t in TARGETS], action="append",
                   help="run only this target (repeatable)")
    p.add_argument("--require-all", action="store_true",
                   default=os.environ.get("COMPAT_REQUIRE_ALL", "") not in ("", "0"),
                   help="a missing interpreter is a failure, not a skip")
    args = p.parse_args(argv)

    results = []
    for target in TARGETS:
        if args.only and target["name"] not in args.only:
            continue
        t0 = time.perf_counter()
        status, detail = run_target(target, pytest_args)
        seconds = time.perf_counter() - t0
        if status == "skipped":
            say(f"SKIPPING {target['label']}: {detail}")
        results.append((target, status, detail, seconds))

    say("summary")
    failed = False
    for target, status, detail, seconds in results:
        print(f"  {target['label']:<12} {status:<8} {seconds:6.1f} s  {detail}", flush=True)
        failed |= status == "FAILED" or (status == "skipped" and args.require_all)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
