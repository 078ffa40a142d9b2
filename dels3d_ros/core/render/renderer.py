"""Label and depth maps rendered from the semantic map at a camera pose (paper Sec. 4.1).

Every map point is splatted as a camera-facing square whose world size is its class's splat size
(Eq. 2), z-buffered. `LabelRenderer` does it with OpenGL points on a headless EGL context (tiles
uploaded once, culled by tile); `render_reference` is the small numpy version the tests compare
it with, and the fallback where no EGL context can be created.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import moderngl
import numpy as np

from ..camera import PinholeCamera
from ..geometry import Pose
from ..map.lod import lod_cells
from ..map.semantic_map import SPLAT_RANGE, SemanticMap
from .gl import GLUnavailable, create_context, gl_projection

log = logging.getLogger(__name__)
NEAR, FAR = 0.3, 200.0     # metres; points outside are not drawn
LOD_SPLAT = SPLAT_RANGE[1]   # metres, the splat size lod_pixels refers to
# Random subsamples do not tile the way the splat growth assumes: drawing twice the points it accounts for
# closes the gaps (the same coverage as the fixed 1/4-step levels this replaced; README, level of detail).
LOD_OVERSAMPLE = 2.0


@dataclass
class RenderResult:
    labels: np.ndarray               # (H, W) uint8, 0 = no point
    depth: np.ndarray | None         # (H, W) float32 metres along the optical axis, 0 = no point
    pose: Pose                       # the pose rendered from
    moved_to_road: bool = False

    @property
    def coverage(self) -> float:
        return float((self.labels > 0).mean())


def splat_table(sizes: dict[int, float], default: float = SPLAT_RANGE[1]) -> np.ndarray:
    """(256,) float32 world splat size per class id; classes without a size get `default`."""
    table = np.full(256, default, np.float32)
    for cid, s in sizes.items():
        table[int(cid)] = s
    return table


def rescale_splats(sizes: dict[int, float], splat_range: tuple[float, float]) -> dict[int, float]:
    """Eq. 2 sizes (made in SPLAT_RANGE) mapped linearly onto another absolute range (metres)."""
    (a, b), (lo, hi) = SPLAT_RANGE, splat_range
    return {c: lo + (s - a) / (b - a) * (hi - lo) for c, s in sizes.items()}


def splat_table_in_range(sizes: dict[int, float], splat_range: tuple[float, float]) -> np.ndarray:
    """(256,) table of Eq. 2 class sizes mapped into splat_range; classes without a size get its top."""
    return splat_table(rescale_splats(sizes, splat_range), splat_range[1])


def map_splat_table(smap: SemanticMap, splat_range: tuple[float, float] | None = None) -> np.ndarray:
    """The map's Eq. 2 class sizes mapped into splat_range (default: the one its point spacing implies)."""
    return splat_table_in_range(smap.splat_sizes, splat_range or smap.default_splat_range)


def splat_pixels(splat: np.ndarray, labels: np.ndarray, depth: np.ndarray, fx: float,
                 lod_pixels: float | None) -> np.ndarray:
    """The side (pixels) of the splat that drew each pixel of a render, as the vertex shader sizes it: the class's
    world size at that depth, grown beyond the level-of-detail distance; 0 where nothing was drawn."""
    z = np.maximum(depth.astype(np.float64), 1e-3)
    grow = np.maximum(1.0, z / (LOD_SPLAT * fx / lod_pixels)) if lod_pixels else 1.0
    size = np.maximum(1.0, np.floor(splat[labels].astype(np.float64) * fx * grow / z + 0.5))
    return np.where(labels > 0, size, 0.0)


def box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(8, 3) corners of the axis-aligned box from lo to hi."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def visible_tiles(corners: dict[str, np.ndarray], cam: PinholeCamera, camera_to_map: Pose) -> list[str]:
    """Tiles whose box is not entirely outside one frustum plane (near, far, four sides)."""
    if not corners:
        return []
    ids = list(corners)
    m = camera_to_map.inverse().as_matrix()
    x, y, z = np.moveaxis(np.stack([corners[t] for t in ids]) @ m[:3, :3].T + m[:3, 3], -1, 0)   # (T, 8) each
    x_lo, x_hi = -(cam.cx + 0.5) / cam.fx, (cam.width - cam.cx - 0.5) / cam.fx
    y_lo, y_hi = -(cam.cy + 0.5) / cam.fy, (cam.height - cam.cy - 0.5) / cam.fy
    outside = ((z < NEAR).all(1) | (z > FAR).all(1) | (x < x_lo * z).all(1) | (x > x_hi * z).all(1)
               | (y < y_lo * z).all(1) | (y > y_hi * z).all(1))
    return [t for t, out in zip(ids, outside.tolist(), strict=True) if not out]


def render_reference(xyz: np.ndarray, labels: np.ndarray, splat: np.ndarray, cam: PinholeCamera,
                     camera_to_map: Pose, with_depth: bool = False) -> RenderResult:
    """The numpy reference: square splats of floor(s f / z + 0.5) pixels, nearest point wins."""
    uv, z = cam.project_world(xyz, camera_to_map)
    ok = (z > NEAR) & (z < FAR) & np.isfinite(uv).all(axis=1)
    uv, z, lab = uv[ok], z[ok], labels[ok]
    size = np.maximum(1, np.floor(splat[lab] * cam.fx / z + 0.5)).astype(np.int64)   # as gl_PointSize
    pix, dep, lbl = [], [], []
    for k in np.unique(size).tolist():
        sel = np.flatnonzero(size == k)
        # pixels whose centres lie within the k x k square centred on the projection
        du, dv = (a.ravel() for a in np.meshgrid(np.arange(k), np.arange(k)))
        u = np.ceil(uv[sel, 0] - k / 2).astype(np.int64)[:, None] + du
        v = np.ceil(uv[sel, 1] - k / 2).astype(np.int64)[:, None] + dv
        inside = (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        rows = np.nonzero(inside)[0]
        pix.append(v[inside] * cam.width + u[inside])
        dep.append(z[sel][rows])
        lbl.append(lab[sel][rows])
    out_l = np.zeros(cam.width * cam.height, np.uint8)
    out_d = np.zeros(cam.width * cam.height, np.float32)
    if pix:
        pix, dep, lbl = np.concatenate(pix), np.concatenate(dep), np.concatenate(lbl)
        order = np.lexsort((dep, pix))
        first = order[np.r_[True, pix[order][1:] != pix[order][:-1]]]
        out_l[pix[first]] = lbl[first]
        out_d[pix[first]] = dep[first]
    shape = (cam.height, cam.width)
    return RenderResult(out_l.reshape(shape), out_d.reshape(shape) if with_depth else None, camera_to_map)


_VERTEX = """
#version 330
uniform mat4 model_view;     // tile-local -> camera optical frame
uniform mat4 projection;
uniform float focal;
uniform float lod_distance;  // 0: no level of detail; else splats grow as z / lod_distance beyond it
uniform float splat[256];
in vec3 in_pos; in float in_label;
flat out uint v_label; flat out float v_depth;
void main() {
    vec4 p = model_view * vec4(in_pos, 1.0);
    uint label = uint(in_label + 0.5);
    v_label = label; v_depth = p.z;
    gl_Position = projection * p;
    float z = max(p.z, 1e-3);
    // beyond lod_distance only (lod_distance / z)^2 of the points are drawn, so each covers z / lod_distance more
    float grow = lod_distance > 0.0 ? max(1.0, z / lod_distance) : 1.0;
    gl_PointSize = max(1.0, floor(splat[label] * focal * grow / z + 0.5));
}
"""

_FRAGMENT = """
#version 330
flat in uint v_label; flat in float v_depth;
layout(location = 0) out uint f_label;
layout(location = 1) out float f_depth;
void main() { f_label = v_label; f_depth = v_depth; }
"""


@dataclass(eq=False)
class PreparedTile:
    """A tile in level-of-detail order with tile-local vertices: the CPU half of an upload."""

    origin: np.ndarray          # tile-local coordinates are relative to this (float32 precision far from 0)
    corners: np.ndarray         # (8, 3) bounding box corners in map coordinates
    vertices: np.ndarray | None  # (N, 4) float32: tile-local x, y, z and the label; None once uploaded
    cell_first: np.ndarray      # (C,) first vertex of each LOD cell
    cell_count: np.ndarray      # (C,) points of each cell
    cell_center: np.ndarray     # (C, 3) map coordinates
    cell_radius: np.ndarray     # (C,) bounding sphere radius

    @property
    def count(self) -> int:
        return int(self.cell_count.sum())


def prepare_tile(xyz: np.ndarray, labels: np.ndarray) -> PreparedTile:
    """Level-of-detail cells and tile-local vertices (numpy only, so it can run off the GL thread)."""
    order, cell_first, cell_count = lod_cells(xyz)
    if order is not None:
        xyz, labels = xyz[order], labels[order]
    lo_c = np.minimum.reduceat(xyz, cell_first, axis=0).astype(np.float64)
    hi_c = np.maximum.reduceat(xyz, cell_first, axis=0).astype(np.float64)
    origin = np.floor(lo_c.min(axis=0))
    vertices = np.empty((len(labels), 4), np.float32)
    # float32 x - o is the correctly rounded exact difference (o is a float32 integer), as in float64
    np.subtract(xyz, origin.astype(np.float32), out=vertices[:, :3])
    vertices[:, 3] = labels
    corners = box_corners(lo_c.min(axis=0), hi_c.max(axis=0))
    return PreparedTile(origin, corners, vertices, cell_first, cell_count,
                        (lo_c + hi_c) / 2, np.linalg.norm(hi_c - lo_c, axis=1) / 2)


@dataclass(eq=False)
class _GLTile:
    cpu: PreparedTile
    vao: moderngl.VertexArray
    buffer: moderngl.Buffer


class LabelRenderer:
    """GL splat renderer over a set of tiles; add and drop tiles as the vehicle moves."""

    def __init__(self, splat: np.ndarray, ctx: moderngl.Context | None = None) -> None:
        self.ctx = ctx or create_context()
        self.prog = self.ctx.program(vertex_shader=_VERTEX, fragment_shader=_FRAGMENT)
        self.set_splat(splat)
        self.tiles: dict[str, _GLTile] = {}
        self._targets: dict[tuple[int, int], tuple] = {}

    @classmethod
    def for_map(cls, smap: SemanticMap, ctx: moderngl.Context | None = None) -> LabelRenderer:
        r = cls(map_splat_table(smap), ctx)
        for tid, tile in smap.tiles.items():
            r.add_tile(tid, tile.xyz, tile.labels)
        return r

    prepare_tile = staticmethod(prepare_tile)

    def add_tile(self, tile_id: str, xyz: np.ndarray, labels: np.ndarray) -> None:
        self.upload_tile(tile_id, prepare_tile(xyz, labels) if len(labels) else None)

    def _make_current(self) -> None:
        # Another renderer made in this process made its own context current; GL calls under the wrong
        # context draw nothing (measured: 0.5 % of pixels agreed) until this one is made current again.
        self.ctx.__enter__()

    def upload_tile(self, tile_id: str, tile: PreparedTile | None) -> None:
        """Put a prepared tile on the GPU (on the GL thread); None (an empty tile) just drops tile_id."""
        self._make_current()
        self.drop_tile(tile_id)
        if tile is None:
            return
        buf = self.ctx.buffer(tile.vertices)
        vao = self.ctx.vertex_array(self.prog, [(buf, "3f 1f", "in_pos", "in_label")])
        tile.vertices = None           # the buffer holds them: a second copy would double the tiles' memory
        self.tiles[tile_id] = _GLTile(tile, vao, buf)

    def drop_tile(self, tile_id: str) -> None:
        tile = self.tiles.pop(tile_id, None)
        if tile is not None:
            self._make_current()
            tile.vao.release()
            tile.buffer.release()

    def _target(self, w: int, h: int):
        if (w, h) not in self._targets:
            labels = self.ctx.texture((w, h), 1, dtype="u1")
            depth = self.ctx.texture((w, h), 1, dtype="f4")
            zbuf = self.ctx.depth_renderbuffer((w, h))
            self._targets[(w, h)] = (self.ctx.framebuffer([labels, depth], zbuf), labels, depth)
        return self._targets[(w, h)]

    def visible_tiles(self, cam: PinholeCamera, camera_to_map: Pose) -> list[str]:
        return visible_tiles({tid: t.cpu.corners for tid, t in self.tiles.items()}, cam, camera_to_map)

    def set_splat(self, splat: np.ndarray) -> None:
        """Per-class world splat sizes, (256,) metres."""
        self._make_current()
        self.prog["splat"].write(np.asarray(splat, np.float32).tobytes())

    def render(self, camera_to_map: Pose, cam: PinholeCamera, with_depth: bool = False,
               lod_pixels: float | None = None) -> RenderResult:
        """Render the visible tiles. With lod_pixels, beyond the distance d0 where a LOD_SPLAT splat shrinks to
        lod_pixels pixels, a 4 m cell at distance d draws only LOD_OVERSAMPLE (d0 / d)^2 of its points with
        splats grown by d / d0, so the cost follows the image resolution, not the map density."""
        lod_distance = LOD_SPLAT * cam.fx / lod_pixels if lod_pixels else None
        self._make_current()
        fbo, labels_tex, depth_tex = self._target(cam.width, cam.height)
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        self.ctx.enable(moderngl.DEPTH_TEST | moderngl.PROGRAM_POINT_SIZE)
        self.prog["projection"].write(gl_projection(cam, NEAR, FAR).astype(np.float32).T.tobytes())
        self.prog["focal"].value = float(cam.fx)
        self.prog["lod_distance"].value = float(lod_distance or 0.0)
        view = camera_to_map.inverse().as_matrix()
        for tid in self.visible_tiles(cam, camera_to_map):
            tile = self.tiles[tid]
            model = np.eye(4)
            model[:3, 3] = tile.cpu.origin
            self.prog["model_view"].write((view @ model).astype(np.float32).T.tobytes())
            if lod_distance is None:
                tile.vao.render(moderngl.POINTS, vertices=tile.cpu.count)
            else:
                self._render_cells(tile, view, cam, float(lod_distance))
        shape = (cam.height, cam.width)
        labels = np.frombuffer(fbo.read(components=1, attachment=0, dtype="u1"), np.uint8).reshape(shape)
        depth = None
        if with_depth:
            depth = np.frombuffer(fbo.read(components=1, attachment=1, dtype="f4"), np.float32).reshape(shape)
            depth = np.where(labels > 0, depth, 0.0).astype(np.float32)
        return RenderResult(labels.copy(), depth, camera_to_map)

    def _render_cells(self, gl_tile: _GLTile, view: np.ndarray, cam: PinholeCamera, lod_distance: float) -> None:
        """One indirect draw of every cell of a tile, each its distance's prefix; cells out of view draw nothing."""
        tile = gl_tile.cpu
        c = tile.cell_center @ view[:3, :3].T + view[:3, 3]
        r = tile.cell_radius
        dist = np.maximum(np.linalg.norm(c, axis=1) - r, 1e-3)
        wanted = np.minimum(1.0, LOD_OVERSAMPLE * (lod_distance / dist) ** 2)
        count = np.minimum(tile.cell_count, np.ceil(tile.cell_count * wanted)).astype(np.int64)
        z = c[:, 2]
        x_lo, x_hi = -(cam.cx + 0.5) / cam.fx, (cam.width - cam.cx - 0.5) / cam.fx
        y_lo, y_hi = -(cam.cy + 0.5) / cam.fy, (cam.height - cam.cy - 0.5) / cam.fy
        margin_x, margin_y = r * np.sqrt(1 + x_hi**2 + x_lo**2), r * np.sqrt(1 + y_hi**2 + y_lo**2)
        out = ((z + r < NEAR) | (z - r > FAR) | (c[:, 0] + margin_x < x_lo * z) | (c[:, 0] - margin_x > x_hi * z)
               | (c[:, 1] + margin_y < y_lo * z) | (c[:, 1] - margin_y > y_hi * z))
        count[out] = 0
        # moderngl's indirect commands are 5 integers: count, instances, first, base vertex, base instance
        commands = np.zeros((len(count), 5), np.uint32)
        commands[:, 0], commands[:, 1], commands[:, 2] = count, 1, tile.cell_first
        buf = self.ctx.buffer(commands.tobytes())
        gl_tile.vao.render_indirect(buf, moderngl.POINTS, count=len(commands))
        buf.release()

    def release(self) -> None:
        self._make_current()
        for tid in list(self.tiles):
            self.drop_tile(tid)
        for fbo, a, b in self._targets.values():
            fbo.release()
            a.release()
            b.release()
        self.ctx.release()


class ReferenceRenderer:
    """The LabelRenderer interface over render_reference, for machines without EGL (slow)."""

    def __init__(self, splat: np.ndarray) -> None:
        self.splat = np.asarray(splat, np.float32)
        self.tiles: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    @staticmethod
    def prepare_tile(xyz: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return xyz, labels, box_corners(xyz.min(axis=0), xyz.max(axis=0))

    def add_tile(self, tile_id: str, xyz: np.ndarray, labels: np.ndarray) -> None:
        self.upload_tile(tile_id, self.prepare_tile(xyz, labels) if len(labels) else None)

    def upload_tile(self, tile_id: str, tile: tuple[np.ndarray, np.ndarray, np.ndarray] | None) -> None:
        self.tiles.pop(tile_id, None)
        if tile is not None:
            self.tiles[tile_id] = tile

    def drop_tile(self, tile_id: str) -> None:
        self.tiles.pop(tile_id, None)

    def set_splat(self, splat: np.ndarray) -> None:
        self.splat = np.asarray(splat, np.float32)

    def render(self, camera_to_map: Pose, cam: PinholeCamera, with_depth: bool = False,
               lod_pixels: float | None = None) -> RenderResult:
        ids = visible_tiles({tid: t[2] for tid, t in self.tiles.items()}, cam, camera_to_map)
        if not ids:
            return render_reference(np.zeros((0, 3), np.float32), np.zeros(0, np.uint8), self.splat, cam,
                                    camera_to_map, with_depth)
        xyz = np.concatenate([self.tiles[t][0] for t in ids])
        labels = np.concatenate([self.tiles[t][1] for t in ids])
        return render_reference(xyz, labels, self.splat, cam, camera_to_map, with_depth)

    def release(self) -> None:
        self.tiles.clear()


def open_renderer(splat: np.ndarray) -> LabelRenderer | ReferenceRenderer:
    """The GL renderer, or (with a warning) the numpy reference where no EGL context can be created."""
    try:
        return LabelRenderer(splat)
    except GLUnavailable as e:
        log.warning("%s; falling back to the numpy reference renderer (slow)", e)
        return ReferenceRenderer(splat)


def renderer_for_map(smap: SemanticMap):
    """A renderer holding the whole map, or for a map read on demand (map_store.load_map's), one holding the tiles
    around each pose it renders at (map_store.TileWindow)."""
    r = open_renderer(map_splat_table(smap))
    if smap.entries:
        from ..map.map_store import TILE_RADIUS, TileWindow

        return TileWindow(smap, r, TILE_RADIUS)
    for tid, tile in smap.tiles.items():
        r.add_tile(tid, tile.xyz, tile.labels)
    return r
