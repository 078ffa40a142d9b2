"""map_server's tiles around the vehicle, for one renderer: asked for as it moves (nearest first, in answers
of at most answer_points, never waited for), decoded and prepared on a worker thread and handed to the GL
thread, which applies them between renders; with the map's road prior, each tile's road cells beside it."""

from __future__ import annotations

import queue
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from dels3d_msgs.msg import MapInfo
from dels3d_msgs.srv import GetTiles

from ..core.camera import PinholeCamera
from ..core.geometry import Pose
from ..core.map.road_prior import RoadBlocks
from ..core.map.semantic_map import road_block_cells, tile_index
from ..core.render.renderer import box_corners, visible_tiles
from . import conversions as conv
from .diagnostics import DiagnosticGroup

REQUEST_TIMEOUT_S = 5.0


class TileFeed:
    """request(t) as the pose moves; run_for_gl() on the GL thread before each render (and from wake, which the
    node's GL thread runs when the worker has tiles ready); missing(pose, camera) for a render's
    LabelMap.tiles_missing; road: the road prior cells of the tiles held (None: no road prior)."""

    def __init__(self, node, gl, wake: Callable[[], None], stats: DiagnosticGroup, reject: Callable[[str], None],
                 radius: float, refetch: float, answer_points: int) -> None:
        self.node, self.gl, self.stats, self._reject = node, gl, stats, reject
        self.radius, self.refetch, self.answer_points = radius, refetch, answer_points
        self.client = node.create_client(GetTiles, "/dels3d/map/get_tiles")
        self.road: RoadBlocks | None = None
        self.ready = False
        self._pending = None        # (future, sent_at)
        self._last_center: np.ndarray | None = None
        self._map_tiles: tuple[list[str], np.ndarray, dict[str, np.ndarray]] | None = None   # ids, xy boxes, corners
        self._uploads_pending = 0
        self._first_answer_complete = False     # every tile answer for the first center has arrived
        # Slow work (tile preparation: decoding, sorting, unpacking road cells) runs on a worker thread and hands
        # its results to the GL thread through a queue drained between renders, so no frame waits for it.
        self._tile_ids: set[str] = set()              # uploaded or being prepared
        self._for_gl: queue.SimpleQueue = queue.SimpleQueue()     # callables for the GL thread
        self._gl_wake = node.create_guard_condition(wake)    # the worker wakes the GL thread
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="renderer_worker")

    def on_map_info(self, msg: MapInfo) -> None:
        """The map's tiles (for missing()) and road prior; a (re)started map server: ask again."""
        tiles = [t for t in msg.tiles if t.num_points > 0]
        boxes = np.array([[t.min.x, t.min.y, t.max.x, t.max.y] for t in tiles], np.float64).reshape(-1, 4)
        corners = {t.id: box_corners([t.min.x, t.min.y, t.min.z], [t.max.x, t.max.y, t.max.z]) for t in tiles}
        self._map_tiles = ([t.id for t in tiles], boxes, corners)
        try:     # kept over a map server's restart: the tiles held keep their road cells
            cells = road_block_cells(msg.tile_size, msg.road_resolution) if msg.road_resolution > 0 else 0
        except ValueError as e:
            cells = 0
            self._reject(f"map info: road prior off: {e}")
        if not cells:
            self.road = None
        elif self.road is None or (self.road.block_cells, self.road.resolution) != (cells, msg.road_resolution):
            self.road = RoadBlocks(cells, msg.road_resolution)
        self._last_center = None

    def missing(self, pose: Pose, camera: PinholeCamera) -> bool:
        """True when a map tile in view that this renderer should hold by now is not uploaded (or no map info
        came yet): one within radius - 2 refetch, which a request at least one refetch_distance
        of driving ago covered (the request in flight may not have been answered)."""
        if self._map_tiles is None:
            return True
        ids, boxes, corners = self._map_tiles
        gap = np.maximum(np.maximum(boxes[:, :2] - pose.t[:2], pose.t[:2] - boxes[:, 2:]), 0.0)
        near = [t for t, d in zip(ids, np.hypot(gap[:, 0], gap[:, 1]), strict=True)
                if d <= self.radius - 2 * self.refetch and t not in self.gl.tiles]
        return bool(near) and bool(visible_tiles({t: corners[t] for t in near}, camera, pose))

    def request(self, t: np.ndarray) -> None:
        """Ask for the tiles around t when far enough from the last ask; never waits."""
        if self._pending is not None:
            if time.monotonic() - self._pending[1] < REQUEST_TIMEOUT_S:
                return
            self.stats.error("tile request timed out (map_server gone?)")
            self._pending = None
        near = self._last_center is not None and np.linalg.norm(t[:2] - self._last_center) < self.refetch
        if not near:
            self._ask_for_tiles(t[:2].copy())

    def _ask_for_tiles(self, center: np.ndarray) -> None:
        if not self.client.service_is_ready():
            return
        req = GetTiles.Request(radius=self.radius, cached_ids=sorted(self._tile_ids), max_points=self.answer_points)
        req.center.x, req.center.y = float(center[0]), float(center[1])
        future = self.client.call_async(req)
        future.add_done_callback(lambda f: self._on_tiles(f, center))
        self._pending = (future, time.monotonic())

    def _on_tiles(self, future, center: np.ndarray) -> None:
        self._pending = None
        res = future.result()
        if res is None or not res.success:
            return self._reject(f"tile request failed: {res.message if res else 'no answer'}")
        for tid in res.ids_to_remove:
            self._tile_ids.discard(tid)
            self.gl.drop_tile(tid)
            if self.road is not None:
                self.road.drop(tile_index(tid))
        self._tile_ids.update(t.id for t in res.new_tiles)
        self._uploads_pending += len(res.new_tiles)
        self._in_worker(self._prepare_tiles, list(res.new_tiles))
        self._last_center = center
        self.stats.count("dropped_tiles", len(res.ids_to_remove))
        if res.tiles_left:
            self._ask_for_tiles(center)
        else:
            self._first_answer_complete = True

    def _prepare_tiles(self, tiles: list) -> None:
        """Worker: each tile queued for upload as soon as it is ready, in the answer's (nearest first) order."""
        road = self.road
        for tile in tiles:
            try:
                xyz, labels = conv.msg_to_cloud(tile.cloud)
                block = None if road is None else conv.msg_to_road_block(tile, road.block_cells)
                tile_index(tile.id)          # a malformed id refused here, not later on the GL thread
            except ValueError as e:
                self._post_to_gl(lambda tid=tile.id, e=e: self._drop_bad_tile(tid, e))
                continue
            prepared = self.gl.prepare_tile(xyz, labels) if len(labels) else None
            self._post_to_gl(lambda tid=tile.id, tile=prepared, block=block: self._upload(tid, tile, block))

    def _upload(self, tid: str, tile, road_block) -> None:
        self._uploads_pending -= 1
        if tid in self._tile_ids:      # not dropped while it was being prepared
            if road_block is not None and self.road is not None:
                self.road.add(tile_index(tid), road_block)
            self.gl.upload_tile(tid, tile)        # about 2 ms
            self.stats.count("received")
            self.stats.values["held"] = len(self.gl.tiles)

    def _drop_bad_tile(self, tid: str, error: ValueError) -> None:
        self._uploads_pending -= 1
        self._tile_ids.discard(tid)
        self._reject(f"tile {tid} dropped: {error}")

    def _in_worker(self, fn, *args) -> None:
        def done(job):
            if not job.cancelled() and job.exception() is not None:   # a bug, not bad input: say so loudly
                self.node.get_logger().error(f"{fn.__name__} failed: {job.exception()!r}")
        self._worker.submit(fn, *args).add_done_callback(done)

    def _post_to_gl(self, fn) -> None:
        """Worker: hand fn to the GL thread, which runs it as soon as it is free."""
        self._for_gl.put(fn)
        self._gl_wake.trigger()

    def run_for_gl(self) -> bool:
        """GL thread: apply what the worker has finished; True once, when the first tiles are all in."""
        while True:
            try:
                self._for_gl.get_nowait()()
            except queue.Empty:
                break
        if (self.ready or self._map_tiles is None or not self._first_answer_complete or self._pending is not None
                or self._uploads_pending):
            return False
        self.ready = True
        self.stats.values["ready"] = True
        return True

    def release(self) -> None:
        self._worker.shutdown(wait=False, cancel_futures=True)
