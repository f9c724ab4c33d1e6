"""Radiosity solvers: progressive refinement (Cohen et al. 1988) and the full-matrix
Jacobi, Gauss-Seidel and over-relaxation iterations of the seed.

Units: B is radiosity (W/m^2), B = pi * L with L the exitant radiance that Cycles shows;
E = pi * Le.  All per-patch arrays are (N, 3) RGB.
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from . import formfactors, gloss as _gloss, seeds
from . import seeds as _seeds         # (for _patch_direct, whose argument ``seeds`` hides the module)
from .formfactors import METHODS as FF_METHODS, SceneTooLarge, Shooter, form_factor_matrix
from .direct import direct_irradiance, light_sources, patch_points, points_per_patch
from .lights import EmitterLight
from .raycast import RayCaster
from .reconstruct import group_mean
from .sampling import morton_keys

__all__ = ["solve", "Solution", "ProgressInfo", "progressive_refinement", "matrix_solve",
           "SOLVERS", "NothingEmits"]

SOLVERS = ("progressive", "jacobi", "gauss-seidel", "sor")


class NothingEmits(ValueError):
    """The scene has no light source."""

    def __init__(self):
        super().__init__("nothing emits: add an emissive material, a light or a world color")


@dataclass
class Solution:
    """Result of a solve.  ``radiance`` is what the surface shows: L = B / pi."""
    radiosity: np.ndarray            # (T,3) B
    unshot: np.ndarray               # (T,3) dB still to be distributed
    stats: dict = field(default_factory=dict)
    ambient: np.ndarray = field(default_factory=lambda: np.zeros(3))  # (3,) Cohen's ambient radiosity
    #: with ``element_size``: (ElementMap, element Solution)
    elements: tuple | None = None
    reflectance: np.ndarray | None = None
    #: (T,3) irradiance straight from emitting patches, lights and sky (patch averages)
    irradiance_direct: np.ndarray | None = None
    #: (T,3) irradiance from reflected light (what corner reconstruction interpolates)
    irradiance_indirect: np.ndarray | None = None
    #: two-sided scenes: (T,3) radiosity of the back sides (0 where a triangle has no back
    #: patch), the irradiance of its reflected-light part, and (K,) the triangles with one
    back_radiosity: np.ndarray | None = None
    back_irradiance_direct: np.ndarray | None = None
    back_irradiance_indirect: np.ndarray | None = None
    backs: np.ndarray | None = None
    #: per sun, when glossy patches took its light apart (core.gloss): (T,3) its share of
    #: ``irradiance_direct``; None: not taken apart
    irradiance_suns: list | None = None
    #: set by ``corner_radiance`` with a final gather: the triangles whose corners miss
    #: their direct light by a factor of 2 or more (a lamp close to a big face), whose
    #: colors vertex interpolation cannot hold (Refine Mesh / subdividing helps)
    coarse_faces: np.ndarray | None = None

    @property
    def radiance(self) -> np.ndarray:
        return self.radiosity / np.pi

    def __repr__(self):
        st = {k: self.stats[k] for k in ("patches", "shots", "rays", "residual", "seconds", "cancelled")
              if k in self.stats}
        return f"Solution({len(self.radiosity)} patches, stats={st})"

    def preview_radiance(self) -> np.ndarray:
        """Radiance with Cohen et al.'s ambient term added: a brighter early preview."""
        if self.reflectance is None:
            return self.radiance
        return (self.radiosity + self.reflectance * self.ambient) / np.pi


@dataclass
class ProgressInfo:
    """What the solver reports after every batch (progressive) or sweep (matrix)."""
    iteration: int
    shots: int
    rays: int
    residual: float
    seconds: float
    solution: Solution

    def radiance(self) -> np.ndarray:
        """Current preview radiance per triangle (with the ambient term)."""
        return self.solution.preview_radiance()

    def __repr__(self):
        return (f"ProgressInfo(iteration={self.iteration}, shots={self.shots}, rays={self.rays}, "
                f"residual={self.residual:.4g}, seconds={self.seconds:.3f})")


class _Compact:
    """The valid (non-degenerate) patches as compact arrays, and the way back."""

    def __init__(self, scene):
        self.scene = scene
        self.index = np.flatnonzero(scene.valid)
        self.of_full = np.full(scene.n_triangles, -1, np.int64)
        self.of_full[self.index] = np.arange(len(self.index))
        self.area = scene.area[self.index]
        self.rho = scene.reflectance[self.index]
        self.E = np.pi * scene.emission[self.index]

    def expand(self, x):
        out = np.zeros((self.scene.n_triangles,) + x.shape[1:])
        out[self.index] = x
        return out


def _ambient(rho, area, dB, hit=1.0):
    """Cohen et al. (1988) ambient term: R * sum(dB A) / sum(A), R = 1 / (1 - rho_avg).

    ``hit``: the fraction of shot power that lands on a patch (1 in a closed room); in an
    open scene only that fraction of the unshot power comes back as irradiance, so the
    term becomes hit * sum(dB A) / sum(A) / (1 - hit * rho_avg).
    """
    tot = area.sum()
    if tot <= 0:
        return np.zeros(3)
    rho_avg = (rho * area[:, None]).sum(0) / tot
    return hit * (dB * area[:, None]).sum(0) / tot / np.maximum(1.0 - hit * rho_avg, 1e-3)


def _power(x, area):
    return float((x * area[:, None]).sum())


# ---------------------------------------------------------------- progressive
def progressive_refinement(E, rho, area, transport, *, reflected=None, tolerance=0.01,
                           max_seconds=None, max_shots=None, ray_counts=None,
                           batch_rays=1 << 20, max_batch_patches=None, report=None,
                           reflect_scale=None):
    """The seed's progressive-refinement loop, shooting many patches per batch.

    Select patch i; compute F_ij for every patch j; for every j:
    dRad = rho_j dB_i F_ij A_i / A_j;  dB_j += dRad;  B_j += dRad;  then dB_i = 0.

    ``E`` (N,3): emitted radiosity; ``reflected`` (N,3): radiosity already reflected from
    direct light of lights and sky (unshot too).  ``transport(shooters, counts, power)``
    returns the power (N,C) arriving on the front of every patch when the shooters send
    out ``power`` (S,C) -- by ray casting or from a stored matrix.  ``ray_counts(P)``
    gives the rays a shooter of unshot power P uses (None: matrix transport).
    ``report(it, shots, B, dB, residual)`` returns False to stop.

    The irradiance that arrives is kept in two parts: ``H_emit`` straight from emitting
    patches (their first shot) and ``H_refl`` from reflected light, so that direct light
    can later be evaluated more precisely at mesh corners.

    ``reflect_scale`` (N,): each patch's reflected power is sent out multiplied by this
    (1 / the visible share of a patch that a closed object covers in part: its rays from
    the covered part end inside the object); None: 1.
    """
    energy = _Energy(E, reflected, rho, area, reflect_scale)
    select = _ShooterSelection(ray_counts, batch_rays, max_batch_patches)
    limits = _Limits(max_seconds, max_shots)
    reason = "converged"
    while energy.residual > tolerance:
        stop = limits.reached(energy.shots)
        if stop:
            reason = stop
            break
        # Select the patches with the most unshot power dB_i A_i (about batch_rays rays).
        shooters, counts = select(energy.unshot_power(), limits.shots_left(energy.shots))
        if len(shooters) == 0:
            reason = "converged"
            break
        power = energy.shoot(shooters)                    # dB_i A_i; then dB_i = 0
        h = energy.receive(transport, shooters, counts, power)   # sum_i dB_i A_i F_ij / A_j
        energy.update(h)                                  # dB_j, B_j += rho_j h_j
        if report is not None and report(energy.iterations, energy.shots, energy.B, energy.dB,
                                         energy.residual) is False:
            reason = "cancelled"
            break
    return energy.result(reason)


class _Limits:
    """The solve's time and shot budgets."""

    def __init__(self, max_seconds, max_shots):
        self.t0 = time.perf_counter()
        self.max_seconds, self.max_shots = max_seconds, max_shots

    def reached(self, shots):
        """'time limit', 'shot limit' or '' (go on)."""
        if self.max_seconds is not None and time.perf_counter() - self.t0 >= self.max_seconds:
            return "time limit"
        if self.max_shots is not None and shots >= self.max_shots:
            return "shot limit"
        return ""

    def shots_left(self, shots):
        return None if self.max_shots is None else self.max_shots - shots


class _Energy:
    """B, the unshot dB (and the part of it that is still emission), and the irradiance
    that has arrived, split into ``H_emit`` (straight from emitters) and ``H_refl``."""

    def __init__(self, E, reflected, rho, area, reflect_scale=None):
        N = len(area)
        refl = np.zeros_like(E) if reflected is None else reflected
        self.rho, self.area = rho, area
        self.reflect_scale = reflect_scale
        self.scale_dropped = False
        self.B = (E + refl).astype(np.float64)
        self.dB = self.B.copy()
        self.dE = E.astype(np.float64).copy()            # unshot part that is still emission
        self.emitting = bool(self.dE.any())
        self.H_emit = np.zeros((N, 3))
        self.H_refl = np.zeros((N, 3))
        self.total = _power(self.dB, area)
        self.residual = 1.0 if self.total > 0 else 0.0
        self.shots = self.iterations = 0
        self.inv_area = 1.0 / area[:, None]
        self.sent = self.arrived = 0.0
        #: (N,) the sum of the squared powers (channels summed) of the rays that arrived on
        #: each patch: the variance of what it received (None: the transport has none)
        self.V = None

    def unshot_power(self):
        """(N,) dB_i A_i summed over the channels."""
        dB = self.dB
        return (dB[:, 0] + dB[:, 1] + dB[:, 2]) * self.area   # (no BLAS call: see Shooter)

    def shoot(self, shooters):
        """The shooters' unshot power dB_i A_i, split by origin (emission, reflection);
        their dB becomes 0."""
        a_s = self.area[shooters, None]
        if self.emitting:
            p_emit = self.dE[shooters] * a_s
            p_refl = self.dB[shooters] * a_s - p_emit
            self.dE[shooters] = 0.0
            self.emitting = bool(self.dE.any())
        else:                                              # all emission has been shot
            p_refl = self.dB[shooters] * a_s
            p_emit = np.zeros_like(p_refl)
        self.dB[shooters] = 0.0
        return p_emit, p_refl

    def receive(self, transport, shooters, counts, power):
        """Irradiance h_j = sum_i dB_i A_i F_ij / A_j from the shot ``power`` (one
        transport of 3 channels, or of 6 when both parts are non-zero)."""
        p_emit, p_refl = power
        sent = float(p_emit.sum() + p_refl.sum())
        if self.reflect_scale is not None:
            # (What is sent is counted unscaled: the scaled part ends inside the objects.)
            p_refl = p_refl * self.reflect_scale[shooters, None]
        if not np.any(p_refl > 0):                         # only emission: 3 channels
            h = transport(shooters, counts, p_emit) * self.inv_area
            self.H_emit += h
        elif np.any(p_emit > 0):
            rec = transport(shooters, counts, np.hstack([p_emit, p_refl])) * self.inv_area
            self.H_emit += rec[:, :3]
            self.H_refl += rec[:, 3:]
            h = rec[:, :3] + rec[:, 3:]
        else:
            h = transport(shooters, counts, p_refl) * self.inv_area
            self.H_refl += h
        var = getattr(transport, "last_var", None)
        if var is not None:
            self.V = var.copy() if self.V is None else self.V + var
        self.sent += sent
        self.arrived += float((h * self.area[:, None]).sum())
        self.shots += len(shooters)
        return h

    def update(self, h):
        """dRad_j = rho_j h_j (rho_j dB_i F_ij A_i / A_j): added to dB_j and B_j (``h``
        is overwritten)."""
        d_rad = np.multiply(self.rho, h, out=h)
        self.dB += d_rad
        self.B += d_rad
        self.iterations += 1
        self.residual = _power(self.dB, self.area) / self.total
        if self.reflect_scale is not None and self.residual > 2.0:
            # More power unshot than there was to begin with: a covered patch's visible
            # share was taken too small, and its light feeds itself.  Shots go on unscaled.
            self.reflect_scale = None
            self.scale_dropped = True

    def result(self, reason):
        sent, arrived = self.sent, self.arrived
        return dict(B=self.B, dB=self.dB, H_emit=self.H_emit, H_refl=self.H_refl, V=self.V,
                    shots=self.shots, iterations=self.iterations, residual=self.residual,
                    cancelled=reason == "cancelled", reason=reason, scale_dropped=self.scale_dropped,
                    hit_fraction=min(arrived / sent, 1.0) if sent > 0 else 1.0)


class _ShooterSelection:
    """Which patches shoot in the next batch: those with the most unshot power, in
    order, until about ``batch_rays`` rays are planned (matrix transport: all of them,
    at most ``max_batch_patches``).  Sorts only about twice as many candidates as the
    last batch took (all of them if that turns out too few)."""

    def __init__(self, ray_counts, batch_rays, max_batch_patches):
        self.ray_counts, self.batch_rays = ray_counts, batch_rays
        self.max_patches = max_batch_patches
        self.last_take = 0

    def __call__(self, unshot, shots_left=None):
        """(shooters, ray counts), most unshot power first."""
        N = len(unshot)
        cand_n = N if self.max_patches is None else min(N, self.max_patches)
        if shots_left is not None:
            cand_n = min(cand_n, shots_left)
        if self.ray_counts is None:
            cand = self._head(unshot, cand_n)
            return cand, np.zeros(len(cand), np.int64)
        cand, counts = self._all_fit(unshot, cand_n)
        if cand is not None:
            take = len(cand)
        else:
            cand, counts, take = self._sorted(unshot, cand_n)
        if len(cand):
            self.last_take = take
        return cand[:take], counts[:take]

    def _all_fit(self, unshot, cand_n):
        """Late in the solve every patch with unshot power fits in one batch: then the
        batch is all of them and needs no sorting.  (None, None) otherwise."""
        cand = np.flatnonzero(unshot > 0)
        if len(cand) <= cand_n:
            counts = self.ray_counts(unshot[cand])
            if counts.sum() <= self.batch_rays:
                return cand, counts
        return None, None

    def _sorted(self, unshot, cand_n):
        guess = min(cand_n, max(256, 2 * self.last_take))
        while True:
            cand = self._head(unshot, guess)
            counts = self.ray_counts(unshot[cand])
            csum = np.cumsum(counts)
            take = max(1, int(np.searchsorted(csum, self.batch_rays, side="right")))
            if take < len(cand) or guess >= cand_n or len(cand) < guess:
                return cand, counts, take
            guess = cand_n

    @staticmethod
    def _head(unshot, guess):
        """The ``guess`` patches of most unshot power (only those with some), sorted."""
        N = len(unshot)
        cand = np.argpartition(-unshot, guess - 1)[:guess] if guess < N else np.arange(N)
        cand = cand[np.argsort(-unshot[cand], kind="stable")]
        return cand[unshot[cand] > 0]


def _progress_adapter(progress, compact, t0, rays_fn):
    if progress is None:
        return None
    n = len(compact.index)

    def report(it, shots, B, dB, residual):
        B, dB = B[:n], dB[:n]                  # the fronts (back patches follow them)
        sol = Solution(compact.expand(B), compact.expand(dB),
                       ambient=_ambient(compact.rho, compact.area, dB),
                       reflectance=compact.scene.reflectance,
                       stats={"shots": shots, "iterations": it, "residual": residual})
        info = ProgressInfo(it, shots, rays_fn(), residual, time.perf_counter() - t0, sol)
        ret = progress(info)
        return not (ret is not None and not ret)
    return report


# ---------------------------------------------------------------- matrix
def matrix_solve(F, rho, E, area, method="gauss-seidel", *, tolerance=1e-3, omega=1.2,
                 max_iterations=10000, report=None):
    """Solve (I - diag(rho) F) B = E with the seed's Jacobi, Gauss-Seidel or SOR.

    The residual is the area-weighted unshot energy fraction sum_i A_i |r_i| / sum_i A_i E_i
    with r = E - (I - rho F) B, the same measure the progressive solver reports.
    Returns B, iterations, residual history, cancelled.
    """
    if method not in ("jacobi", "gauss-seidel", "sor"):
        raise ValueError(f"unknown matrix method {method!r}")
    if method == "sor" and not 0.0 < omega < 2.0:
        raise ValueError(f"omega must lie in (0, 2), got {omega}")
    N = len(area)
    B = E.astype(np.float64).copy()
    total = _power(E, area)
    if total <= 0:
        return B, 0, [], False
    diag = np.diagonal(F)[:, None] * rho                   # rho_i F_ii
    denom = 1.0 - diag
    history = []
    w = omega if method == "sor" else 1.0

    def residual_of(B):
        r = E - (B - rho * (F @ B))
        return float((np.abs(r) * area[:, None]).sum()) / total

    res = residual_of(B)
    it = 0
    cancelled = False
    while res > tolerance and it < max_iterations:
        if method == "jacobi":
            B = (E + rho * (F @ B) - diag * B) / denom
        else:
            # Sequential sweep of the seed: B_i uses the newest B_j (j < i).
            for i in range(N):
                gs = (E[i] + rho[i] * (F[i] @ B) - diag[i] * B[i]) / denom[i]
                B[i] = (1.0 - w) * B[i] + w * gs
        it += 1
        res = residual_of(B)
        history.append(res)
        if report is not None and report(it, it * N, B, None, res) is False:
            cancelled = True
            break
    return B, it, history, cancelled


#: Light samples per source and patch side for the patches' direct light (over
#: ``per_patch`` points; the solve's ``light_samples`` option).
PATCH_LIGHT_SAMPLES = 64


def _patch_direct(scene, caster, tris, sources, options, seeds, side=1.0, meter=None,
                  points_out=None, apart=()):
    """(len(tris),3) direct irradiance of lights and sky averaged over each patch (its
    ``side``: 1 front, -1 back): stratified points, more on large patches.
    ``points_out`` (dict): receives the points much brighter than usual ("points",
    "owner", their light "e") and the number of points per patch ("n_points").
    ``apart``: sources among ``sources`` whose light is also kept on its own, each one's
    (len(tris),3) in ``points_out["apart"]``."""
    per_patch = 4
    samples = max(1, int(options.get("light_samples", PATCH_LIGHT_SAMPLES)) // per_patch)
    counts = points_per_patch(scene.area[tris], per_patch, scene.area[scene.valid])
    pts, owner = patch_points(scene, tris, counts, seed=seeds[0])
    kw = dict(samples=samples, tris=np.asarray(tris)[owner], meter=meter)
    nrm = side * scene.normal[tris][owner]
    rest = [s for s in sources if not any(s is a for a in apart)]
    e = (direct_irradiance(scene, caster, pts, nrm, rest, seed=seeds[1], **kw) if rest
         else np.zeros((len(pts), 3)))
    if apart:
        own = []
        for i, src in enumerate(apart):
            ea = direct_irradiance(scene, caster, pts, nrm, [src], seed=seeds[1] + _seeds.PATCH_SUN * (i + 1), **kw)
            e += ea
            own.append(group_mean(owner, ea, len(tris)))
        points_out["apart"] = own
    if points_out is not None:
        # Only the much brighter than usual points are kept (a million faces have
        # millions of points): see _covered_hot_points.
        lum = e.sum(axis=1)
        pos = lum[lum > 0]
        hot = (np.flatnonzero(lum > _HOT_FACTOR * float(np.median(pos))) if len(pos)
               else np.zeros(0, np.int64))
        points_out.update(points=pts[hot], owner=owner[hot], e=e[hot],
                          n_points=np.bincount(owner, minlength=len(tris)))
    return group_mean(owner, e, len(tris))


#: A point of a patch's direct light this many times the median of the lit points' is
#: looked at by _covered_hot_points.
_HOT_FACTOR = 8.0


def _covered_hot_points(scene, caster, compact, open_backs, pts, owner, seed, meter=None):
    """(len(pts),) bool: which of the much brighter than usual points of the patches'
    direct light (``_patch_direct``'s ``points_out``) something closed covers: the
    ceiling right over a glowing panel hung a hair under it, lit by the panel's back.
    Their light is trapped there (it goes into the panel's back), so it is not the face's
    to reflect; the rest of the face is what the room sees.  Covered: most of 8 cosine
    rays meet backs other than ``open_backs`` (lit surfaces)."""
    if len(pts) == 0:
        return np.zeros(0, bool)
    return _covered(scene, caster, pts, compact.index[owner], compact.index[open_backs],
                    seed + seeds.VISIBLE_RAYS + 2, meter)


def _covered(scene, caster, pts, tris, open_tris, seed, meter=None):
    """(len(pts),) bool: the points (on triangles ``tris``) inside something closed --
    most of their _VISIBLE_RAYS cosine rays meet backs other than those of ``open_tris``
    (lit surfaces)."""
    from .direct import corner_gather

    is_open = np.zeros(scene.n_triangles, bool)
    is_open[open_tris] = True
    _, _, back = corner_gather(scene, caster, pts, scene.normal[tris],
                               np.zeros((scene.n_triangles, 3, 3)), None, samples=_VISIBLE_RAYS,
                               seed=seed, back_fraction=True, tris=tris, open_backs=is_open,
                               meter=meter)
    return back >= 0.75


def _exposed_backs(scene, caster, compact, seed, samples=16, meter=None, sources=None):
    """Compact positions of the patches whose back side gets a patch of its own.

    A few cosine rays from the back of each centroid.  A back whose rays nearly all hit
    the backs of faces is buried inside a closed object; one whose rays all miss (the
    underside of a ground plane) can send what it receives nowhere but into the void.
    Any other back sees other surfaces, and what it reflects reaches them.
    """
    from .direct import corner_gather
    tri = compact.index
    if caster is None or len(tri) == 0:
        return np.zeros(0, np.int64)
    # Reflected radiance 1/pi everywhere: E_refl / pi is the fraction of (cosine-weighted)
    # rays that land on the front of a face.
    _, e, back = corner_gather(scene, caster, scene.centroid[tri], -scene.normal[tri],
                               np.full((scene.n_triangles, 3, 3), 1 / np.pi), None,
                               samples=samples, seed=seed + seeds.EXPOSED_BACKS, back_fraction=True, tris=tri,
                               meter=meter)
    sees_fronts = e[:, 0] / np.pi > 0.5 / samples
    sees_open_backs = (back > 0.5 / samples) & (back < 0.9)
    exposed = sees_fronts | sees_open_backs
    # The inside of a closed object is buried only if no light gets there: a closed box
    # around a lamp (a sofa's base around the lamp inside it) is lit on its backs, and
    # every back that sees backs with patches is lit by them (all of the sofa's inside
    # was dark).
    # (A back whose rays all miss -- the underside of a ground -- stays without a patch.)
    rest = np.flatnonzero(~exposed & (back >= 0.9))
    if len(rest) and sources:
        from .direct import direct_irradiance
        lit = direct_irradiance(scene, caster, scene.centroid[tri[rest]], -scene.normal[tri[rest]],
                                sources, samples=4, seed=seed + seeds.EXPOSED_BACKS + 1,
                                tris=tri[rest], meter=meter).max(axis=1) > 0
        exposed[rest[lit]] = True
        rest = rest[~lit]
    if len(rest) and exposed.any():
        # One step further: backs whose rays land on backs with patches (the lit ones, and
        # those that see fronts).
        seen = np.zeros((scene.n_triangles, 3, 3))
        seen[tri[exposed]] = 1 / np.pi
        _, e2 = corner_gather(scene, caster, scene.centroid[tri[rest]], -scene.normal[tri[rest]],
                              np.zeros((scene.n_triangles, 3, 3)), None, samples=samples,
                              seed=seed + seeds.EXPOSED_BACKS + 2, tris=tri[rest], meter=meter,
                              reflected_back=seen)
        exposed[rest[e2[:, 0] / np.pi > 0.5 / samples]] = True
    return np.flatnonzero(exposed)


#: Points per cut face, and rays per point, of :func:`_visible_fractions`.
_VISIBLE_POINTS, _VISIBLE_RAYS = 16, 8
#: At most this factor on a covered patch's reflected power.
_MAX_VISIBLE_GAIN = 4.0


def _visible_fractions(scene, caster, compact, open_backs, seed, sources=(), meter=None):
    """(N,) the share of each patch's area that is not buried inside a closed object (1
    for most; None when no patch is cut).

    A floor cell that a block standing on it covers in part gets light only on its
    visible part and reflects it only from there.  The solve spreads what a patch receives
    over its whole area and shoots its reflected power from points all over it, so the
    rays from the buried part end inside the block: the light that the floor around a
    block reflects was short by that part (the Cornell box's indirect light 2 % dark at
    8 quads a wall, 8-13 % on one quad a wall).  The shots then carry their reflected
    power divided by this share, and the patch values handed on are those of the visible
    part.  Only faces that other geometry cuts (:func:`reconstruct._cut_faces`) are
    looked at: ``_VISIBLE_POINTS`` stratified points on each, buried where most of their
    ``_VISIBLE_RAYS`` cosine rays meet backs other than the ``open_backs`` (compact
    positions: backs that are surfaces, lit inside a closed box) and that no light of
    ``sources`` (the patch-level lights) reaches."""
    from .reconstruct import _cut_faces

    tri = compact.index
    if caster is None or len(tri) == 0:
        return None
    cut = np.flatnonzero(_cut_faces(scene, caster, tri))
    if len(cut) == 0:
        return None
    if meter is not None:
        meter.step("cut faces", len(cut) * _VISIBLE_POINTS * _VISIBLE_RAYS)
    pts, owner = patch_points(scene, tri[cut], _VISIBLE_POINTS, seed=seed + seeds.VISIBLE_POINTS)
    buried = _covered(scene, caster, pts, tri[cut][owner], tri[open_backs],
                      seed + seeds.VISIBLE_RAYS, meter)
    q = np.flatnonzero(buried)
    if len(q) and sources:
        # Lit all the same (the ceiling over a glowing panel's back, a hair above it): not
        # buried -- what it receives is not on the rest of the face.
        lit = direct_irradiance(scene, caster, pts[q], scene.normal[tri[cut]][owner[q]], sources,
                                samples=4, seed=seed + seeds.VISIBLE_RAYS + 1,
                                tris=tri[cut][owner[q]], meter=meter).max(axis=1) > 0
        buried[q[lit]] = False
    seen = group_mean(owner, (~buried).astype(np.float64)[:, None], len(cut))[:, 0]
    vis = np.ones(len(tri))
    # A face found wholly buried gets no light to speak of: left as it is; and no shot is
    # made more than _MAX_VISIBLE_GAIN times as strong (the estimate is of 16 points).
    vis[cut] = np.where(seen > 0, np.maximum(seen, 1.0 / _MAX_VISIBLE_GAIN), 1.0)
    return vis if np.any(vis < 1) else None


def _behind_any(scene, emitters, limit=2 * 10 ** 8):
    """Whether any receiving vertex lies behind the plane of one of the ``emitters``
    (else their backs light nothing).  True without looking when that would take more
    than ``limit`` dot products."""
    ok = scene.valid & scene.receives
    verts = np.unique(scene.triangles[ok])
    if len(verts) * len(emitters) > limit:
        return True
    V = scene.vertices[verts]
    n = scene.normal[emitters]
    c = np.einsum("ij,ij->i", n, scene.tri_vertices[emitters, 0])
    tol = 4 * scene.tri_epsilon[emitters] + 1e-30   # each emitter's own precision (not the scene's size)
    # The receivers' bounding box first: an emitter with all 8 box corners in front of
    # its plane (a ceiling light, a wall panel) has nothing behind it.
    lo, hi = V.min(axis=0), V.max(axis=0)
    box = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    straddle = (box @ n.T).min(axis=0) - c < -tol          # (8, E): a tiny product
    n, c, tol = n[straddle], c[straddle], tol[straddle]
    # Blocks of about 1M dot products, component by component (emitter-major, so the
    # min runs along contiguous rows): a BLAS product this large would start BLAS's own
    # threads just before the tracers need the cores.
    VT = np.ascontiguousarray(V.T)
    step = max(1, int(2 ** 20 // max(len(V), 1)))
    for a in range(0, len(n), step):
        nb = n[a:a + step]
        dots = np.multiply.outer(nb[:, 0], VT[0])
        dots += np.multiply.outer(nb[:, 1], VT[1])
        dots += np.multiply.outer(nb[:, 2], VT[2])
        if np.any(dots.min(axis=1) - c[a:a + step] < -tol[a:a + step]):
            return True
    return False


# ---------------------------------------------------------------- entry point
_PROGRESSIVE_DEFAULTS = dict(rays_per_patch=256, batch_rays=1 << 20, min_rays=16,
                             max_rays_per_call=1 << 20, patch_filter=True)
_OPTIONS = {"rays_per_patch", "batch_rays", "min_rays", "max_shots", "hemicube_resolution",
            "threads", "omega", "max_iterations", "max_rays_per_call", "light_samples",
            "element_size", "patch_filter"}


def solve(scene, method="progressive", form_factors="montecarlo", tolerance=0.01,
          max_seconds=None, seed=0, progress=None, **options):
    """Solve the radiosity equation B = E + rho F B for a PatchScene.

    method: "progressive" | "jacobi" | "gauss-seidel" | "sor".
    form_factors: "montecarlo" | "hemicube", or a precomputed (T,T) matrix from
        ``form_factor_matrix`` (then no rays are cast).
    tolerance: stop when the unshot (residual) energy is below this fraction of the
        emitted energy.
    progress(info: ProgressInfo): called after every batch / sweep; returning False
        (or another falsy value except None) cancels and returns the partial solution.

    Options (progressive): rays_per_patch (ray density: the emitted power is spread
    over rays_per_patch x patches rays, 256), batch_rays (rays per Embree batch, 2^20),
    min_rays (per shot, 16), max_shots, hemicube_resolution, threads, patch_filter (True:
    each patch is averaged with its neighbours that agree within their shot noise, see
    ``_patch_filter``; not on a cancelled solve).
    Options (matrix): rays_per_patch (rays per row of F, 4096), omega (SOR, 1.2),
    max_iterations, hemicube_resolution, threads.
    A scene with ``two_sided`` reflects on both sides (progressive only): back patches
    for the triangles whose back sees other surfaces; ``Solution.back_radiosity``.
    element_size (world units): substructuring -- patches longer than this are split
    into elements that receive light (the solve runs on the elements); results are
    returned per patch, and ``corner_radiance`` reconstructs from the elements.
    """
    if options.get("element_size"):
        return _solve_on_elements(scene, method, form_factors, tolerance, max_seconds, seed,
                                  progress, **options)
    options.pop("element_size", None)
    t0 = time.perf_counter()
    matrix = _check_arguments(scene, method, form_factors, tolerance, options)
    compact = _Compact(scene)
    if len(compact.index) == 0:
        raise ValueError("every triangle is degenerate (zero area): nothing to solve")
    stats = {"patches": int(len(compact.index)), "degenerate": scene.n_degenerate,
             "method": method, "form_factors": "matrix" if matrix is not None else form_factors}
    run = _Run(scene, compact, method, form_factors, matrix, tolerance, max_seconds, seed,
               options, stats, t0)
    patches, res = _run_solver(run, progress)
    stats["seconds"] = time.perf_counter() - t0
    stats["hit_fraction"] = res["hit"]
    return _solution(run, patches, res)


def _run_solver(run, progress):
    """The patches' light from lamps and sky (:class:`_ShootingPatches`), then the
    progressive or matrix solve: (patches, the solver's result).  Adds the ray counts and
    Embree's seconds to ``run.stats``."""
    from .progress import Meter

    scene, stats, options = run.scene, run.stats, run.options
    sources = _patch_light_sources(scene)
    caster = None
    try:
        if sources or run.matrix is None:
            caster = RayCaster(scene, options.get("threads"))
        # The patches' light from lamps and sky comes before the first batch (a minute at
        # 1M triangles): it reports its progress, and cancels, by rays.
        n = len(run.compact.index)
        meter = Meter(progress, {"light on the patches": 16 * n * len(sources),
                                 "back sides": 16 * n * run.with_backs}, stage="solve")
        patches = _ShootingPatches(run, caster, sources, meter)
        meter.close()
        if run.method == "progressive":
            res = _solve_progressive(run, caster, patches, progress)
        else:
            res = _solve_matrix(run, caster, patches, progress)
        if patches.H_gloss is not None:            # (the suns' gloss arrived: reflected light)
            nf = patches.n_front
            res["H_indirect"] = res["H_indirect"] + patches.H_gloss[:nf]
            if "H_back" in res and len(res["H_back"]):
                res["H_back"] = res["H_back"] + patches.H_gloss[nf:]
        stats["rays"] = caster.rays if caster else 0
        stats["embree_seconds"] = caster.seconds if caster else 0.0
        stats["embree_wall_seconds"] = caster.wall_seconds if caster else 0.0
    finally:
        if caster is not None:
            caster.close()
    return patches, res


def _check_arguments(scene, method, form_factors, tolerance, options):
    """Raise on bad arguments (and on a scene that emits nothing); the stored form-factor
    matrix, if one was given."""
    if method not in SOLVERS:
        raise ValueError(f"method must be one of {SOLVERS}, got {method!r}")
    matrix = None
    if isinstance(form_factors, np.ndarray):
        matrix = np.asarray(form_factors, np.float64)
        if matrix.shape != (scene.n_triangles,) * 2:
            raise ValueError(f"form factor matrix has shape {matrix.shape}, "
                             f"expected {(scene.n_triangles,) * 2}")
    elif form_factors not in FF_METHODS:
        raise ValueError(f"form_factors must be one of {FF_METHODS} or a matrix, got {form_factors!r}")
    unknown = set(options) - _OPTIONS
    if unknown:
        raise TypeError(f"unknown solve option(s): {', '.join(sorted(unknown))}")
    if not (tolerance >= 0):
        raise ValueError(f"tolerance must be >= 0, got {tolerance}")
    if not scene.emits():
        raise NothingEmits()
    return matrix


@dataclass
class _Run:
    """One solve's arguments, as ``solve`` checked them."""
    scene: object
    compact: _Compact
    method: str
    form_factors: object
    matrix: np.ndarray | None
    tolerance: float
    max_seconds: float | None
    seed: int
    options: dict
    stats: dict
    t0: float

    @property
    def with_backs(self):
        """Two-sided reflection: back patches (progressive ray casting only)."""
        return self.scene.two_sided and self.method == "progressive" and self.matrix is None


def _patch_light_sources(scene):
    """Lights and sky whose direct light is computed at patch level (not shot)."""
    sources = light_sources(scene, emitters=False)
    if scene.two_sided_emission:
        # The patches shoot toward their normal; what emitters send out of their backs
        # arrives like the light of a lamp: direct light at patch level.
        back = EmitterLight(scene, side="back")
        back.near_solid_angle = True        # the ceiling a hair over a panel's back
        if back.emits() and _behind_any(scene, back.index):
            sources.append(back)
    return sources


class _ShootingPatches:
    """The patches that shoot and receive: the valid triangles' fronts, then the backs
    that get patches of their own (two-sided).  ``area``, ``rho``, ``E``, ``reflected``
    (radiosity reflected from the lights' direct light ``E_lights``), ``row`` (Shooter
    rows) and ``tri`` (scene triangles) cover both; no copies without backs."""

    def __init__(self, run, caster, sources, meter=None):
        scene, compact, stats = run.scene, run.compact, run.stats
        self.n_front = len(compact.index)
        self.E_lights = np.zeros_like(compact.E)
        cuts = caster is not None and run.method == "progressive" and run.matrix is None
        points = {} if caster is not None else None
        # The suns' light on glossy patches apart: their gloss leaves along the lobe
        # (core.gloss), not spread like the rest.
        self.lobe = _gloss.Lobe.of(scene) if caster is not None else None
        suns = _gloss.suns_of(sources) if self.lobe is not None else []
        self.E_suns = []
        if sources:
            if meter is not None:
                meter.step("light on the patches")
            if points is None and suns:
                points = {}
            self.E_lights = _patch_direct(scene, caster, compact.index, sources, run.options,
                                          (run.seed + seeds.PATCH_POINTS, run.seed + seeds.PATCH_LIGHT), meter=meter,
                                          points_out=points, apart=suns)
            self.E_suns = points.pop("apart", []) if points is not None else []
        # Alpha cut-outs: only the part of a patch that is there reflects the light falling
        # on it (light that reaches it through rays already counts only that part).
        self.cov = scene.alpha.coverage() if scene.alpha is not None else None
        self.backs = np.zeros(0, np.int64)
        if run.with_backs:
            if meter is not None:
                meter.step("back sides")
            self.backs = _exposed_backs(scene, caster, compact, run.seed, meter=meter, sources=sources)
        elif scene.two_sided:
            stats["two_sided"] = "ignored: back sides need the progressive ray-cast solve"
        nb = self.n_backs = len(self.backs)
        self.E_lights_back = np.zeros((nb, 3))
        if nb and sources:
            if meter is not None:
                meter.step("light on the backs", 16 * nb * len(sources))
            self.E_lights_back = _patch_direct(scene, caster, compact.index[self.backs], sources,
                                               run.options, (run.seed + seeds.BACK_PATCH_POINTS, run.seed + seeds.BACK_PATCH_LIGHT),
                                               side=-1.0, meter=meter)
            if self.cov is not None:
                self.E_lights_back = self.E_lights_back * self.cov[compact.index[self.backs]][:, None]
        self.vis = None
        if caster is not None:
            # Backs a light lights directly are surfaces (a closed box around a lamp): the
            # part of a face inside such a box is not buried.  (The inside of a block on a
            # floor has back patches too -- it sees the floor under it -- but no light.)
            level = 1e-3 * float(np.mean(self.E_lights.sum(axis=1))) if len(self.E_lights) else 0.0
            lit = self.backs[self.E_lights_back.sum(axis=1) > level] if nb else self.backs
            if cuts:
                self.vis = _visible_fractions(scene, caster, compact, lit, run.seed, sources, meter)
            if points:
                covered = _covered_hot_points(scene, caster, compact, lit, points["points"],
                                              points["owner"], run.seed, meter)
                if covered.any():
                    N_c = len(compact.index)
                    owner, n_pts = points["owner"][covered], np.maximum(points["n_points"], 1)
                    trapped = np.stack([np.bincount(owner, weights=points["e"][covered, c], minlength=N_c)
                                        for c in range(3)], axis=1)
                    self.E_lights = np.maximum(self.E_lights - trapped / n_pts[:, None], 0.0)
                    share = 1.0 - np.bincount(owner, minlength=N_c) / n_pts
                    share = np.where(share > 0, np.maximum(share, 1.0 / _MAX_VISIBLE_GAIN), 1.0)
                    if cuts:        # (the matrix solvers take the light off, no more)
                        self.vis = share if self.vis is None else np.minimum(self.vis, share)
            stats["cut_patches"] = 0 if self.vis is None else int(np.count_nonzero(self.vis < 1))
            self.lit_backs = np.zeros(scene.n_triangles, bool)
            self.lit_backs[compact.index[lit]] = True
        if self.cov is not None:
            self.E_lights = self.E_lights * self.cov[compact.index][:, None]
        # (what the covered points and cut-outs took off the light, off the suns' too)
        self.E_suns = [np.minimum(e * (1.0 if self.cov is None else self.cov[compact.index][:, None]),
                                  self.E_lights) for e in self.E_suns]
        reflected = compact.rho * self.E_lights
        self.suns = suns
        if self.E_suns:
            on = self.lobe.on[compact.index][:, None]
            for sun, e in zip(suns, self.E_suns):
                reflected = reflected - on * self.lobe.shot_share(compact.index, -sun.direction) * e
            reflected = np.maximum(reflected, 0.0)
        self.area, self.rho, self.E, self.reflected = compact.area, compact.rho, compact.E, reflected
        self.row = self.tri = compact.index
        if nb:
            backs = self.backs
            self.area = np.r_[compact.area, compact.area[backs]]
            self.rho = np.vstack([compact.rho, compact.rho[backs]])
            self.E = np.vstack([compact.E, np.zeros((nb, 3))])
            self.reflected = np.vstack([reflected, compact.rho[backs] * self.E_lights_back])
            self.row = np.r_[compact.index, scene.n_triangles + np.arange(nb)]
            self.tri = np.r_[compact.index, compact.index[backs]]
        stats["back_patches"] = int(nb)
        self.H_gloss = None
        if self.E_suns:
            # The suns' gloss, shot once along each patch's lobe: it lights what it meets
            # (and is reflected on from there by the solve); what leaves goes to the sky.
            back_row = None
            if nb:
                back_row = np.full(len(compact.index), -1, np.int64)
                back_row[self.backs] = len(compact.index) + np.arange(nb)
            power = _gloss.shoot(scene, caster, self.lobe, compact.index, self.E_suns, suns,
                                 run.seed + seeds.PATCH_GLOSS, back_row=back_row)
            self.H_gloss = power / self.area[:, None]
            self.reflected = self.reflected + self.rho * self.H_gloss
            stats["gloss_rays"] = int(_gloss.SHOOT_RAYS * sum(
                int(np.count_nonzero(self.lobe.on[compact.index] & (e.max(axis=1) > 0))) for e in self.E_suns))


def _solve_progressive(run, caster, patches, progress):
    """Progressive refinement on the shooting patches, by ray casting or from the stored
    matrix; the fronts' and backs' results."""
    opts = dict(_PROGRESSIVE_DEFAULTS, **run.options)
    if run.matrix is not None:
        transport, ray_counts, min_rays = _MatrixTransport(run), None, 1
        rays_fn = lambda: 0  # noqa: E731
    else:
        transport = _RayTransport(run, caster, patches, opts)
        ray_counts, min_rays = transport.ray_counts, transport.min_rays
        rays_fn = lambda: caster.rays  # noqa: E731
    report = _progress_adapter(progress, run.compact, run.t0, rays_fn)
    # Large scenes get proportionally larger batches, so the O(N) bookkeeping of a batch
    # stays small beside its rays.
    batch_rays = int(opts["batch_rays"]) if "batch_rays" in run.options else \
        max(int(opts["batch_rays"]), 16 * len(run.compact.index))
    max_batch = None if ray_counts is None else batch_rays // max(min_rays, 1) + 1
    n = patches.n_front
    scale = None
    if patches.vis is not None:
        scale = np.ones(len(patches.area))
        scale[:n] = 1.0 / patches.vis
    r = progressive_refinement(
        patches.E, patches.rho, patches.area, transport, reflected=patches.reflected,
        tolerance=run.tolerance, max_seconds=run.max_seconds, max_shots=run.options.get("max_shots"),
        ray_counts=ray_counts, batch_rays=batch_rays, max_batch_patches=max_batch, report=report,
        reflect_scale=scale)
    run.stats.update(shots=r["shots"], iterations=r["iterations"], residual=r["residual"],
                     cancelled=r["cancelled"], stop_reason=r["reason"])
    if r["scale_dropped"]:
        run.stats["cut_scaling"] = "dropped: the unshot power grew"
    B, H_direct, H_indirect = r["B"][:n], r["H_emit"][:n] + patches.E_lights, r["H_refl"][:n]
    se = None if r["V"] is None else np.sqrt(np.maximum(r["V"][:n], 0.0)) / patches.area[:n]
    if scale is not None:
        # The values of the visible part of a patch that a closed object covers in part.
        s = scale[:n, None]
        B = patches.E[:n] + (B - patches.E[:n]) * s
        H_direct, H_indirect = H_direct * s, H_indirect * s
        if se is not None:
            se = se * s[:, 0]
    if se is not None and not r["cancelled"] and opts["patch_filter"]:
        B, H_direct, H_indirect = _patch_filter(run, patches, B, H_direct, H_indirect, se)
    return dict(B=B, dB=r["dB"][:n],
                H_direct=H_direct, H_indirect=H_indirect,
                B_back=r["B"][n:], H_back=r["H_refl"][n:],
                H_back_direct=r["H_emit"][n:] + patches.E_lights_back, hit=r["hit_fraction"])


#: The patch filter (:func:`_patch_filter`): neighbours whose received light agrees within
#: this many standard errors are averaged, _PATCH_FILTER_PASSES times.
_PATCH_FILTER_SIGMAS, _PATCH_FILTER_PASSES = 2.0, 2


def _patch_filter(run, patches, B, H_direct, H_indirect, se):
    """(B, H_direct, H_indirect) of the front patches averaged over their neighbours that
    agree with them within their shot noise.

    A patch's received light is a count of the rays that landed on it; with a few hundred
    rays a patch that noise is a few percent per patch (a closed furnace box: 2 %), while
    the light over a flat, evenly lit wall changes far more slowly.  Two patches that
    share an edge, lie in one plane (normals within about 18 degrees) and have the same
    reflectance and emission are averaged with equal weights when their received
    irradiance (channels summed) differs by at most _PATCH_FILTER_SIGMAS standard errors
    of the difference; ``se`` (N,): each patch's, from the squared powers of the rays it
    received (``_Hits.variance``).  A shadow's edge, a contact line or a lit spot differs
    by more and is kept.  The same rule as the gather's ``neighbour_filter``, on patches."""
    from .bins import bincount_rows

    scene = run.scene
    tri = np.asarray(patches.tri[:patches.n_front])        # the scene's triangles
    n = len(B)
    if len(tri) != n or n < 2:
        return B, H_direct, H_indirect
    t = scene.triangles[tri]
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    e.sort(axis=1)
    owner = np.tile(np.arange(n), 3)
    key = e[:, 0] * (int(e.max()) + 1) + e[:, 1]
    o = np.argsort(key, kind="stable")
    ks, ow = key[o], owner[o]
    same = np.flatnonzero(ks[1:] == ks[:-1])
    i, j = ow[same], ow[same + 1]
    keep = i != j
    i, j = i[keep], j[keep]
    if len(i) == 0:
        return B, H_direct, H_indirect
    nrm = scene.normal[tri]
    rho, E = patches.rho[:n], patches.E[:n]
    ok = (np.einsum("ij,ij->i", nrm[i], nrm[j]) > 0.95) \
        & np.all(rho[i] == rho[j], axis=1) & np.all(E[i] == E[j], axis=1)
    i, j = i[ok], j[ok]
    if len(i) == 0:
        return B, H_direct, H_indirect
    H = (H_direct + H_indirect).sum(axis=1)
    agree = np.abs(H[i] - H[j]) <= _PATCH_FILTER_SIGMAS * np.sqrt(se[i] ** 2 + se[j] ** 2)
    i, j = i[agree], j[agree]
    if len(i) == 0:
        return B, H_direct, H_indirect
    a = np.concatenate([i, j])
    b = np.concatenate([j, i])
    den = (1.0 + np.bincount(a, minlength=n))[:, None]
    out = [np.asarray(x, np.float64) for x in (B, H_direct, H_indirect)]
    for _ in range(_PATCH_FILTER_PASSES):
        out = [(x + bincount_rows(a, x[b], n)) / den for x in out]
    run.stats["filtered_patches"] = int(len(np.unique(a)))
    return tuple(out)


class _MatrixTransport:
    """Progressive transport from the stored matrix.

    The seed's dRad_j = rho_j dB_i F_ij A_i / A_j, with the reciprocity F_ij A_i / A_j =
    F_ji read from the stored matrix: this is Southwell relaxation of exactly the system
    (I - rho F) B = E the matrix solvers solve, even when a ray-cast F is not perfectly
    reciprocal."""

    def __init__(self, run):
        c = run.compact
        self.F = run.matrix[np.ix_(c.index, c.index)]
        self.area = c.area

    def __call__(self, shooters, counts, power):
        dB_s = power / self.area[shooters, None]
        return self.area[:, None] * (self.F[:, shooters] @ dB_s)


def _solve_matrix(run, caster, patches, progress):
    """The seed's Jacobi, Gauss-Seidel or SOR on the full (ray-cast or given) matrix."""
    compact, opts, stats = run.compact, run.options, run.stats
    if run.matrix is None:
        n = len(compact.index)
        if not formfactors.matrix_fits(n):
            raise SceneTooLarge(
                f"the {run.method} solver stores the full form-factor matrix: {n} patches "
                f"need about {formfactors.matrix_bytes(n) / 1e9:.1f} GB "
                f"(limit {formfactors.MATRIX_MEMORY_LIMIT / 1e9:.1f} GB); "
                "use method='progressive'")
        F = form_factor_matrix(run.scene, run.form_factors, opts.get("rays_per_patch", 4096), run.seed,
                               opts.get("hemicube_resolution"), caster=caster)
    else:
        F = run.matrix
    Fc = F[np.ix_(compact.index, compact.index)]
    source = compact.E + patches.reflected

    def unshot(B):                                   # |E - (I - rho F) B|
        return np.abs(source - (B - compact.rho * (Fc @ B)))

    report = _progress_adapter(progress, compact, run.t0,
                               (lambda: caster.rays) if caster else (lambda: 0))
    sweep_report = None
    if report is not None:
        def sweep_report(it, shots, B, _dB, res):
            return report(it, shots, B, unshot(B), res)
    B, it, history, cancelled = matrix_solve(
        Fc, compact.rho, source, compact.area, run.method, tolerance=run.tolerance,
        omega=opts.get("omega", 1.2), max_iterations=opts.get("max_iterations", 10000),
        report=sweep_report)
    dB = unshot(B)
    total = _power(source, compact.area)
    residual = history[-1] if history else (_power(dB, compact.area) / total if total > 0 else 0.0)
    stats.update(shots=it * len(compact.index), iterations=it, residual=residual,
                 residuals=history, cancelled=cancelled,
                 stop_reason="cancelled" if cancelled else
                 ("converged" if residual <= run.tolerance else "iteration limit"))
    # Gathered irradiance F B, split into the part straight from emitters and the rest.
    return dict(B=B, dB=dB, H_direct=Fc @ compact.E + patches.E_lights, H_indirect=Fc @ (B - compact.E),
                hit=float(np.clip((compact.area * Fc.sum(1)).sum() / compact.area.sum(), 0.0, 1.0)))


def _solution(run, patches, res):
    """The Solution over all triangles (zeros for the degenerate ones)."""
    scene, compact = run.scene, run.compact
    if patches.cov is not None:
        # Alpha cut-outs: the patch values are per whole patch (its transparent part
        # receives nothing); the irradiance handed on is that of the part that is there,
        # as at its corners (what the gather and the coarse-face test compare it with).
        inv = 1.0 / np.maximum(patches.cov, 1e-3)
        res = dict(res, H_direct=res["H_direct"] * inv[compact.index][:, None],
                   H_indirect=res["H_indirect"] * inv[compact.index][:, None])
        if len(patches.backs) and "H_back" in res:
            ib = inv[compact.index[patches.backs]][:, None]
            res.update(H_back=res["H_back"] * ib, H_back_direct=res["H_back_direct"] * ib)
    back_radiosity = back_direct = back_indirect = back_tris = None
    if run.with_backs:
        back_tris = compact.index[patches.backs]

        def on_backs(x):
            out = np.zeros((scene.n_triangles, 3))
            out[back_tris] = x
            return out
        back_radiosity = on_backs(res["B_back"])
        back_indirect = on_backs(res["H_back"])
        back_direct = on_backs(res["H_back_direct"])
    dB = res["dB"]
    suns = None
    if patches.E_suns:
        inv_c = 1.0 if patches.cov is None else 1.0 / np.maximum(patches.cov, 1e-3)[compact.index][:, None]
        suns = [compact.expand(e * inv_c) for e in patches.E_suns]
    return Solution(compact.expand(res["B"]), compact.expand(dB), run.stats, irradiance_suns=suns,
                    ambient=_ambient(compact.rho, compact.area, dB, res["hit"]),
                    reflectance=scene.reflectance,
                    irradiance_direct=compact.expand(res["H_direct"]),
                    irradiance_indirect=compact.expand(res["H_indirect"]),
                    back_radiosity=back_radiosity, back_irradiance_direct=back_direct,
                    back_irradiance_indirect=back_indirect, backs=back_tris)


# ---------------------------------------------------------------- ray-cast transport
class _RayTransport:
    """Power (N,C) arriving on the front of every patch from the shooters, by ray casting.

    Shooters of equal ray count are taken in spatial (Morton) order, so consecutive rays
    start close together; a bright shooter is split into pieces of at most one slice
    (each with its own random start: an independent stratified set).  The batch is cut
    into slices of about 32k rays (:class:`_Slices`).  This thread makes each slice's
    rays and reduces its hits (:class:`_Hits`) -- all the NumPy work, so no two threads
    take turns at the GIL -- and keeps the other cores' tracer threads
    (``caster.submit``) fed with slices; while they are busy it traces slices itself
    (:meth:`_trace`).  Every ray's power is a whole multiple of a power-of-two unit per
    channel, so all sums are exact and the order in which slices come back does not
    matter: a seed gives bit-identical results with any number of threads.
    """

    def __init__(self, run, caster, patches, opts):
        scene = run.scene
        self.caster, self.method = caster, run.form_factors
        self.rng = np.random.default_rng(run.seed)
        total = _power(patches.E + patches.reflected, patches.area)
        self.p_ray = total / (opts["rays_per_patch"] * patches.n_front)
        self.min_rays = int(opts["min_rays"])
        self.hres = opts.get("hemicube_resolution")
        if self.method == "hemicube":
            from .formfactors import default_hemicube_resolution
            from .sampling import hemicube_cells
            self.hres = self.hres or default_hemicube_resolution(4096)
            self.min_rays = max(self.min_rays, len(hemicube_cells(self.hres)[0]))
        self.shooter = Shooter(scene)
        if patches.n_backs:
            self.shooter.add_backs(run.compact.index[patches.backs])
        self.row = patches.row
        n = self.n_patches = len(patches.tri)
        # Rank of every patch along a Morton (Z-order) curve: unique sort keys.
        self.spatial = np.empty(n, np.int64)
        self.spatial[np.argsort(morton_keys(scene.centroid[patches.tri]), kind="stable")] = np.arange(n)
        self.slice_rays = min(1 << 15, int(opts["max_rays_per_call"]))
        self.hits = _Hits(caster, patches, n, self.slice_rays, exact_weights=self.method == "montecarlo")
        # Shooter rows of the patches a closed object covers in part (None: none).
        self.cut_row = None
        if getattr(patches, "vis", None) is not None:
            self.cut_row = np.zeros(scene.n_triangles + patches.n_backs, bool)
            self.cut_row[run.compact.index[patches.vis < 1]] = True
        # Rays queued per tracer, relative to a slice this thread traces itself.
        self.backlog_factor = 3.0 * (caster.threads - 1) if caster.threads > 1 else 0.0

    def ray_counts(self, P):
        """Rays of a shooter of unshot power P: about P / p_ray, at least min_rays."""
        return Shooter.round_counts(np.maximum(np.ceil(P / self.p_ray), self.min_rays))

    def __call__(self, shooters, counts, power):
        # Largest counts first (equal counts: one block, in Morton order).
        order = np.argsort(self.spatial[shooters] - counts * self.n_patches)
        shooters, counts, power = shooters[order], counts[order], power[order]
        slices = _Slices(self, shooters, counts)
        # The first slice goes to the tracers before the powers are prepared.
        pending = deque()
        if self.caster.threads > 1:
            sl, org, dirs, owner, w = slices.rays(0)
            pending.append((sl, dirs, owner, w, self.caster.submit(org, dirs)))
        self.hits.start(slices.powers(power),
                        None if self.cut_row is None else self.cut_row[slices.pat])
        self._trace(slices, pending)
        self.last_var = self.hits.variance()
        return self.hits.result()

    def _trace(self, slices, pending):
        """Trace every slice: queued for the tracers while their backlog is short, else
        on this thread; each slice's hits go to ``self.hits`` as it comes back."""
        caster, k = self.caster, len(pending)
        while k < slices.n or pending:
            if pending and (k >= slices.n or pending[0][-1].done()):
                sl, dirs, owner, w, job = pending.popleft()
                prim = job.result()
            else:
                sl, org, dirs, owner, w = slices.rays(k)
                # Rays queued for the tracers and not yet traced: while this thread traces
                # a slice, they must keep the tracers busy.  (In a small batch, once they
                # hold what is left, this thread takes its share.)
                backlog = sum(len(p[2]) for p in pending if not p[-1].done())
                k += 1
                if backlog < min(self.backlog_factor * len(org),
                                 (caster.threads - 1) * slices.rest[k - 1]):
                    pending.append((sl, dirs, owner, w, caster.submit(org, dirs)))
                    continue
                prim = caster.intersect_prims(org, dirs, serial=True)
            self.hits.add(prim, dirs, owner, w, sl)
        self.hits.flush()


class _Slices:
    """One batch's shots cut into pieces (a bright shooter's rays in several) and the
    pieces grouped into slices of rays traced in one Embree call."""

    def __init__(self, tr, shooters, counts):
        self.tr = tr
        # A small batch is cut finer (down to 4k rays), so every worker gets work.
        cut = int(min(tr.slice_rays, max(1 << 12, int(counts.sum()) // 8)))
        pieces = self.pieces = -(-counts // cut)
        self.pat = np.repeat(tr.row[shooters], pieces)
        split = pieces > 1                                # counts are already rounded
        sub = counts.copy()
        if split.any():
            sub[split] = Shooter.round_counts(-(-counts[split] // pieces[split]))
        sub = self.sub = np.repeat(sub, pieces)
        self.shift = tr.rng.random((len(self.pat), 4 if tr.method == "hemicube" else 1))
        # Slices of ``cut`` rays, but the first (so that the tracers start at once) and
        # the last ones (the small shots, so that all threads run out of work at about
        # the same time) of 4k.
        start = np.cumsum(sub) - sub
        head = max(int(start[-1] + sub[-1]) - 2 * cut * tr.caster.threads, 0)
        first = min(1 << 12, head)
        group = np.where(start < head, 1 + (start - first) // cut,
                         head // cut + 2 + (start - head) // (1 << 12))
        group[start < first] = 0
        self.bounds = np.r_[0, np.flatnonzero(np.diff(group)) + 1, len(self.pat)]
        self.n = len(self.bounds) - 1
        # Rays from each slice to the end of the batch.
        self.rest = np.cumsum(np.add.reduceat(sub, self.bounds[:-1])[::-1])[::-1]

    def rays(self, k):
        """(slice of the pieces, origins, directions, owner, weights) of slice k."""
        sl = slice(self.bounds[k], self.bounds[k + 1])
        tr = self.tr
        return (sl,) + tr.shooter.rays(self.pat[sl], self.sub[sl], self.shift[sl], tr.method, tr.hres)

    def powers(self, power):
        """(C, pieces) the power of each piece (Monte Carlo: of each of its rays) in whole
        multiples of the channel's ``unit`` (C,), and that unit."""
        pieces, sub = self.pieces, self.sub
        pw = np.repeat(power / pieces[:, None], pieces, axis=0)
        total = pw.sum(0)
        unit = np.exp2(np.ceil(np.log2(np.maximum(total, 1e-200))) - 50)
        if self.tr.method == "montecarlo":               # every ray of a shooter carries pw / n
            pw = np.rint(pw / sub[:, None] / unit) * unit
        return np.ascontiguousarray(pw.T), unit           # a channel's powers contiguous


class _Hits:
    """Reduces ray hits to the power per patch: hits and their powers are held in
    buffers and summed per patch (``bincount``) once ``flush_rays`` are held.  Row 0 of
    the sums is a dummy patch for misses and absorbed back hits; patch k is row k + 1."""

    def __init__(self, caster, patches, n_patches, slice_rays, exact_weights):
        self.n_patches, self.exact_weights = n_patches, exact_weights
        # O(N) output per flush; small buffers stay in the core's cache.
        self.flush_rays = max(1 << 16, 2 * n_patches)
        self.cap = self.flush_rays + slice_rays
        self.jbuf, self.wbuf = np.empty(self.cap, np.int64), np.empty((6, self.cap))
        self.acc = np.zeros((6, n_patches + 1))
        self.acc2 = np.zeros(n_patches + 1)          # sum of squared ray powers per patch
        self.normal_ext = np.vstack([np.zeros((1, 3), np.float32), caster.prim_normal])
        # Two-sided: row of the back patch of patch k (k + 1), 0 (the dummy) for none.
        self.back_ext = None
        if patches.n_backs:
            n_front, nb = patches.n_front, patches.n_backs
            self.back_ext = np.zeros(n_front + 1, np.int64)
            self.back_ext[1 + patches.backs] = 1 + n_front + np.arange(nb)
        self.held = 0
        # Backs that are not lit surfaces, per primitive (+ 1): a ray of a patch that a
        # closed object covers in part that meets one left from the covered part (the
        # patch's shots carry their power divided by its visible share).
        self.dark_back_ext = None
        if getattr(patches, "vis", None) is not None:
            self.dark_back_ext = np.r_[False, ~patches.lit_backs[caster.prim_to_tri]]
        self.cut_piece = None

    def start(self, powers, cut_piece=None):
        """A batch's piece powers (:meth:`_Slices.powers`) and, per piece, whether its
        shooter is a patch a closed object covers in part (None: none is)."""
        self.pwT, self.unit = powers
        self.C = self.pwT.shape[0]
        self.acc[:self.C] = 0.0
        self.acc2[:] = 0.0
        self.held = 0
        self.cut_piece = cut_piece if cut_piece is not None and cut_piece.any() else None

    def add(self, prim, dirs, owner, w, sl):
        """The hits ``prim`` of a slice's rays (directions, owner piece, cell weight)."""
        M, C, held = len(prim), self.C, self.held
        if held + M > self.cap:
            held = self._flush(held)
        # Straight into the buffers, with no compaction.  Embree's numbering is the
        # compact one; + 1 for the dummy: a miss (-1) or a hit on the back of a patch is
        # absorbed, it counts on the dummy patch.
        jb = self.jbuf[held:held + M]
        jb[:] = prim                                      # (a cast and an add in place:
        jb += 1                                           # faster than one casting add)
        nrm = np.take(self.normal_ext, jb, axis=0, mode="clip")
        facing = dirs[:, 0] * nrm[:, 0]
        facing += dirs[:, 1] * nrm[:, 1]
        facing += dirs[:, 2] * nrm[:, 2]
        drop = None
        if self.cut_piece is not None:
            cp = self.cut_piece[sl]
            if cp.any():                                  # rays from a covered part: lost
                drop = (facing >= 0.0) & np.take(cp, owner, mode="clip") \
                    & np.take(self.dark_back_ext, jb, mode="clip")
        if self.back_ext is None:
            np.putmask(jb, facing >= 0.0, 0)
        else:                                             # counts on the back patch, if any
            np.copyto(jb, np.take(self.back_ext, jb, mode="clip"), where=facing >= 0.0)
        if drop is not None:
            np.putmask(jb, drop, 0)
        wb = self.wbuf[:C, held:held + M]
        for c in range(C):                                # mode="clip": no buffered copy of out
            np.take(self.pwT[c, sl], owner, out=wb[c], mode="clip")
        if not self.exact_weights:                        # hemicube: per-cell weights
            unit = self.unit
            np.multiply(wb, w / unit[:, None], out=wb)
            np.rint(wb, out=wb)
            wb *= unit[:, None]
        held += M
        if held >= self.flush_rays:
            held = self._flush(held)
        self.held = held

    def flush(self):
        if self.held:
            self.held = self._flush(self.held)

    def _flush(self, held):
        j = self.jbuf[:held]
        for c in range(self.C):
            self.acc[c] += np.bincount(j, weights=self.wbuf[c, :held], minlength=self.n_patches + 1)
        w = self.wbuf[:self.C, :held].sum(axis=0)
        self.acc2 += np.bincount(j, weights=w * w, minlength=self.n_patches + 1)
        return 0

    def result(self):
        return self.acc[:self.C, 1:].T.copy()

    def variance(self):
        """(N,) the sum of the squared powers of the rays that landed on each patch."""
        return self.acc2[1:].copy()



def _to_parents(emap, x, n_parent, among=None):
    """Area-weighted mean of element values per parent patch (``among``: only over these
    elements, e.g. those with a back patch; None if there are no values)."""
    if x is None:
        return None
    w = emap.scene.area * emap.scene.valid
    if among is not None:
        w = w * np.isin(np.arange(len(w)), among)
    return group_mean(emap.parent, x, n_parent, w)


def _solve_on_elements(scene, method, form_factors, tolerance, max_seconds, seed, progress,
                       element_size, **options):
    from .elements import subdivide

    if isinstance(form_factors, np.ndarray):
        raise ValueError("element_size cannot be combined with a precomputed form-factor matrix")
    emap = subdivide(scene, float(element_size))
    T = scene.n_triangles
    wrapped = None
    if progress is not None:
        def wrapped(info):
            el = getattr(info, "solution", None)
            if el is None:  # a StageProgress of the solve's set-up: nothing to map
                return progress(info)
            parent = Solution(_to_parents(emap, el.radiosity, T), _to_parents(emap, el.unshot, T),
                              dict(el.stats), ambient=el.ambient, reflectance=scene.reflectance)
            return progress(ProgressInfo(info.iteration, info.shots, info.rays, info.residual,
                                         info.seconds, parent))
    el = solve(emap.scene, method, form_factors, tolerance, max_seconds, seed, wrapped, **options)
    stats = dict(el.stats, elements=emap.scene.n_triangles, patches=int(scene.valid.sum()),
                 degenerate=scene.n_degenerate)
    return Solution(_to_parents(emap, el.radiosity, T), _to_parents(emap, el.unshot, T), stats,
                    ambient=el.ambient, reflectance=scene.reflectance,
                    irradiance_direct=_to_parents(emap, el.irradiance_direct, T),
                    irradiance_indirect=_to_parents(emap, el.irradiance_indirect, T),
                    # A parent's back: the mean over its elements that have a back patch.
                    back_radiosity=_to_parents(emap, el.back_radiosity, T, el.backs),
                    back_irradiance_direct=_to_parents(emap, el.back_irradiance_direct, T, el.backs),
                    back_irradiance_indirect=_to_parents(emap, el.back_irradiance_indirect, T,
                                                         el.backs),
                    backs=None if el.backs is None else np.unique(emap.parent[el.backs]),
                    irradiance_suns=(None if el.irradiance_suns is None
                                     else [_to_parents(emap, e, T) for e in el.irradiance_suns]),
                    elements=(emap, el))
