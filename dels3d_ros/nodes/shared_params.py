"""Parameters more than one node declares, each written once so that the nodes' defaults cannot drift apart
(their values come from the core where the core has one)."""

from ..core.localization.outage import OutagePolicy
from ..core.map.map_store import TILE_RADIUS
from .runner import Param

THREADS = Param("threads", 1, "torch threads for the node's networks", (1, 64))
DEVICE = Param("device", "auto", "where the networks run: auto (CUDA when torch sees it, else the CPU), cpu, cuda, "
                                 "cuda:N; a device that is not there stops the node at configure")
# the renderer's and pose_cnn's later passes must see the same map around the pose
TILES_AROUND = Param("tile_radius", TILE_RADIUS, "tiles within this distance (m) of the pose are kept loaded, read "
                                                 "as the vehicle moves", (10.0, 10000.0))
# the renderer and pose_gru must agree on when an outage begins
GNSS_TIMEOUT = Param("gnss_timeout_s", OutagePolicy.timeout_s,
                     "camera time (s) without a GPS/IMU pose after which the graph tracks from the map alone: the "
                     "renderer renders the refined pose predicted to each frame and pose_gru grows the pose's "
                     "covariance with the outage; 0: never", (0.0, 3600.0))
