"""Light sources beside emissive patches, in Cycles' units (DESIGN.md section 3).

Every light answers ``sample(X, N, u)`` for receiving points X with normals N and unit
square samples u (M, 2): the unit direction from X to a point on the light, the distance
(``inf`` for the sun), and the irradiance that sample contributes at X if nothing blocks
it (receiver cosine included).  Averaging over samples, with shadow rays, gives the
direct irradiance E; a diffuse surface then shows L = rho E / pi.  Lights of one color
also answer ``sample_g``: the same with the irradiance split as g (M,) x color (3,), so
that a caller sums one channel instead of three.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["PointLight", "SpotLight", "SunLight", "AreaLight", "EmitterLight", "SkyLight"]

_FAR = 1e30


def _vec3(x, name):
    a = np.asarray(x, np.float64).reshape(-1)
    if a.size == 1:
        a = np.repeat(a, 3)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected three finite numbers, got {x!r}")
    return a


def _unit(x, name):
    a = _vec3(x, name)
    n = np.linalg.norm(a)
    if n == 0:
        raise ValueError(f"{name}: must not be the zero vector")
    return a / n


def _basis(w):
    """Orthonormal (M,3) u, v completing unit vectors w (M,3)."""
    a = np.where(np.abs(w[:, :1]) > 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
    u = np.cross(a, w)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(w, u)


def _nonneg(power, name):
    p = _vec3(power, name)
    if np.any(p < 0):
        raise ValueError(f"{name}: must be >= 0, got {power!r}")
    return p


def _disk(u):
    r = np.sqrt(u[:, 0])
    phi = 2 * np.pi * u[:, 1]
    return r * np.cos(phi), r * np.sin(phi)


class _OneColor:
    """A source of one color: ``sample_g`` gives (directions, distances, the geometric
    factor per sample, the color); ``sample`` the same with (M,3) contributions."""

    def sample(self, X, N, u):
        d, dist, g, color = self.sample_g(X, N, u)
        return d, dist, np.asarray(g)[:, None] * color[None, :]


@dataclass
class PointLight(_OneColor):
    """Point light of ``power`` watts (RGB, color and exposure applied): intensity P/(4 pi).

    With a radius r > 0 it is Cycles' soft light: with ``soft_falloff`` (Blender's
    default) a disc of radius r facing the receiver, radiance P / (4 pi^2 r^2); without
    it a sphere of radius r (sampled by the cone it subtends), which, when fully visible,
    lights exactly like the point.
    """
    position: np.ndarray
    power: np.ndarray
    radius: float = 0.0
    soft_falloff: bool = True

    def __post_init__(self):
        self.position = _vec3(self.position, "position")
        self.power = _nonneg(self.power, "power")
        self.radius = float(self.radius)
        if not self.radius >= 0:
            raise ValueError("radius: must be >= 0")

    def emits(self):
        return bool(np.any(self.power > 0))

    def _falloff(self, dirs):
        """Intensity along ``dirs`` (unit, from the light toward the receiver) relative
        to P / (4 pi): 1 for a point light."""
        return 1.0

    def sample_g(self, X, N, u):
        c = self.position
        w = c - X
        dc = np.maximum(np.linalg.norm(w, axis=1), 1e-12)
        wn = w / dc[:, None]
        r = self.radius
        if r > 0 and not self.soft_falloff:
            # Sphere: uniform directions in the cone it subtends; E = L cos_x * Omega.
            inside = dc <= r
            sin_max = np.minimum(r / dc, 1.0)
            cos_max = np.sqrt(np.maximum(0.0, 1 - sin_max ** 2))
            ct = 1 - u[:, 0] * (1 - cos_max)
            st = np.sqrt(np.maximum(0.0, 1 - ct * ct))
            phi = 2 * np.pi * u[:, 1]
            a, b = _basis(wn)
            d = (st * np.cos(phi))[:, None] * a + (st * np.sin(phi))[:, None] * b + ct[:, None] * wn
            dist = dc * ct - np.sqrt(np.maximum(r * r - (dc * st) ** 2, 0.0))
            omega = 2 * np.pi * (1 - cos_max)
            radiance_scale = omega / (np.pi * r * r)        # I / (pi r^2) * Omega
            cos_x = np.maximum(np.einsum("ij,ij->i", d, N), 0.0)
            g = self._falloff(-d) * cos_x * radiance_scale
            if np.any(inside):                             # receiver inside the sphere: a point
                cx = np.maximum(np.einsum("ij,ij->i", wn, N), 0.0)
                g[inside] = (self._falloff(-wn) * cx / dc ** 2)[inside]
                d[inside], dist[inside] = wn[inside], dc[inside]
            return d, np.maximum(dist, 1e-12), g, self.power / (4 * np.pi)
        if r > 0:
            # Disc facing the receiver: each sample P/(4 pi) cos_x cos_y / d^2.
            a, b = _basis(-wn)
            x, y = _disk(u)
            Y = c + r * (x[:, None] * a + y[:, None] * b)
            d = Y - X
            dist = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
            d /= dist[:, None]
            cos_y = np.maximum(np.einsum("ij,ij->i", d, wn), 0.0)
        else:
            d, dist, cos_y = wn, dc, 1.0
        cos_x = np.maximum(np.einsum("ij,ij->i", d, N), 0.0)
        # A spot's cone is evaluated along each sample's own ray, as Cycles does.
        g = self._falloff(-d) * cos_x * cos_y / dist ** 2
        return d, dist, g, self.power / (4 * np.pi)


@dataclass
class SpotLight(PointLight):
    """Spot light: a point light times Cycles' cone falloff.

    ``direction``: where the spot points (the light's local -Z); ``spot_size``: full cone
    angle (rad); ``spot_blend`` in [0, 1] softens the edge with a smoothstep.
    """
    direction: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -1.0]))
    spot_size: float = np.pi / 4
    spot_blend: float = 0.15

    def __post_init__(self):
        super().__post_init__()
        self.direction = _unit(self.direction, "direction")
        self.spot_size = float(self.spot_size)
        self.spot_blend = float(self.spot_blend)
        if not 0 < self.spot_size <= np.pi:
            raise ValueError("spot_size: must lie in (0, pi]")
        if not 0 <= self.spot_blend <= 1:
            raise ValueError("spot_blend: must lie in [0, 1]")

    def _falloff(self, dirs):
        """``dirs``: unit vectors from the light center toward the receivers."""
        cos_half = np.cos(self.spot_size / 2)
        smooth = (1.0 - cos_half) * self.spot_blend
        c = np.einsum("ij,j->i", dirs, self.direction)      # light-to-receiver vs axis
        t = c - cos_half
        f = np.where(c > cos_half, 1.0, 0.0)
        if smooth > 0:
            s = np.clip(t / smooth, 0.0, 1.0)
            f = np.where((c > cos_half) & (t < smooth), s * s * (3 - 2 * s), f)
        return f


@dataclass
class SunLight(_OneColor):
    """Distant light: ``irradiance`` W/m^2 (strength x color x 2^exposure) on a surface
    facing it; ``direction`` is where the light travels; ``angle`` its angular diameter."""
    direction: np.ndarray
    irradiance: np.ndarray
    angle: float = 0.0

    def __post_init__(self):
        self.direction = _unit(self.direction, "direction")
        self.irradiance = _nonneg(self.irradiance, "irradiance")
        self.angle = float(self.angle)
        if not 0 <= self.angle < np.pi:
            raise ValueError("angle: must lie in [0, pi)")

    def emits(self):
        return bool(np.any(self.irradiance > 0))

    def sample_g(self, X, N, u):
        """Uniform directions in the sun's cone, float32 (what the shadow rays take), one
        component at a time: an (M,3) broadcast runs NumPy's inner loop over 3 elements,
        and this runs at every mesh corner times the direct-light samples."""
        M = len(N)
        w = -self.direction
        f32 = np.float32
        d = np.empty((M, 3), f32)
        if self.angle > 0:
            # 1 - cos(theta) = u (1 - cos_max), uniform in solid angle; sin from it without
            # the cancellation of 1 - cos^2 (the sun's cone is ~0.5 degrees wide).
            s1 = np.multiply(u[:, 0], f32(1 - np.cos(self.angle / 2)), dtype=f32)
            ct = np.subtract(f32(1), s1, dtype=f32)
            st = np.sqrt(s1 * (f32(2) - s1))
            phi = np.multiply(u[:, 1], f32(2 * np.pi), dtype=f32)
            cx, cy = st * np.cos(phi), st * np.sin(phi)
            a, b = (x[0] for x in _basis(w[None, :]))      # one frame for every sample
            for k in range(3):
                np.multiply(cx, f32(a[k]), out=d[:, k])
                d[:, k] += cy * f32(b[k])
                d[:, k] += ct * f32(w[k])
        else:
            d[:] = w.astype(f32)
        cos_x = d[:, 0] * N[:, 0]
        cos_x += d[:, 1] * N[:, 1]
        cos_x += d[:, 2] * N[:, 2]
        np.maximum(cos_x, 0.0, out=cos_x)
        return d, np.full(M, np.inf), cos_x, self.irradiance


@dataclass
class AreaLight(_OneColor):
    """One-sided area light of ``power`` watts: radiance P / (pi A) toward the local -Z.

    ``matrix``: the light object's 4x4 world matrix (its scale scales the size);
    ``shape``: SQUARE | RECTANGLE | DISK | ELLIPSE; ``size_x``/``size_y``: edge lengths or
    diameters (SQUARE and DISK use size_x for both).
    """
    matrix: np.ndarray
    shape: str
    size_x: float
    size_y: float
    power: np.ndarray

    def __post_init__(self):
        m = np.asarray(self.matrix, np.float64)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise ValueError("matrix: expected a finite 4x4 matrix")
        self.matrix = m
        if self.shape not in ("SQUARE", "RECTANGLE", "DISK", "ELLIPSE"):
            raise ValueError(f"shape: unknown area light shape {self.shape!r}")
        self.size_x = float(self.size_x)
        self.size_y = float(self.size_x if self.shape in ("SQUARE", "DISK") else self.size_y)
        if not (self.size_x > 0 and self.size_y > 0):
            raise ValueError("size: must be > 0")
        self.power = _nonneg(self.power, "power")
        self.center = m[:3, 3]
        self.axis_x = m[:3, 0] * self.size_x          # full extent vectors
        self.axis_y = m[:3, 1] * self.size_y
        n = -np.cross(self.axis_x, self.axis_y)
        nn = np.linalg.norm(n)
        if nn == 0:
            raise ValueError("matrix: the light is flat in x or y (zero scale)")
        self.normal = n / nn
        rect = nn
        self.area = rect if self.shape in ("SQUARE", "RECTANGLE") else rect * np.pi / 4
        self.radiance = self.power / (np.pi * self.area)

    def emits(self):
        return bool(np.any(self.power > 0))

    def sample_g(self, X, N, u):
        if self.shape in ("SQUARE", "RECTANGLE") and self._orthogonal():
            return self._sample_solid_angle(X, N, u)
        if self.shape in ("SQUARE", "RECTANGLE"):
            sx, sy = u[:, 0] - 0.5, u[:, 1] - 0.5
        else:
            x, y = _disk(u)
            sx, sy = 0.5 * x, 0.5 * y
        Y = self.center + sx[:, None] * self.axis_x + sy[:, None] * self.axis_y
        d = Y - X
        dist = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
        d /= dist[:, None]
        cos_x = np.maximum(np.einsum("ij,ij->i", d, N), 0.0)
        cos_y = np.maximum(-np.einsum("ij,j->i", d, self.normal), 0.0)
        return d, dist, cos_x * cos_y * self.area / dist ** 2, self.radiance


    def _orthogonal(self):
        ax, ay = self.axis_x, self.axis_y
        return abs(ax @ ay) <= 1e-9 * np.linalg.norm(ax) * np.linalg.norm(ay)

    def _sample_solid_angle(self, X, N, u):
        """Uniform in the solid angle the rectangle subtends at each point (Urena, Fajardo
        and King 2013, "An area-preserving parametrization for spherical rectangles"), as
        Cycles samples rectangle lights: a point close to the light is then as quiet as a
        far one (uniform on the area, a wall 0.12 m from a 0.5 m light was 6 % noisy at
        64 samples).  g = (solid angle) x cos at the point; 0 behind the light."""
        ex, ey = self.axis_x, self.axis_y
        lx, ly = np.linalg.norm(ex), np.linalg.norm(ey)
        xh, yh = ex / lx, ey / ly
        zh = np.cross(xh, yh)
        dv = (self.center - 0.5 * ex - 0.5 * ey) - X             # to the corner
        x0, y0, z0 = dv @ xh, dv @ yh, dv @ zh
        flip = np.where(z0 > 0, -1.0, 1.0)                       # z toward the point's side
        z0 = z0 * flip
        x1, y1 = x0 + lx, y0 + ly
        z0 = np.minimum(z0, -1e-300)
        zz = z0 * z0
        l0, l1 = np.sqrt(zz + y0 * y0), np.sqrt(zz + x1 * x1)
        l2, l3 = np.sqrt(zz + y1 * y1), np.sqrt(zz + x0 * x0)
        g0 = np.arccos(np.clip(y0 * x1 / (l0 * l1), -1, 1))     # -n0.n1, ... (the corners)
        g1 = np.arccos(np.clip(-x1 * y1 / (l1 * l2), -1, 1))
        g2 = np.arccos(np.clip(x0 * y1 / (l2 * l3), -1, 1))
        g3 = np.arccos(np.clip(-x0 * y0 / (l3 * l0), -1, 1))
        b0, b1 = -y0 / l0, y1 / l2
        k = 2 * np.pi - g2 - g3
        S = np.maximum(g0 + g1 - k, 0.0)                         # the solid angle
        au = u[:, 0] * S + k
        sa = np.sin(au)
        sa = np.where(np.abs(sa) < 1e-12, 1e-12, sa)
        fu = (np.cos(au) * b0 - b1) / sa
        cu = np.clip(np.where(fu > 0, 1.0, -1.0) / np.sqrt(fu * fu + b0 * b0), -1, 1)
        xu = np.clip(-(cu * z0) / np.sqrt(np.maximum(1 - cu * cu, 1e-300)), x0, x1)
        dd = np.sqrt(xu * xu + zz)
        h0 = y0 / np.sqrt(dd * dd + y0 * y0)
        h1 = y1 / np.sqrt(dd * dd + y1 * y1)
        hv = h0 + u[:, 1] * (h1 - h0)
        hv2 = hv * hv
        yv = np.where(hv2 < 1 - 1e-9, hv * dd / np.sqrt(np.maximum(1 - hv2, 1e-300)), y1)
        d = xu[:, None] * xh + yv[:, None] * yh + (z0 * flip)[:, None] * zh
        dist = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
        d /= dist[:, None]
        cos_x = np.maximum(np.einsum("ij,ij->i", d, N), 0.0)
        front = (X - self.center) @ self.normal > 0                # the lit side
        return d, dist, np.where(front, cos_x * S, 0.0), self.radiance


#: The largest value of one light sample of a glowing face (cos / solid-angle density),
#: as a multiple of its radiance: 4 pi, four times a whole hemisphere of it.
_G_MAX = 4 * np.pi
#: Glowing triangles that a point sees under more than this solid angle (sr) are sampled
#: by solid angle (Arvo 1995), not by area: near the point, samples by area have a
#: density near 0 and values without bound.
_OMEGA_NEAR = 0.01


def _solid_angle(A, B, C):
    """(n,) solid angle of the spherical triangles of unit vectors A, B, C (Van Oosterom
    and Strackee 1983)."""
    num = np.abs(np.einsum("ij,ij->i", A, np.cross(B, C)))
    den = 1.0 + np.einsum("ij,ij->i", A, B) + np.einsum("ij,ij->i", B, C) + np.einsum("ij,ij->i", C, A)
    return 2.0 * np.arctan2(num, den)


def _normalized(v):
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-300)


def _corner_angle(P, Q, R):
    """(n,) the angle at vertex P of the spherical triangle P, Q, R."""
    c = np.einsum("ij,ij->i", _normalized(np.cross(P, Q)), _normalized(np.cross(P, R)))
    return np.arccos(np.clip(c, -1.0, 1.0))


def spherical_triangle_sample(A, B, C, u1, u2):
    """Directions (n,3) uniform in solid angle over the spherical triangles of unit
    vectors A, B, C (Arvo 1995, "Stratified sampling of spherical triangles"), and those
    triangles' solid angles (n,): the density of each direction is 1 / solid angle."""
    alpha = _corner_angle(A, B, C)
    beta = _corner_angle(B, C, A)
    gamma = _corner_angle(C, A, B)
    area = np.maximum(alpha + beta + gamma - np.pi, 0.0)
    a_hat = u1 * area
    s, t = np.sin(a_hat - alpha), np.cos(a_hat - alpha)
    u = t - np.cos(alpha)
    v = s + np.sin(alpha) * np.einsum("ij,ij->i", A, B)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = ((v * t - u * s) * np.cos(alpha) - v) / ((v * s + u * t) * np.sin(alpha))
    q = np.clip(np.nan_to_num(q, nan=1.0), -1.0, 1.0)
    C_perp = _normalized(C - np.einsum("ij,ij->i", C, A)[:, None] * A)
    C_hat = q[:, None] * A + np.sqrt(1.0 - q * q)[:, None] * C_perp
    z = 1.0 - u2 * (1.0 - np.einsum("ij,ij->i", C_hat, B))
    z = np.clip(z, -1.0, 1.0)
    P = z[:, None] * B + np.sqrt(1.0 - z * z)[:, None] * _normalized(C_hat - np.einsum("ij,ij->i", C_hat, B)[:, None] * B)
    return _normalized(P), area


class EmitterLight:
    """The scene's emissive triangles as one light: a triangle is chosen in proportion
    to its emitted power, then a uniform point on it.  ``side``: "front" (toward the
    normal, like the patches), "back" (only the back's emission) or "both" (default:
    "both" when the scene has ``two_sided_emission``, else "front")."""

    #: with ``mis`` the samples carry the power-heuristic weight against cosine-weighted
    #: gather rays (see ``direct.corner_gather``), which then supply the other half;
    #: ``mis_ratio``: cosine rays per light sample.
    mis = False
    mis_ratio = 1.0
    #: triangles seen under more than _OMEGA_NEAR sr are sampled by solid angle instead
    #: of by area (and, without ``mis``, the 4 pi cap): unbiased beside the emitter.
    #: Always so with ``mis`` (the power heuristic bounds every sample, and the cosine
    #: rays weigh their hits by :meth:`light_pdf`); without it, on for the solve's
    #: patch-level light (many points average it) and off for single points (the
    #: gather's hits), where the rare hit a hair from a panel would be a firefly.
    near_solid_angle = False

    def __init__(self, scene, side=None):
        self.side = side or ("both" if scene.two_sided_emission else "front")
        if self.side not in ("front", "back", "both"):
            raise ValueError(f"side must be front, back or both, got {side!r}")
        power = scene.emitted_power().sum(1)
        self.index = np.flatnonzero(power > 0)
        w = power[self.index]
        self.cdf = np.cumsum(w) / w.sum() if len(w) else np.zeros(0)
        self.pdf = w / w.sum() if len(w) else np.zeros(0)
        self.pdf_area = np.zeros(scene.n_triangles)          # area density per triangle
        self.pdf_area[self.index] = self.pdf / scene.area[self.index]
        self.scene = scene
        # Per emitter triangle: its centroid and the squared distance within which a point
        # can see it under more than _OMEGA_NEAR sr (Omega <= area / d^2 beyond its
        # circumradius R): only points that near compute the solid angle.
        # (One row per emitter triangle, in the order of ``index``: no scene-sized arrays.)
        tv = scene.tri_vertices[self.index]
        # Per emitter triangle (rows of ``index``), what each sample reads: small tables.
        self._tv = np.ascontiguousarray(tv)
        self._normal = scene.normal[self.index]
        self._emission = scene.emission[self.index]
        self._pdf_area = self.pdf_area[self.index]
        self._centre = tv.mean(axis=1)
        R = np.linalg.norm(tv - self._centre[:, None], axis=2).max(axis=1) if len(tv) else np.zeros(0)
        self._reach2 = (R + np.sqrt(scene.area[self.index] / _OMEGA_NEAR)) ** 2

    def emits(self):
        return len(self.index) > 0

    def sample(self, X, N, u):
        k = np.minimum(np.searchsorted(self.cdf, u[:, 2], side="right"), len(self.index) - 1)
        su = np.sqrt(u[:, 0])
        tri = self._tv[k]
        Y = (1 - su)[:, None] * tri[:, 0]
        Y += (su * (1 - u[:, 1]))[:, None] * tri[:, 1]
        Y += (su * u[:, 1])[:, None] * tri[:, 2]
        d = np.subtract(Y, X, out=Y)
        dist = np.maximum(np.sqrt(np.einsum("ij,ij->i", d, d)), 1e-12)
        d /= dist[:, None]
        cos_x = np.maximum(np.einsum("ij,ij->i", d, N), 0.0)
        cos_y = np.einsum("ij,ij->i", d, self._normal[k])         # < 0: the front is seen
        if self.side == "front":
            cos_y = np.maximum(-cos_y, 0.0)
        elif self.side == "back":
            cos_y = np.maximum(cos_y, 0.0)
        else:
            cos_y = np.abs(cos_y)
        # Solid-angle density of this sample: p_l = pdf_area * d^2 / cos_y.
        with np.errstate(divide="ignore", invalid="ignore"):
            p_l = self._pdf_area[k] * dist ** 2 / cos_y
            if self.mis:
                # Power heuristic (Veach): w = (n_l p_l)^2 / ((n_l p_l)^2 + (n_b p_b)^2),
                # p_b = cos_x / pi; it leaves almost all of a small light to the light
                # samples and a large emitter beside the point to the cosine rays.
                p_b = self.mis_ratio * cos_x / np.pi
                g = np.where(cos_y > 0, cos_x * p_l / (p_l * p_l + p_b * p_b), 0.0)
            else:
                # At most _G_MAX: a sample of a point a hair from the emitter has a
                # density near 0 and a value without bound (single vertices 14x too
                # bright).  That cap cut most of the light of a triangle right beside the
                # point (the ceiling over a panel hung 0.5 mm under it got 3 % of its
                # light); with near_solid_angle the triangles the point sees large are
                # sampled by solid angle instead, whose values are bounded: _near_samples.
                g = np.minimum(np.where(cos_y > 0, cos_x / p_l, 0.0), _G_MAX)
        if self.near_solid_angle or self.mis:
            self._near_samples(X, N, u, k, tri, d, dist, g)
        return d, dist, self._emission[k] * g[:, None]

    def light_pdf(self, X, t, dist, cos_y):
        """(n,) the solid-angle density with which :meth:`sample` (with ``mis``) picks the
        direction from ``X`` that meets emitter triangle ``t`` at ``dist`` (``cos_y`` its
        |cosine| there): by solid angle on the triangles ``X`` sees large, else by area.
        The cosine rays' half of the MIS pair weighs its hits with it."""
        p = self.pdf_area[t] * dist ** 2 / np.maximum(cos_y, 1e-300)
        near, omega = self._near(X, t)
        if len(near):
            p[near] = self.pdf_area[t[near]] * self.scene.area[t[near]] / omega
        return p

    def _near(self, X, t, k=None):
        """(indices, solid angles) of the pairs (X[i], t[i]) whose triangle the point sees
        under more than _OMEGA_NEAR sr (and less than a half space); ``k``: the
        triangles' rows of ``index``, when known (``t`` is then not read)."""
        if k is None:
            k = np.searchsorted(self.index, t)                # ``index`` is sorted
        off = X - self._centre[k]
        cand = np.flatnonzero(np.einsum("ij,ij->i", off, off) < self._reach2[k])
        if len(cand) == 0:
            return cand, np.zeros(0)
        tri = self._tv[k[cand]]
        A, B, C = (_normalized(tri[:, i] - X[cand]) for i in range(3))
        omega = _solid_angle(A, B, C)
        ok = (omega > _OMEGA_NEAR) & (omega < 2 * np.pi * (1 - 1e-9))
        return cand[ok], omega[ok]

    def _near_samples(self, X, N, u, k, tri, d, dist, g):
        """Replace in place the area samples of triangles seen under more than
        _OMEGA_NEAR sr by samples uniform in the triangle's solid angle: direction P,
        distance to the triangle's plane, value cos_x / p_l with p_l = (the triangle's
        choice probability) / Omega -- with ``mis`` the power heuristic's
        cos_x p_l / (p_l^2 + p_b^2) instead, with the density :meth:`light_pdf` gives the
        cosine rays' hits."""
        near, _ = self._near(X, None, k)
        if len(near) == 0:
            return
        A, B, C = (_normalized(tri[near, i] - X[near]) for i in range(3))
        n_t = self._normal[k[near]]
        # The side of the triangle the point is on, and whether that side glows.
        h = np.einsum("ij,ij->i", X[near] - tri[near, 0], n_t)
        seen = {"front": h > 0, "back": h < 0, "both": h != 0}[self.side]
        P, area = spherical_triangle_sample(A, B, C, u[near, 0], u[near, 1])
        cos_p = np.einsum("ij,ij->i", P, n_t)
        with np.errstate(divide="ignore", invalid="ignore"):
            reach = -h / cos_p                                     # along P to the plane
        ok = seen & (reach > 0) & np.isfinite(reach)
        cos_x = np.maximum(np.einsum("ij,ij->i", P, N[near]), 0.0)
        d[near] = P
        dist[near] = np.where(ok, reach, 1.0)
        p_l = self.pdf[k[near]] / np.maximum(area, 1e-300)
        if self.mis:
            p_b = self.mis_ratio * cos_x / np.pi
            with np.errstate(divide="ignore", invalid="ignore"):
                val = cos_x * p_l / (p_l * p_l + p_b * p_b)
        else:
            val = cos_x / p_l
        g[near] = np.where(ok & (area > 0), np.nan_to_num(val), 0.0)


class SkyLight(_OneColor):
    """Uniform background radiance seen along every unblocked direction (the World)."""

    def __init__(self, radiance):
        self.radiance = _nonneg(radiance, "sky")

    def emits(self):
        return bool(np.any(self.radiance > 0))

    def sample_g(self, X, N, u):
        # Cosine-weighted directions: each escaping sample carries pi * L / n.
        a, b = _basis(N)
        x, y = _disk(u)
        z = np.sqrt(np.maximum(0.0, 1 - x * x - y * y))
        d = x[:, None] * a + y[:, None] * b + z[:, None] * N
        return d, np.full(len(X), np.inf), np.ones(len(X)), np.pi * self.radiance
