"""Every numpy <-> ROS message conversion of the stack, in one place (cv_bridge and ros2_numpy
do not exist on this platform). Buffers are copied with one tobytes/frombuffer, never per element."""

from __future__ import annotations

import sys

import numpy as np
from builtin_interfaces.msg import Time
from dels3d_msgs.msg import ClassInfo, MapInfo, MapTile, TileInfo
from geometry_msgs.msg import Point, PoseWithCovarianceStamped, TransformStamped
from geometry_msgs.msg import Pose as PoseMsg
from sensor_msgs.msg import CameraInfo, Image, PointCloud2, PointField
from std_msgs.msg import Header

from ..core.camera import PinholeCamera
from ..core.distortion import Lens
from ..core.geometry import Pose
from ..core.map.road_prior import pack_block, unpack_block
from ..core.map.semantic_map import SemanticMap, Tile

# PointField datatype -> numpy base type (sensor_msgs/PointField constants 1..8).
MAX_MAP_COORDINATE_M = 1e7    # beyond any map frame (Earth's radius is 6.4e6 m): a corrupt pose, not a place
_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_CLOUD_DTYPE = np.dtype({"names": ["x", "y", "z", "label"], "formats": ["<f4", "<f4", "<f4", "u1"],
                         "offsets": [0, 4, 8, 12], "itemsize": 13})
_CLOUD_FIELDS = [PointField(name="x", offset=0, datatype=PointField.FLOAT32, count=1),
                 PointField(name="y", offset=4, datatype=PointField.FLOAT32, count=1),
                 PointField(name="z", offset=8, datatype=PointField.FLOAT32, count=1),
                 PointField(name="label", offset=12, datatype=PointField.UINT8, count=1)]
_IMAGE_ENCODINGS = {"mono8": (np.uint8, 1), "rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3),
                    "32FC1": (np.float32, 1), "16UC1": (np.uint16, 1),
                    **{f"bayer_{p}8": (np.uint8, 1) for p in ("rggb", "bggr", "gbrg", "grbg")}}


def header(stamp: Time | None = None, frame_id: str = "") -> Header:
    return Header(stamp=stamp if stamp is not None else Time(), frame_id=frame_id)


def cloud_to_msg(xyz: np.ndarray, labels: np.ndarray, hdr: Header) -> PointCloud2:
    """x, y, z float32 + label uint8, unordered (height 1), little endian."""
    buf = np.empty(len(labels), dtype=_CLOUD_DTYPE)
    buf["x"], buf["y"], buf["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    buf["label"] = labels
    return PointCloud2(header=hdr, height=1, width=len(labels), fields=_CLOUD_FIELDS, is_bigendian=False,
                       point_step=_CLOUD_DTYPE.itemsize, row_step=_CLOUD_DTYPE.itemsize * len(labels),
                       data=buf.tobytes(), is_dense=True)


def msg_to_cloud(msg: PointCloud2) -> tuple[np.ndarray, np.ndarray]:
    """Any PointCloud2 with x, y, z and label fields -> (N, 3) float32, (N,) uint8."""
    order = ">" if msg.is_bigendian else "<"
    fields = {f.name: f for f in msg.fields}
    missing = [n for n in ("x", "y", "z", "label") if n not in fields]
    if missing:
        raise ValueError(f"PointCloud2: fields {missing} missing (has {sorted(fields)})")
    dtype = np.dtype({"names": ["x", "y", "z", "label"],
                      "formats": [order + _FIELD_TYPES[fields[n].datatype] for n in ("x", "y", "z", "label")],
                      "offsets": [fields[n].offset for n in ("x", "y", "z", "label")],
                      "itemsize": msg.point_step})
    raw = np.frombuffer(msg.data, dtype=np.uint8)
    if raw.size < msg.row_step * msg.height or msg.row_step < msg.point_step * msg.width:
        raise ValueError(f"PointCloud2: {raw.size} data bytes do not hold {msg.width}x{msg.height} points")
    rows = raw[: msg.row_step * msg.height].reshape(msg.height, msg.row_step)[:, : msg.point_step * msg.width]
    pts = np.ascontiguousarray(rows).view(dtype).reshape(-1)
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], axis=1).astype(np.float32)
    return xyz, pts["label"].astype(np.uint8)


def image_to_msg(array: np.ndarray, encoding: str, hdr: Header) -> Image:
    dtype, channels = _IMAGE_ENCODINGS[encoding]
    a = np.ascontiguousarray(array, dtype=dtype)
    if (a.ndim == 3 and a.shape[2] != channels) or (a.ndim == 2 and channels != 1):
        raise ValueError(f"image of shape {a.shape} does not fit encoding {encoding}")
    h, w = a.shape[:2]
    return Image(header=hdr, height=h, width=w, encoding=encoding,
                 is_bigendian=sys.byteorder == "big", step=w * channels * a.itemsize, data=a.tobytes())


MAX_IMAGE_SIDE = 16384     # pixels; beyond any camera, and a corrupt header's dimensions would allocate gigabytes


def check_image(msg: Image, encodings: tuple[str, ...]) -> None:
    """ValueError unless the Image is one of `encodings` with consistent dimensions, step and data size
    (cheap: nothing is copied), so that a bad frame is refused before it waits for its partner."""
    if msg.encoding not in encodings:
        raise ValueError(f"image encoding {msg.encoding!r} (expected one of {list(encodings)})")
    if not (0 < msg.width <= MAX_IMAGE_SIDE and 0 < msg.height <= MAX_IMAGE_SIDE):
        raise ValueError(f"image size {msg.width}x{msg.height} (each side 1..{MAX_IMAGE_SIDE})")
    base, channels = _IMAGE_ENCODINGS[msg.encoding]
    if msg.step < msg.width * channels * np.dtype(base).itemsize or len(msg.data) < msg.step * msg.height:
        raise ValueError(f"image: {len(msg.data)} bytes with step {msg.step} do not hold "
                         f"{msg.width}x{msg.height} {msg.encoding}")


def msg_to_image(msg: Image) -> np.ndarray:
    """Image -> (H, W) or (H, W, C) array, honouring step and endianness."""
    if msg.encoding not in _IMAGE_ENCODINGS:
        raise ValueError(f"Image: encoding {msg.encoding!r} not supported (use one of {sorted(_IMAGE_ENCODINGS)})")
    base, channels = _IMAGE_ENCODINGS[msg.encoding]
    dtype = np.dtype(base).newbyteorder(">" if msg.is_bigendian else "<")
    row_bytes = msg.width * channels * dtype.itemsize
    raw = np.frombuffer(msg.data, dtype=np.uint8)
    if msg.step < row_bytes or raw.size < msg.step * msg.height:
        raise ValueError(f"Image: {raw.size} bytes with step {msg.step} do not hold "
                         f"{msg.width}x{msg.height} {msg.encoding}")
    rows = raw[: msg.step * msg.height].reshape(msg.height, msg.step)[:, :row_bytes]
    out = np.ascontiguousarray(rows).view(dtype).astype(base, copy=False)
    return out.reshape(msg.height, msg.width) if channels == 1 else out.reshape(msg.height, msg.width, channels)


def pose_to_msg(pose: Pose) -> PoseMsg:
    m = PoseMsg()
    m.position.x, m.position.y, m.position.z = (float(v) for v in pose.t)
    m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w = (float(v) for v in pose.q)
    return m


def pose_with_covariance_to_msg(pose: Pose, covariance: np.ndarray, hdr: Header) -> PoseWithCovarianceStamped:
    """covariance: 6 x 6, (x, y, z, rotation about x, y, z), the parent frame's axes."""
    msg = PoseWithCovarianceStamped(header=hdr)
    msg.pose.pose = pose_to_msg(pose)
    msg.pose.covariance = [float(v) for v in np.asarray(covariance, dtype=np.float64).reshape(36)]
    return msg


def msg_to_covariance(values) -> np.ndarray | None:
    """A message's 36 covariance values as 6 x 6, None when all zero (ROS for "unknown"); ValueError unless
    finite and symmetric with a diagonal >= 0."""
    cov = np.asarray(values, dtype=np.float64).reshape(6, 6)
    if not np.all(np.isfinite(cov)) or not np.allclose(cov, cov.T, atol=1e-9) or np.any(np.diag(cov) < 0):
        raise ValueError(f"covariance not finite and symmetric with a diagonal >= 0: {np.diag(cov).tolist()}")
    return None if not np.any(cov) else cov


def msg_to_pose(msg: PoseMsg) -> Pose:
    """ValueError for NaN/inf, a quaternion far from unit length or a position no map can hold."""
    p, o = msg.position, msg.orientation
    pose = Pose(np.array([o.x, o.y, o.z, o.w]), np.array([p.x, p.y, p.z]))
    if np.abs(pose.t).max() > MAX_MAP_COORDINATE_M:
        raise ValueError(f"position {pose.t.tolist()} is beyond {MAX_MAP_COORDINATE_M:g} m from the map origin")
    return pose


MAX_SPEED_M_PER_S, MAX_RATE_RAD_PER_S = 150.0, 20.0      # beyond any road vehicle's: a corrupt message


def msg_to_twist(msg, frames: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(linear m/s, angular rad/s) of a TwistWithCovarianceStamped in one of `frames`; ValueError for another
    frame (there is no tf2 here to move it), NaN/inf or a speed no vehicle has."""
    if msg.header.frame_id not in frames:
        raise ValueError(f"twist in frame {msg.header.frame_id!r}, not in {' or '.join(frames)} (base_frame, "
                         "camera_frame)")
    t = msg.twist.twist
    linear = np.array([t.linear.x, t.linear.y, t.linear.z])
    angular = np.array([t.angular.x, t.angular.y, t.angular.z])
    if not (np.all(np.isfinite(linear)) and np.all(np.isfinite(angular))):
        raise ValueError(f"twist not finite: linear {linear.tolist()}, angular {angular.tolist()}")
    if np.linalg.norm(linear) > MAX_SPEED_M_PER_S or np.linalg.norm(angular) > MAX_RATE_RAD_PER_S:
        raise ValueError(f"twist beyond a vehicle's ({MAX_SPEED_M_PER_S:g} m/s, {MAX_RATE_RAD_PER_S:g} rad/s): "
                         f"linear {linear.tolist()}, angular {angular.tolist()}")
    return linear, angular


def camera_to_msg(cam: PinholeCamera, hdr: Header) -> CameraInfo:
    k = cam.matrix
    p = np.zeros((3, 4))
    p[:, :3] = k
    return CameraInfo(header=hdr, height=cam.height, width=cam.width, distortion_model="plumb_bob",
                      d=[0.0] * 5, k=k.ravel().tolist(), r=np.eye(3).ravel().tolist(), p=p.ravel().tolist())


def msg_to_camera(msg: CameraInfo) -> PinholeCamera:
    """The camera the graph works in: the rectified one, P's intrinsics (K's when P is unset). ValueError for
    intrinsics no pinhole camera has (field of view, principal point, size) or an unknown distortion model."""
    msg_to_lens(msg)
    p = np.asarray(msg.p, np.float64).reshape(3, 4) if len(msg.p) == 12 else np.zeros((3, 4))
    k = p[:, :3] if p[0, 0] > 0 and p[1, 1] > 0 else np.asarray(msg.k)
    return PinholeCamera.from_matrix(k, msg.width, msg.height)


def msg_to_lens(msg: CameraInfo) -> tuple[PinholeCamera, Lens]:
    """The raw camera: K's intrinsics and the lens (distortion_model, D); ValueError says what is wrong."""
    return PinholeCamera.from_matrix(np.asarray(msg.k), msg.width, msg.height), \
        Lens(msg.distortion_model, tuple(float(v) for v in msg.d))


def point(v) -> Point:
    return Point(x=float(v[0]), y=float(v[1]), z=float(v[2]) if len(v) > 2 else 0.0)


def tile_to_msg(tile: Tile, tile_size: float, hdr: Header, road: np.ndarray | None = None) -> MapTile:
    lo, hi = tile.bounds(tile_size)
    return MapTile(id=tile.id, min=point(lo), max=point(hi), cloud=cloud_to_msg(tile.xyz, tile.labels, hdr),
                   road_bits=b"" if road is None else pack_block(road).tobytes())


def msg_to_road_block(msg: MapTile, block_cells: int) -> np.ndarray | None:
    """A MapTile's road cells, (n, n) bool, or None where it has none; ValueError when they do not fit n."""
    if not len(msg.road_bits):
        return None
    return unpack_block(np.frombuffer(msg.road_bits, dtype=np.uint8), block_cells, f"tile {msg.id}: road_bits")


def map_info_to_msg(smap: SemanticMap, map_path: str, num_published: int, hdr: Header) -> MapInfo:
    classes = [ClassInfo(id=c.id, name=c.name, color=list(c.color), is_static=c.is_static, is_road=c.is_road,
                         loss_weight=float(c.loss_weight), splat_size=float(smap.splat_sizes.get(c.id, 0.0)))
               for c in smap.classes.classes]
    tiles = []
    for tid in sorted(smap.tiles):
        lo, hi = smap.tile_bounds(tid)
        tiles.append(TileInfo(id=tid, min=point(lo), max=point(hi), num_points=smap.tile_points(tid)))
    lo, hi = smap.bounds()
    return MapInfo(header=hdr, map_path=map_path, classes=classes, tile_size=float(smap.tile_size),
                   point_spacing=float(smap.point_spacing), road_resolution=float(smap.road_resolution), tiles=tiles,
                   min=point(lo), max=point(hi), num_points=smap.num_points, num_points_published=num_published,
                   origin=point(smap.origin))


def transform_msg(pose: Pose, stamp, parent: str, child: str) -> TransformStamped:
    """A pose of `child` in `parent` as a TransformStamped."""
    t = TransformStamped()
    t.header.stamp, t.header.frame_id, t.child_frame_id = stamp, parent, child
    t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = map(float, pose.t)
    r = t.transform.rotation
    r.x, r.y, r.z, r.w = map(float, pose.q)
    return t


def transform_pose(t: TransformStamped) -> Pose:
    """A TransformStamped's pose of its child in its parent; ValueError for NaN or a non-unit quaternion."""
    tr, r = t.transform.translation, t.transform.rotation
    return Pose(np.array([r.x, r.y, r.z, r.w]), np.array([tr.x, tr.y, tr.z]))
