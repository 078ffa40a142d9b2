"""Pose by alignment (DESIGN 6b): the camera image's segmentation registered to the map's projection, no training.

Residual (chamfer, after D2CO's ChamferResidual): the map is rendered at the current pose with depth; the
pixels on its class boundaries are lifted to 3-D map points, each with its class. Each point's residual is
the truncated distance transform of the segmentation's boundary of the same class, sampled where the point
projects. Boundaries of classes, not image edges: the segmenter's classes are what the map holds, so the
residual compares like with like whatever the lighting, and points of a class are pulled only by that class.

Solver: Levenberg-Marquardt on T = T_0 o Exp(xi) (xi: translation, rotation in the camera frame), analytic
Jacobians through the pinhole, Huber weights, coarse to fine over image sizes with the map rendered again at
the current pose after each solve (points fixed at the start pose bias the result), and a prior from the
start pose's covariance so that a look-alike place a street away does not win. Its covariance is the inverse
of the Hessian of that cost, the data part scaled by the residuals' spread. A solve that does not converge,
has too few points, or moves further than the prior allows gives back the start pose and its covariance.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..camera import PinholeCamera
from ..geometry import Pose
from ..labels import DEFAULT_TABLE, ClassTable
from ..render.renderer import splat_pixels

# render(pose, camera, lod_pixels) -> (labels uint8 (H, W), depth float32 (H, W), 0 = no point)
RenderFn = Callable[[Pose, PinholeCamera, float], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class AlignmentConfig:
    """The alignment's schedule and robust cost; sizes are (width, height), coarse to fine."""

    levels: tuple[tuple[int, int], ...] = ((76, 64), (152, 128), (304, 256))
    renders_per_level: tuple[int, ...] = (2, 2, 1)   # solves per level, each after a render at the current pose
    # the renders' level of detail per level: coarse renders may splat larger (cheaper); at the finest,
    # larger splats shift boundaries (4 px moved the pose 0.11 m forward, DESIGN 6b)
    lod_pixels: tuple[float, ...] = (8.0, 4.0, 2.0)
    iterations: int = 8              # LM iterations per solve at most
    points: int = 1500               # boundary points per solve at most (a fixed-seed subsample)
    truncation_px: float = 6.0       # distance transforms truncated here (pixels of each level): no pull beyond
    huber_px: float = 1.5
    lm_lambda: float = 1e-2          # pixloc's classic optimizer: lambda 1e-2, x10 / /10
    lm_tries: int = 4                # raises of lambda in one iteration before the pose counts as a minimum
    stop_m: float = 0.005            # a step smaller than this and stop_deg ends a solve
    stop_deg: float = 0.05
    settled_m: float = 0.03          # a solve that ran out of iterations moving less than this and settled_deg
    settled_deg: float = 0.1         # has settled
    min_points: int = 60             # fewer boundary points than this: not aligned
    min_inliers: float = 0.35        # share of points within the truncation at the end, else not aligned
    gate_sigma: float = 4.0          # a result further than this many prior sigmas (Mahalanobis) is refused
    residual_inflation: float = 10.0 # variance factor for neighbouring boundary points' correlated residuals
    # (u, v) how far down-right the segmenter's labels sit from the image, in pixels of the finest level
    label_offset_px: tuple[float, float] = (0.0, 0.0)
    search_m: float = 0.0            # along-track search +- this (m) before the solve; 0: none
    search_step_m: float = 1.0
    search_keep: int = 3             # best candidates of the search, solved at the first level; the lowest goes on


@dataclass
class AlignmentResult:
    pose: Pose
    covariance: np.ndarray           # 6 x 6, map axes (x, y, z, rotation about x, y, z), as ROS
    converged: bool
    reason: str                      # "aligned", or why the start pose came back
    points: int = 0                  # boundary points in the last solve
    inlier_share: float = 0.0
    iterations: int = 0
    renders: int = 0
    condition: float = 0.0           # of the data Hessian (translation in m, rotation in rad x 10 m)
    cost: float = float("inf")
    search_shift_m: float = 0.0
    hessian: np.ndarray | None = None   # of the data term at the result, in pixels^2
    sigma2: float = 1.0                 # the residuals' variance at the result (pixels^2 at the last level)
    timings_ms: dict[str, float] = field(default_factory=dict)


OCCLUSION_RATIO = 1.1   # a neighbour of another class this much nearer makes a boundary pixel an occluded one
_PAD = 2     # pixels of truncation around each field: a sample's 4 x 4 neighbourhood never leaves it
# the 4 x 4 neighbourhood (rows v0-1..v0+2, columns u0-1..u0+2) of a sample, as offsets in a padded row of width w
_NEIGHBOURS = np.arange(-1, 3)


def _bilerp(c: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of (N, 2, 2) corner values at fractions a (along u) and b (along v)."""
    return (1 - b) * ((1 - a) * c[:, 0, 0] + a * c[:, 0, 1]) + b * ((1 - a) * c[:, 1, 0] + a * c[:, 1, 1])


@dataclass
class BoundaryField:
    """Per-class truncated distance transforms of a segmentation's class boundaries at one image size;
    dt[k] (padded by _PAD) belongs to class ids[k]."""

    camera: PinholeCamera
    ids: np.ndarray                  # (C,) class ids with a boundary
    dt: np.ndarray                   # (C, H + 2 _PAD, W + 2 _PAD) float32 pixels, truncated
    lut: np.ndarray                  # (256,) class id -> k, -1 for none
    truncation: float

    @classmethod
    def from_labels(cls, labels: np.ndarray, camera: PinholeCamera, classes: np.ndarray,
                    truncation: float) -> BoundaryField:
        """labels at the camera's size; boundaries of `classes` only. Each transform is computed over its
        boundary's bounding box grown by the truncation (poles and signs are small)."""
        edges = class_boundaries(labels)
        ids = np.intersect1d(np.unique(labels[edges]), classes)
        h, w = labels.shape
        dt = np.full((len(ids), h + 2 * _PAD, w + 2 * _PAD), truncation, np.float32)
        grow = int(np.ceil(truncation)) + 1
        for k, c in enumerate(ids.tolist()):
            mask = edges & (labels == c)
            rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
            y0, y1 = max(rows[0] - grow, 0), min(rows[-1] + grow + 1, h)
            x0, x1 = max(cols[0] - grow, 0), min(cols[-1] + grow + 1, w)
            d = cv2.distanceTransform(np.where(mask[y0:y1, x0:x1], 0, 255).astype(np.uint8), cv2.DIST_L2,
                                      cv2.DIST_MASK_PRECISE)
            dt[k, y0 + _PAD:y1 + _PAD, x0 + _PAD:x1 + _PAD] = np.minimum(d, truncation)
        lut = np.full(256, -1, np.int64)
        lut[ids] = np.arange(len(ids))
        return cls(camera, ids.astype(np.int64), dt, lut, truncation)

    def sample(self, uv: np.ndarray, k: np.ndarray, gradient: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Bilinear distance (N,) and gradient (N, 2: d/du, d/dv, central differences interpolated the same
        way; None without `gradient`) of field k[i] at pixel uv[i] (inside the image)."""
        hp, wp = self.dt.shape[1:]
        u = np.clip(uv[:, 0], 0, wp - 2 * _PAD - 1.001) + _PAD
        v = np.clip(uv[:, 1], 0, hp - 2 * _PAD - 1.001) + _PAD
        u0, v0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
        a, b = u - u0, v - v0
        base = (k * hp + v0) * wp + u0
        if not gradient:
            corners = self.dt.reshape(-1)[base[:, None] + np.array([0, 1, wp, wp + 1])].reshape(-1, 2, 2)
            return _bilerp(corners, a, b), None
        offsets = (_NEIGHBOURS[:, None] * wp + _NEIGHBOURS[None, :]).ravel()
        patch = self.dt.reshape(-1)[base[:, None] + offsets].reshape(-1, 4, 4)
        d = _bilerp(patch[:, 1:3, 1:3], a, b)
        gu = _bilerp((patch[:, 1:3, 2:4] - patch[:, 1:3, 0:2]) / 2, a, b)
        gv = _bilerp((patch[:, 2:4, 1:3] - patch[:, 0:2, 1:3]) / 2, a, b)
        return d, np.stack([gu, gv], 1)


def class_boundaries(labels: np.ndarray) -> np.ndarray:
    """True at labelled pixels with a 4-neighbour of another label; next to an empty (0) pixel only when the
    empty one is above (the skyline: the map has no sky), since other empty pixels are the render's holes."""
    edge = np.zeros(labels.shape, bool)
    up, down = labels[:-1], labels[1:]
    diff = up != down
    edge[:-1] |= diff & (up > 0) & (down > 0)
    edge[1:] |= diff & (down > 0)
    left, right = labels[:, :-1], labels[:, 1:]
    diff = (left != right) & (left > 0) & (right > 0)
    edge[:, :-1] |= diff
    edge[:, 1:] |= diff
    return edge


def _skew(p: np.ndarray) -> np.ndarray:
    """(N, 3, 3) cross-product matrices [p]x."""
    z = np.zeros(len(p))
    return np.stack([np.stack([z, -p[:, 2], p[:, 1]], 1), np.stack([p[:, 2], z, -p[:, 0]], 1),
                     np.stack([-p[:, 1], p[:, 0], z], 1)], 1)


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues: the rotation matrix of rotation vector w."""
    theta = float(np.linalg.norm(w))
    k = _skew(w[None])[0]
    if theta < 1e-9:
        return np.eye(3) + k
    return np.eye(3) + np.sin(theta) / theta * k + (1 - np.cos(theta)) / theta ** 2 * k @ k


def log_so3(r: np.ndarray) -> np.ndarray:
    """The rotation vector of rotation matrix r (angles below pi)."""
    cos = np.clip((np.trace(r) - 1) / 2, -1.0, 1.0)
    theta = float(np.arccos(cos))
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2
    return v if theta < 1e-9 else v * theta / np.sin(theta)


def retract(m: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """The camera-to-map matrix m o Exp(xi), xi = (translation, rotation vector) in the camera frame."""
    step = np.eye(4)
    step[:3, :3], step[:3, 3] = exp_so3(xi[3:]), xi[:3]
    return m @ step


def deviation(m0: np.ndarray, m: np.ndarray) -> np.ndarray:
    """xi with m = m0 o Exp(xi)."""
    rel = np.linalg.inv(m0) @ m
    return np.r_[rel[:3, 3], log_so3(rel[:3, :3])]


def contour_sides(labels: np.ndarray, depth: np.ndarray, ratio: float = OCCLUSION_RATIO) -> tuple[np.ndarray, ...]:
    """Per pixel, whether it lies behind an occluding contour (a 4-neighbour of another class nearer than
    depth / ratio), and the outward direction (du, dv, summed over such neighbours) where it is the occluder: its
    neighbour of another class is further than depth x ratio, or empty above it (the skyline)."""
    behind = np.zeros(labels.shape, bool)
    du, dv = np.zeros(labels.shape), np.zeros(labels.shape)
    for axis, out in ((0, dv), (1, du)):
        lo = (slice(0, -1), slice(None)) if axis == 0 else (slice(None), slice(0, -1))
        hi = (slice(1, None), slice(None)) if axis == 0 else (slice(None), slice(1, None))
        a, b, da, db = labels[lo], labels[hi], depth[lo], depth[hi]
        diff = (a != b) & (a > 0) & (b > 0)
        behind[lo] |= diff & (db * ratio < da)
        behind[hi] |= diff & (da * ratio < db)
        out[lo] += diff & (da * ratio < db)                                   # a in front: outward is +
        out[hi] -= (diff & (db * ratio < da)) | ((a == 0) & (b > 0) & (axis == 0))   # b in front, or skyline
    return behind, du, dv


def boundary_points(labels: np.ndarray, depth: np.ndarray, camera: PinholeCamera, pose: np.ndarray,
                    classes: np.ndarray, limit: int, rng: np.random.Generator,
                    splat_px: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Map points (N, 3) and class ids (N,) of a render's class-boundary pixels of `classes` (at most limit);
    pose: the camera-to-map matrix it was rendered from. The far side of an occluding contour is left out: the
    background pixel there is a boundary only from this pose, so it would hold the pose where it is. With the
    render's splat sizes (render.splat_pixels), an occluder's boundary pixel is moved in by half its splat less
    half a pixel: splats reach that far past the surface they sample (2 px splats raised boundaries by ~1 px,
    0.2 deg of pitch at 304 x 256)."""
    behind, du, dv = contour_sides(labels, depth)
    mask = class_boundaries(labels) & (depth > 0) & np.isin(labels, classes) & ~behind
    v, u = np.nonzero(mask)
    if len(u) > limit:
        pick = np.sort(rng.choice(len(u), limit, replace=False))
        u, v = u[pick], v[pick]
    z = depth[v, u].astype(np.float64)
    uf, vf = u.astype(np.float64), v.astype(np.float64)
    if splat_px is not None:
        n = np.stack([du[v, u], dv[v, u]], 1)
        norm = np.linalg.norm(n, axis=1)
        inward = np.where(norm > 0, (splat_px[v, u] - 1) / 2 / np.maximum(norm, 1e-9), 0.0)
        uf, vf = uf - inward * n[:, 0], vf - inward * n[:, 1]
    cam = np.stack([(uf - camera.cx) / camera.fx * z, (vf - camera.cy) / camera.fy * z, z], 1)
    return cam @ pose[:3, :3].T + pose[:3, 3], labels[v, u].astype(np.int64)


def covariance_to_camera(pose: Pose, cov_map: np.ndarray) -> np.ndarray:
    """A ROS covariance (map axes) as the covariance of xi in T o Exp(xi): t' = t + R v, R' = Exp(R w) R."""
    r = np.kron(np.eye(2), pose.rotation.as_matrix())
    return r.T @ cov_map @ r


def covariance_to_map(pose: Pose, cov_cam: np.ndarray) -> np.ndarray:
    """The inverse of covariance_to_camera."""
    r = np.kron(np.eye(2), pose.rotation.as_matrix())
    return r @ cov_cam @ r.T


class ChamferProblem:
    """The residuals of fixed boundary points (map frame, with classes) against a boundary field."""

    def __init__(self, bf: BoundaryField, points: np.ndarray, classes: np.ndarray, config: AlignmentConfig,
                 finest_width: int) -> None:
        self.bf, self.x, self.k, self.config = bf, points, bf.lut[classes], config
        self.offset = np.asarray(config.label_offset_px) * bf.camera.width / finest_width

    def __len__(self) -> int:
        return len(self.x)

    def residuals(self, m: np.ndarray, jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """(N,) truncated boundary distances at camera-to-map m, and their (N, 6) Jacobian in xi (m o Exp(xi));
        a point off the image, behind the camera or of a class the segmentation lacks has the truncation and
        no gradient."""
        cam, bf = self.bf.camera, self.bf
        p = (self.x - m[:3, 3]) @ m[:3, :3]
        z = np.maximum(p[:, 2], 1e-3)
        # where the segmenter put the boundary of a point that projects to (u, v): label_offset_px further
        u = cam.fx * p[:, 0] / z + cam.cx + self.offset[0]
        v = cam.fy * p[:, 1] / z + cam.cy + self.offset[1]
        inside = (p[:, 2] > 0.3) & (u >= 0) & (u <= cam.width - 1) & (v >= 0) & (v <= cam.height - 1) & (self.k >= 0)
        r = np.full(len(p), bf.truncation)
        if not jacobian:
            if inside.any():
                r[inside] = bf.sample(np.stack([u[inside], v[inside]], 1), self.k[inside], gradient=False)[0]
            return r, None
        g = np.zeros((len(p), 2))
        if inside.any():
            r[inside], g[inside] = bf.sample(np.stack([u[inside], v[inside]], 1), self.k[inside])
        # d(u, v)/dp (pinhole), then dp/dxi = [-I, [p]x] for m o Exp(xi)
        gu, gv = g[:, 0] * cam.fx / z, g[:, 1] * cam.fy / z
        dp = np.stack([gu, gv, -(gu * p[:, 0] + gv * p[:, 1]) / z], 1)        # d r / d p
        j = np.concatenate([-dp, np.cross(dp, p)], axis=1)        # dp/dw = [p]x, so dr/dw = dp^T [p]x = dp x p
        j[~inside] = 0.0
        return r, j


@dataclass
class Solve:
    pose: np.ndarray
    converged: bool
    iterations: int
    cost: float                       # the robust data cost per point
    inlier_share: float
    hessian: np.ndarray               # of the data term, pixels^2 per unit xi
    sigma2: float                     # the inliers' residual variance, pixels^2


def levenberg_marquardt(problem: ChamferProblem, m: np.ndarray, m0: np.ndarray, prior_info: np.ndarray) -> Solve:
    """LM on sum rho(r) / residual_inflation + dev^T P dev, dev = log(m0^-1 m) (the prior's deviation, whose
    derivative in the step is taken as identity: the two frames differ by the small correction)."""
    cfg = problem.config
    inflation, huber, trunc = cfg.residual_inflation, cfg.huber_px, problem.bf.truncation - 1e-3

    def total(mk):
        r, _ = problem.residuals(mk, jacobian=False)
        d = deviation(m0, mk)
        return float(np.sum(_huber(r, huber)) / inflation + d @ prior_info @ d)
    m_first = m
    cost, lam, converged, it = total(m), cfg.lm_lambda, False, 0
    while it < cfg.iterations and not converged:
        it += 1
        r, j = problem.residuals(m)
        w = _huber_weight(r, huber) * (r < trunc)
        d = deviation(m0, m)
        h = (j * w[:, None]).T @ j / inflation + prior_info
        b = (j * (w * r)[:, None]).sum(0) / inflation + prior_info @ d
        converged = True                   # unless a step lowers the cost and is not yet negligible
        for _ in range(cfg.lm_tries):
            step = -np.linalg.solve(h + lam * np.diag(np.diag(h)), b)
            if np.linalg.norm(step[:3]) < cfg.stop_m and np.linalg.norm(step[3:]) < np.deg2rad(cfg.stop_deg):
                break                      # the step the stopping test allows: at a minimum
            candidate = retract(m, step)
            c = total(candidate)
            if c < cost:
                m, cost, lam, converged = candidate, c, max(lam / 10, 1e-6), False
                break
            lam *= 10
    r, j = problem.residuals(m)
    inl = r < trunc
    w = _huber_weight(r, huber) * inl
    # out of iterations but settled (the steps go back and forth on the interpolated field): converged too
    moved = deviation(m_first, m)
    converged |= bool(np.linalg.norm(moved[:3]) < cfg.settled_m
                      and np.linalg.norm(moved[3:]) < np.deg2rad(cfg.settled_deg))
    return Solve(m, converged, it, float(np.sum(_huber(r, huber)) / max(len(r), 1)), float(inl.mean()),
                 (j * w[:, None]).T @ j, float(np.sum(w * r ** 2) / max(inl.sum() - 6, 1)))


class Aligner:
    """Aligns a segmentation to the map from a start pose and its covariance (module docstring)."""

    def __init__(self, render: RenderFn, camera: PinholeCamera, config: AlignmentConfig = AlignmentConfig(),
                 table: ClassTable = DEFAULT_TABLE, splat: np.ndarray | None = None) -> None:
        """splat: the renderer's (256,) world splat sizes (render.map_splat_table), to undo the splats' reach."""
        if not len(config.renders_per_level) == len(config.lod_pixels) == len(config.levels):
            raise ValueError("alignment: renders_per_level and lod_pixels need one value per level")
        self.render, self.config, self.splat = render, config, splat
        self.cameras = [camera.scaled(w, h) for w, h in config.levels]
        self.classes = np.array([c.id for c in table.classes if c.in_map], np.int64)

    def fields(self, labels: np.ndarray) -> list[BoundaryField]:
        """The segmentation's boundary fields at every level (labels resized with centred nearest neighbours)."""
        out = []
        for cam in self.cameras:
            lab = labels if labels.shape == (cam.height, cam.width) else \
                cv2.resize(labels, (cam.width, cam.height), interpolation=cv2.INTER_NEAREST_EXACT)
            out.append(BoundaryField.from_labels(lab, cam, self.classes, self.config.truncation_px))
        return out

    def align(self, labels: np.ndarray, start: Pose, start_cov: np.ndarray) -> AlignmentResult:
        """labels: the camera image's segmentation (any size of the camera's aspect); start_cov: 6 x 6, map axes."""
        cfg = self.config
        clock = _Clock()
        with clock("fields"):
            fields = self.fields(labels)
        prior_cov = covariance_to_camera(start, start_cov)
        try:
            prior_info = np.linalg.inv(prior_cov)
        except np.linalg.LinAlgError:
            raise ValueError("alignment: the start covariance is singular") from None
        rng = np.random.default_rng(0)
        m0 = start.as_matrix()
        start_m, center, shift, first = m0, m0, 0.0, 0
        if cfg.search_m > 0:
            # candidates solved at the first level, each with the prior moved along with it (the search stands
            # in for the prior along the track); the lowest cost goes on from there
            found = [(self._solve_levels(fields[:1], m, m, prior_info, rng, clock), m, s)
                     for m, s in self._search(fields[0], m0, rng, clock)]
            done, center, shift = min(found, key=lambda c: c[0].cost)
            start_m, first = done.pose.as_matrix(), 1
        best = self._solve_levels(fields, start_m, center, prior_info, rng, clock, first)
        best.search_shift_m, best.renders, best.timings_ms = shift, clock.renders, clock.ms
        return self._accept(best, start, start_cov, prior_info)

    def _problem(self, level: int, bf: BoundaryField, m: np.ndarray, rng, clock) -> ChamferProblem:
        with clock("render"):
            labels, depth = self.render(Pose.from_matrix(m), bf.camera, self.config.lod_pixels[level])
            clock.renders += 1
        with clock("points"):
            lod = self.config.lod_pixels[level]
            splat_px = None if self.splat is None else splat_pixels(self.splat, labels, depth, bf.camera.fx, lod)
            x, k = boundary_points(labels, depth, bf.camera, m, bf.ids, self.config.points, rng, splat_px)
        return ChamferProblem(bf, x, k, self.config, self.cameras[-1].width)

    def _search(self, bf: BoundaryField, m0: np.ndarray, rng, clock) -> list[tuple[np.ndarray, float]]:
        """Shifts along the camera's heading (level with the ground), each scored by the chamfer cost of its own
        render's points; the best search_keep."""
        cfg = self.config
        forward = _level_heading(m0)
        scored = []
        for s in np.arange(-cfg.search_m, cfg.search_m + 1e-9, cfg.search_step_m):
            m = m0.copy()
            m[:3, 3] += s * forward
            problem = self._problem(0, bf, m, rng, clock)
            r, _ = problem.residuals(m, jacobian=False)
            cost = float(np.mean(_huber(r, cfg.huber_px))) if len(r) >= cfg.min_points else np.inf
            scored.append((cost, float(s), m))
        scored.sort(key=lambda c: c[0])
        return [(m, s) for _, s, m in scored[:cfg.search_keep]]

    def _solve_levels(self, fields: list[BoundaryField], m: np.ndarray, m0: np.ndarray, prior_info: np.ndarray,
                      rng, clock, first: int = 0) -> AlignmentResult:
        """The solves of levels first.. of fields, each after a render at the pose so far."""
        cfg = self.config
        solve, iterations, points = None, 0, 0
        for level in range(first, len(fields)):
            for _ in range(cfg.renders_per_level[level]):
                problem = self._problem(level, fields[level], m, rng, clock)
                points = len(problem)
                if points < cfg.min_points:
                    return AlignmentResult(Pose.from_matrix(m), np.zeros((6, 6)), False,
                                           "too few map boundary points", points=points, iterations=iterations)
                with clock("solve"):
                    solve = levenberg_marquardt(problem, m, m0, prior_info)
                m, iterations = solve.pose, iterations + solve.iterations
        scale = np.diag([1.0, 1.0, 1.0, 10.0, 10.0, 10.0])      # rotation in rad x 10 m: comparable to metres
        ev = np.linalg.eigvalsh(scale @ solve.hessian @ scale)
        return AlignmentResult(Pose.from_matrix(m), np.zeros((6, 6)), solve.converged, "aligned", points,
                               solve.inlier_share, iterations, 0, float(ev[-1] / max(ev[0], 1e-12)), solve.cost,
                               hessian=solve.hessian, sigma2=solve.sigma2)

    def _accept(self, res: AlignmentResult, start: Pose, start_cov: np.ndarray,
                prior_info: np.ndarray) -> AlignmentResult:
        """The result with its covariance, or the start pose and covariance with the reason it was refused."""
        cfg = self.config

        def refuse(why: str) -> AlignmentResult:
            return AlignmentResult(start, start_cov, False, why, res.points, res.inlier_share, res.iterations,
                                   res.renders, res.condition, res.cost, res.search_shift_m,
                                   timings_ms=res.timings_ms)
        if res.reason != "aligned":
            return refuse(res.reason)
        if not res.converged:
            return refuse("did not converge")
        if res.inlier_share < cfg.min_inliers:
            return refuse(f"inlier share {res.inlier_share:.2f} < {cfg.min_inliers}")
        m0 = start.as_matrix()
        d = deviation(m0, res.pose.as_matrix())
        along = _level_heading(m0) @ m0[:3, :3]            # the heading in the camera frame
        d[:3] -= along * np.clip(d[:3] @ along, -cfg.search_m, cfg.search_m)   # the search's range is allowed
        sigmas = float(np.sqrt(d @ prior_info @ d))
        if sigmas > cfg.gate_sigma:
            return refuse(f"moved {sigmas:.1f} prior sigmas (gate {cfg.gate_sigma})")
        cov_cam = np.linalg.inv(res.hessian / (max(res.sigma2, 1e-6) * cfg.residual_inflation) + prior_info)
        res.covariance = covariance_to_map(res.pose, 0.5 * (cov_cam + cov_cam.T))
        return res


def nearest_downsample_offset(full_width: int, width: int) -> float:
    """How far down-right (pixels at `width`) labels downsampled from full_width with OpenCV's INTER_NEAREST sit:
    it takes each block's top-left pixel, not its centre. A segmenter trained on such labels learned the shift
    (training/seg_frames.py makes its training labels that way), so the alignment samples its labels there."""
    return 0.5 - 0.5 * width / full_width if width < full_width else 0.0


class _Clock:
    """Milliseconds spent per named step, and the renders made."""

    def __init__(self) -> None:
        self.ms: dict[str, float] = {}
        self.renders = 0

    @contextmanager
    def __call__(self, name: str):
        t = time.perf_counter()
        try:
            yield
        finally:
            self.ms[name] = self.ms.get(name, 0.0) + (time.perf_counter() - t) * 1e3


def _level_heading(m: np.ndarray) -> np.ndarray:
    """The camera's optical axis level with the ground (map z up), unit."""
    f = np.r_[m[:2, 2], 0.0]
    return f / max(np.linalg.norm(f), 1e-9)


def _huber(r: np.ndarray, k: float) -> np.ndarray:
    """Huber's rho, as 2 x the usual so that it is r^2 near 0."""
    a = np.abs(r)
    return np.where(a <= k, r ** 2, 2 * k * a - k ** 2)


def _huber_weight(r: np.ndarray, k: float) -> np.ndarray:
    a = np.abs(r)
    return np.where(a <= k, 1.0, k / np.maximum(a, 1e-12))
