"""A client of map_server: receives the latched map topics and keeps a tile cache filled through
the differential tile service. Used by `dels3d demo`, the tests and tools."""

from __future__ import annotations

import time

import numpy as np
from dels3d_msgs.msg import MapInfo
from dels3d_msgs.srv import GetTiles
from rclpy.executors import Executor
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2

from . import conversions as conv
from .qos import LATCHED


class MapClient(Node):
    def __init__(self, name: str = "map_client") -> None:
        super().__init__(name)
        self.cloud: PointCloud2 | None = None
        self.info: MapInfo | None = None
        self.tiles: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.road_bits: dict[str, bytes] = {}       # the tiles' packed road prior cells (empty: no road)
        self.create_subscription(PointCloud2, "/dels3d/map/points", lambda m: setattr(self, "cloud", m), LATCHED)
        self.create_subscription(MapInfo, "/dels3d/map/info", lambda m: setattr(self, "info", m), LATCHED)
        self._tiles_client = self.create_client(GetTiles, "/dels3d/map/get_tiles")

    @property
    def has_map(self) -> bool:
        return None not in (self.cloud, self.info)

    def wait_for_map(self, executor: Executor, timeout_s: float) -> bool:
        """Spin until the latched cloud and info have arrived."""
        deadline = time.monotonic() + timeout_s
        while not self.has_map and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        return self.has_map

    def fetch_tiles(self, executor: Executor, center_xy, radius: float, timeout_s: float = 10.0,
                    max_points: int = 0) -> GetTiles.Response:
        """One differential request; applies new tiles and drops to the cache. TimeoutError if no answer."""
        if not self._tiles_client.wait_for_service(timeout_sec=timeout_s):
            raise TimeoutError("map_server tile service /dels3d/map/get_tiles is not available")
        req = GetTiles.Request(radius=float(radius), cached_ids=sorted(self.tiles), max_points=int(max_points))
        req.center.x, req.center.y = float(center_xy[0]), float(center_xy[1])
        future = self._tiles_client.call_async(req)
        executor.spin_until_future_complete(future, timeout_sec=timeout_s)
        if not future.done():
            raise TimeoutError(f"no tile service answer within {timeout_s} s")
        res = future.result()
        if res.success:
            for tid in res.ids_to_remove:
                self.tiles.pop(tid, None)
                self.road_bits.pop(tid, None)
            for tile in res.new_tiles:
                self.tiles[tile.id] = conv.msg_to_cloud(tile.cloud)
                self.road_bits[tile.id] = bytes(tile.road_bits)
        return res
