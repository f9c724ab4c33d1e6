"""Progress, time left and cancel for the bake's stages (no bpy).

The solve reports :class:`~.solve.ProgressInfo` after every batch; the shade stage (direct
light and final gather at the shading points) reports :class:`StageProgress` through a
:class:`Meter`, which counts the rays of the work items as they finish, on whichever
thread finishes them.  The same callback serves the CLI's progress line, the modal
operator's progress bar and tests: returning None continues, any other falsy value
cancels (the stage then raises :class:`Cancelled`).
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

__all__ = ["Cancelled", "StageProgress", "Meter", "eta_seconds", "progress_fraction"]


class Cancelled(Exception):
    """The progress callback asked to stop."""


@dataclass
class StageProgress:
    """What a stage other than the solve reports: ``stage`` ("shade"), ``step`` (its
    current part: "direct light", "gather 1/2", ...), ``fraction`` of the stage's work
    done (0..1, by rays), ``seconds`` since the stage began, ``eta`` (seconds left in the
    stage, None while unknown) and ``rays`` traced so far in it."""
    stage: str
    step: str
    fraction: float
    seconds: float
    eta: float | None
    rays: int

    def __repr__(self):
        eta = "?" if self.eta is None else f"{self.eta:.1f}"
        return (f"StageProgress({self.stage}: {self.step}, {100 * self.fraction:.0f}%, "
                f"{self.seconds:.1f} s, eta {eta} s, {self.rays} rays)")


class Meter:
    """Counts a stage's rays against its plan and calls ``progress`` at most every
    ``interval`` seconds; thread-safe.  ``phases`` collects {name, seconds, rays} per step.

    ``plan``: the stage's parts in order, {name: expected rays} (the fraction and time
    left come from it: the parts done count with their real rays, the others with their
    estimates); :meth:`step` starts a named part (``expected``: a better estimate of its
    rays, known now); :meth:`expect` revises the current part's estimate; :meth:`add`
    counts finished rays and raises :class:`Cancelled` once the callback returned a falsy
    value other than None."""

    def __init__(self, progress=None, plan=None, stage="shade", interval=0.25):
        self.progress = progress
        self.plan = dict(plan or {})
        self.stage = stage
        self.interval = float(interval)
        self.t0 = time.perf_counter()
        self.rays = 0
        self.cancelled = False
        self.phases = []
        self._name = None
        self._t_step = self.t0
        self._rays_step = 0
        self._last = -1e30
        self._lock = threading.Lock()

    @property
    def planned(self):
        return max(int(sum(self.plan.values())), 1)

    def step(self, name, expected=None):
        """Close the current part (its seconds and rays go to ``phases``), open ``name``."""
        self.close()
        self._name = name
        if expected is not None or name not in self.plan:
            self.plan[name] = int(expected or 0)
        self._t_step = time.perf_counter()
        self._rays_step = self.rays
        self._report(force=True)

    def expect(self, rays):
        """The current part will take ``rays`` rays in all (a revised estimate)."""
        if self._name is not None:
            self.plan[self._name] = int(rays)

    def expect_more(self, rays):
        """The current part will take ``rays`` more rays than its estimate said."""
        if self._name is not None:
            self.plan[self._name] = int(self.plan.get(self._name, 0) + rays)

    def close(self):
        if self._name is not None:
            done = int(self.rays - self._rays_step)
            self.phases.append({"name": self._name,
                                "seconds": time.perf_counter() - self._t_step, "rays": done})
            self.plan[self._name] = done
            self._name = None

    def check(self):
        if self.cancelled:
            raise Cancelled()

    def ping(self):
        """Report (at most every ``interval``) and check for cancel, with no rays: a step
        that casts few rays but takes seconds (placing the shading points)."""
        self._report()
        self.check()

    def add(self, rays):
        with self._lock:
            self.rays += int(rays)
        self._report()
        self.check()

    def info(self):
        now = time.perf_counter()
        f = min(self.rays / max(self.planned, self.rays + 1), 1.0)
        sec = now - self.t0
        eta = sec * (1 - f) / f if f > 0.02 and sec > 0.5 else None
        return StageProgress(self.stage, self._name or "", f, sec, eta, self.rays)

    def _report(self, force=False):
        if self.progress is None:
            return
        now = time.perf_counter()
        with self._lock:
            if not force and now - self._last < self.interval:
                return
            self._last = now
        ret = self.progress(self.info())
        if ret is not None and not ret:
            self.cancelled = True


def eta_seconds(residual, tolerance, seconds, max_seconds=0.0):
    """The solve's time left, assuming the residual decays exponentially (None when
    unknown)."""
    if not (0.0 < residual < 1.0) or seconds <= 0:
        return None
    if residual <= tolerance:
        return 0.0
    rate = -math.log(residual) / seconds
    left = math.log(residual / max(tolerance, 1e-12)) / rate
    if max_seconds:
        left = min(left, max(max_seconds - seconds, 0.0))
    return left


def progress_fraction(residual, tolerance):
    """The solve's progress in 0..1 from its residual: log(residual) / log(tolerance)."""
    if residual >= 1.0:
        return 0.0
    if residual <= tolerance or tolerance <= 0:
        return 1.0 if residual <= tolerance else min(1.0, -math.log(max(residual, 1e-12)) / 30.0)
    return min(1.0, math.log(residual) / math.log(tolerance))
