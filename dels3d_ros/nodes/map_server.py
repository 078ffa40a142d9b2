"""map_server: opens a semantic map folder (its index; tiles read on demand into a bounded cache), serves tiles,
each with its road prior cells, differentially, latches the map info and, once built between answers tile by
tile, a viewer cloud."""

from __future__ import annotations

import sys
import time

from dels3d_msgs.msg import MapInfo
from dels3d_msgs.srv import GetTiles
from sensor_msgs.msg import PointCloud2

from ..core.map.map_store import CACHE_POINTS, ViewerCloud, drop_tile, open_map
from ..core.map.semantic_map import MapFormatError, differential_tiles, nearest_tiles_first
from . import conversions as conv
from .diagnostics import Diagnostics
from .managed import ManagedNode
from .qos import LATCHED
from .runner import Param, StartupError, declare_params, run_node

PARAMS = (
    Param("map_path", "", "Map folder (map.yaml + tiles/) to serve"),
    Param("viewer_voxel_size", 0.5, "Voxel edge (m) of the downsampled cloud on /dels3d/map/points; 0 keeps all",
          (0.0, 100.0)),
    Param("viewer_max_points", 1_000_000, "Upper bound on points published on /dels3d/map/points", (0, 10**9)),
    Param("tile_cache_points", CACHE_POINTS, "Points of the most recently served tiles kept in memory (the rest is "
          "read from disk when asked for)", (0, 10**10)),
)


class MapServer(ManagedNode):
    def __init__(self) -> None:
        super().__init__("map_server")
        p = declare_params(self, PARAMS)
        self.map_path, self.voxel = p["map_path"], p["viewer_voxel_size"]
        self.max_points, self.cache_points = p["viewer_max_points"], p["tile_cache_points"]

    def configure(self) -> None:
        map_path, voxel, max_points = self.map_path, self.voxel, self.max_points
        t0 = time.perf_counter()
        try:
            self.map = open_map(map_path, int(self.cache_points))
        except MapFormatError as e:
            raise StartupError(f"map_server: parameter map_path={map_path!r}: {e}") from None
        if not self.map.has_road:
            self.get_logger().warning(f"{map_path}: the map has no road prior (no road-class points): serving it "
                                      "with the road prior off")
        self.diag = Diagnostics(self)
        stats = self.diag.group("map")
        self.service_stats = self.diag.group("tile_service")

        self._pubs = {"points": self.create_publisher(PointCloud2, "/dels3d/map/points", LATCHED),
                      "info": self.create_publisher(MapInfo, "/dels3d/map/info", LATCHED)}
        self._latched = {"info": self._info_msg(0)}
        self.create_service(GetTiles, "/dels3d/map/get_tiles", self.on_get_tiles)
        # The viewer cloud reads every tile once: built between answers, a tile a step, so serving starts at
        # once whatever the map's size (a city's 2000 tiles take half a minute)
        self._viewer = ViewerCloud(self.map, voxel, max_points)
        self._viewer_timer = None
        stats.values.update(points=self.map.num_points, tiles=len(self.map.tiles),
                            load_s=round(time.perf_counter() - t0, 3))
        self.get_logger().info(f"serving {map_path}: {self.map.num_points} points in {len(self.map.tiles)} tiles "
                               "(the viewer cloud follows)")

    def activate(self) -> None:
        for key, msg in self._latched.items():
            self._pubs[key].publish(msg)
        if self._viewer is not None and self._viewer_timer is None:
            self._viewer_t0 = time.perf_counter()
            self._viewer_timer = self.create_timer(0.001, self._build_viewer)

    def _info_msg(self, published: int) -> MapInfo:
        hdr = conv.header(self.get_clock().now().to_msg(), self.map.frame_id)
        return conv.map_info_to_msg(self.map, str(self.map_path), published, hdr)

    def _build_viewer(self) -> None:
        """Timer: viewer cloud steps for about 20 ms; once done, the cloud and the map info (less any tile
        refused on the way) latched."""
        deadline = time.perf_counter() + 0.02
        while time.perf_counter() < deadline:
            if self._viewer.step():
                break
        else:
            return
        self._viewer_timer.cancel()
        self.destroy_timer(self._viewer_timer)
        builder, self._viewer = self._viewer, None
        stats = self.diag.group("map")
        for tid in builder.refused:
            stats.error(self.map.tiles.refused[tid])
            drop_tile(self.map, tid)
        if not self.map.entries:
            self.get_logger().error(f"{self.map_path}: no tile of the map could be read")
        xyz, labels = builder.result()
        hdr = conv.header(self.get_clock().now().to_msg(), self.map.frame_id)
        self._latched = {"points": conv.cloud_to_msg(xyz, labels, hdr), "info": self._info_msg(len(labels))}
        for key, msg in self._latched.items():
            self._pubs[key].publish(msg)
        took = time.perf_counter() - self._viewer_t0
        stats.values.update(tiles=len(self.map.tiles), published_points=len(labels),
                            tiles_refused=len(builder.refused), viewer_s=round(took, 3))
        self.get_logger().info(f"viewer cloud: {len(labels)} points on /dels3d/map/points from {builder.tiles_read} "
                               f"tiles in {took:.1f} s")

    def on_get_tiles(self, request: GetTiles.Request, response: GetTiles.Response) -> GetTiles.Response:
        t0 = time.perf_counter()
        self.service_stats.count("requests")
        try:
            new, drop = differential_tiles(self.map, (request.center.x, request.center.y), request.radius,
                                           request.cached_ids)
        except ValueError as e:
            self.service_stats.error(str(e))
            self.get_logger().warning(f"rejected tile request: {e}", throttle_duration_sec=5.0)
            response.success, response.message = False, str(e)
            return response
        send = nearest_tiles_first(self.map, new, (request.center.x, request.center.y), request.max_points)
        response.new_tiles = []
        for tid in send:
            try:
                response.new_tiles.append(self._tile_msg(tid))
            except MapFormatError as e:       # became unreadable since start-up: refused, the rest sent
                self.service_stats.error(str(e))
                drop_tile(self.map, tid)
        response.ids_to_remove = drop
        response.tiles_left = len(new) - len(send)
        response.success = True
        self.service_stats.count("tiles_sent", len(send))
        self.service_stats.processed((time.perf_counter() - t0) * 1e3)
        return response

    def _tile_msg(self, tid: str):
        hdr = conv.header(self.get_clock().now().to_msg(), self.map.frame_id)
        road = self.map.road_block(tid) if self.map.has_road else None
        return conv.tile_to_msg(self.map.tiles[tid], self.map.tile_size, hdr, road)     # the cache holds the tile


NODE = MapServer   # for `dels3d stack --single-process`


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(MapServer, args))


if __name__ == "__main__":
    main()
