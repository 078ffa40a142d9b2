"""A car's recording (rosbag2, MCAP or sqlite3) as a dataset round: the camera's images at their own stamps
(raw or compressed, rectified through camera_info's lens), the pose stream read at each of those stamps (it runs
on its own clock) and moved from the vehicle to the camera by /tf_static's mounting, the rectified camera as the
dataset's intrinsics, and a map to go with them (`dels3d map import`'s, or the dataset's when appending).

Assumed, as REP-105 has it: the poses are of the vehicle frame (their child, `base_frame`) in the map's frame;
a labels topic (mono8, our class ids) is in the rectified camera, as `dels3d bag export` writes it. A car has
none: with labels_from_map each frame's label is the map rendered at its recorded pose, the paper's "GT pose"
label map used as a label, with the sky added where the map leaves the view open (map_labels.py).
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
from rosbags.typesys import Stores, get_typestore
from tqdm import tqdm

from ..bags import BagError, BagSource
from ..camera import PinholeCamera
from ..distortion import Lens, remap
from ..geometry import Pose
from ..labels import DEFAULT_TABLE, LabelMapping
from ..localization.mounting import Mounting
from ..localization.pose_track import PoseTrack, TrackLimits
from ..map.semantic_map import map_origin, map_tile_points
from ..stamps import stamp_ns
from . import map_labels
from .format import DatasetError
from .importers import ImportOptions, NewRound, id_png_reader, write_dataset

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
POSE_TYPES = ("geometry_msgs/msg/PoseWithCovarianceStamped", "geometry_msgs/msg/PoseStamped",
              "nav_msgs/msg/Odometry")


@dataclass(frozen=True)
class BagTopics:
    image: str | None = None                   # None: the one image topic the bag has
    camera_info: str = "/camera/camera_info"
    pose: str = "/gnss_imu/pose"
    labels: str | None = None                  # optional ground truth (mono8, our ids)
    base_frame: str = "base_link"              # the poses' body; /tf_static links it to the camera's frame


@dataclass(frozen=True)
class BagImportReport:
    frames: int
    without_pose: int        # images whose stamp the pose stream does not cover (a gap, before, after)
    summary: dict


def import_bag(bag: Path, out: Path, map_path: Path | None, topics: BagTopics = BagTopics(),
               opts: ImportOptions | None = None, name: str | None = None,
               limits: TrackLimits | None = None, labels_from_map: bool = False) -> BagImportReport:
    """The recording as round `name` (default: the bag's name) of a new dataset with `map_path`'s map, or
    appended (opts.append) to the dataset at `out`. limits: how far a pose is read from the stream's stamps.
    labels_from_map: each frame labelled by the map rendered at its pose, where the bag has no labels topic."""
    bag, out, opts, limits = Path(bag), Path(out), opts or ImportOptions(), limits or TrackLimits()
    src = BagSource(bag)
    image_topic = topics.image or _the_image_topic(src)
    if labels_from_map and topics.labels:
        raise DatasetError(f"{bag}: labels from the labels topic {topics.labels} or from the map, not both")
    src.check_topics([image_topic, topics.camera_info, topics.pose] + ([topics.labels] if topics.labels else []))
    for topic, types in ((image_topic, IMAGE_TYPES), (topics.pose, POSE_TYPES)):
        if src.topics[topic] not in types:
            raise DatasetError(f"{bag}: topic {topic} is {src.topics[topic]}, expected one of {list(types)}")
    ts = get_typestore(Stores.ROS2_KILTED)
    info, track, mounting = _calibration_and_poses(src, ts, topics, image_topic, limits)
    raw, lens = _camera_of(info, bag)
    camera = _rectified_camera(info, raw, lens)
    maps = lens.rectify_maps(raw, camera) if lens.distorted else None
    if map_path is None and not opts.append:
        raise DatasetError(f"{bag}: a new dataset needs a map (--map)")
    source_map = (out / "map") if opts.append else Path(map_path)
    origin = map_origin(source_map)
    renderer = None
    if labels_from_map:
        from ..map.map_store import load_map
        from ..render.renderer import renderer_for_map

        renderer = renderer_for_map(load_map(source_map))
    label_of = renderer and (lambda pose: map_labels.labels_from_map(renderer.render(pose, camera).labels,
                                                                    camera, pose))
    with tempfile.TemporaryDirectory(prefix="dels3d-bag-import-") as tmp:
        try:
            frames, without_pose = _write_frames(src, ts, image_topic, topics.labels, track, mounting, maps,
                                                 Path(tmp), origin, label_of)
        finally:
            if renderer is not None:
                renderer.release()
        if not frames:
            raise DatasetError(f"{bag}: no image of {image_topic} has a pose on {topics.pose} "
                               f"({without_pose} images outside the pose stream)")
        clouds = () if opts.append else ((where, xyz.astype(np.float64) + origin, labels)
                                         for where, xyz, labels in map_tile_points(source_map))
        ours = LabelMapping({c.id: c.id for c in DEFAULT_TABLE.classes}, "our class table")
        new = NewRound(name or bag.stem, opts.split, frames, id_png_reader(ours))
        opts = replace(opts, map_voxel=0.0)          # the map is already thinned: its points are kept as they are
        summary = write_dataset(out, camera, [new], clouds, opts,
                                 {"dataset": "rosbag2", "bag": str(bag), "topics": {"image": image_topic,
                                  "camera_info": topics.camera_info, "pose": topics.pose,
                                  "labels": "rendered from the map" if labels_from_map else topics.labels},
                                  "map": str(source_map), "mounting": [float(v) for v in (
                                      *mounting.position, *mounting.rotation.as_quat())]}, origin)
    return BagImportReport(len(frames), without_pose, summary)


def _the_image_topic(src: BagSource) -> str:
    found = sorted(t for t, m in src.topics.items() if m in IMAGE_TYPES and "label" not in t)
    if len(found) != 1:
        raise DatasetError(f"{src.path}: {'no' if not found else 'more than one'} camera image topic "
                           f"({found or sorted(src.topics)}): name one with --image-topic")
    return found[0]


def _calibration_and_poses(src: BagSource, ts, topics: BagTopics, image_topic: str, limits: TrackLimits):
    """The first camera_info, the pose stream and the mounting, from one pass over the small topics."""
    info, track = None, PoseTrack(replace(limits, horizon_s=float("inf")))
    static: dict[str, tuple[str, Pose]] = {}                 # child frame -> (parent, its pose in the parent)
    zero = np.zeros((6, 6))
    wanted = [topics.camera_info, topics.pose] + (["/tf_static"] if "/tf_static" in src.topics else [])
    for m in src.messages(wanted):
        msg = ts.deserialize_cdr(m.data, m.msgtype)
        if m.topic == topics.camera_info:
            info = info or msg
        elif m.topic == topics.pose:
            p = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
            pose = Pose(np.array([p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]),
                        np.array([p.position.x, p.position.y, p.position.z]))
            track.add(stamp_ns(msg.header.stamp), pose, zero)
        else:
            for tf in msg.transforms:
                t, q = tf.transform.translation, tf.transform.rotation
                static[tf.child_frame_id] = (tf.header.frame_id, Pose(np.array([q.x, q.y, q.z, q.w]),
                                                                      np.array([t.x, t.y, t.z])))
    if info is None:
        raise DatasetError(f"{src.path}: no message on {topics.camera_info}")
    if not track.stamps:
        raise DatasetError(f"{src.path}: no message on {topics.pose}")
    return info, track, _mounting(static, topics.base_frame, info.header.frame_id, src.path)


def _mounting(static: dict[str, tuple[str, Pose]], base: str, camera_frame: str, where: Path) -> Mounting:
    """The camera frame's pose in the base frame, along /tf_static's chain (identity when the two are one)."""
    pose, frame = Pose.identity(), camera_frame
    while frame != base:
        if frame not in static:
            if frame == camera_frame and not static:
                return Mounting()              # no /tf_static: the poses are the camera's (SynthTown's)
            raise DatasetError(f"{where}: /tf_static links {camera_frame} up to {frame}, not to {base} "
                               "(name the poses' frame with --base-frame)")
        frame, parent_pose = static[frame]
        pose = parent_pose @ pose
    return Mounting(pose.t, pose.rotation)


def _camera_of(info, where: Path) -> tuple[PinholeCamera, Lens]:
    k = np.asarray(info.k, np.float64).reshape(3, 3)
    if not (info.width > 0 and info.height > 0 and k[0, 0] > 0 and k[1, 1] > 0):
        raise DatasetError(f"{where}: camera_info has no usable K or size ({info.width}x{info.height})")
    try:
        lens = Lens(info.distortion_model, tuple(float(v) for v in info.d))
    except ValueError as e:
        raise DatasetError(f"{where}: camera_info: {e}") from None
    return PinholeCamera.from_matrix(k, int(info.width), int(info.height)), lens


def _rectified_camera(info, raw: PinholeCamera, lens: Lens) -> PinholeCamera:
    """P's camera when the lens distorts (ROS's rectified camera), else K's."""
    p = np.asarray(info.p, np.float64).reshape(3, 4)
    return PinholeCamera.from_matrix(p[:, :3], raw.width, raw.height) if lens.distorted and p[0, 0] > 0 else raw


def _write_frames(src: BagSource, ts, image_topic: str, labels_topic: str | None, track: PoseTrack,
                  mounting: Mounting, maps, tmp: Path, origin: np.ndarray, label_of=None):
    """Each image with a pose at its stamp, rectified, as a file under tmp (a compressed image's own bytes when
    nothing is to be undone), with its label (the labels topic's, or label_of(the camera's pose in the map))
    and its camera pose in the survey's frame (the map frame's plus `origin`); (frames, images without a
    pose)."""
    labels: dict[int, Path] = {}
    if labels_topic:
        for m in src.messages([labels_topic]):
            msg = ts.deserialize_cdr(m.data, m.msgtype)
            path = tmp / f"label_{len(labels):06d}.png"
            cv2.imwrite(str(path), np.asarray(msg.data, np.uint8).reshape(msg.height, msg.width))
            labels[stamp_ns(msg.header.stamp)] = path
    frames, without_pose = [], 0
    ext = ".jpg" if src.topics[image_topic].endswith("CompressedImage") else ".png"
    for m in tqdm(src.messages([image_topic]), desc=f"bag {src.path.name}", unit="image"):
        msg = ts.deserialize_cdr(m.data, m.msgtype)
        stamp = stamp_ns(msg.header.stamp)
        got = track.at(stamp)
        if got is None:
            without_pose += 1
            continue
        if frames and stamp <= frames[-1][1]:
            raise DatasetError(f"{src.path}: {image_topic}: stamp {stamp} does not follow {frames[-1][1]}")
        path = tmp / f"image_{len(frames):06d}{ext}"
        if ext == ".jpg" and maps is None:
            path.write_bytes(bytes(msg.data))
        else:
            bgr = _decode(msg, src.path, image_topic)
            cv2.imwrite(str(path), remap(bgr, maps) if maps is not None else bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])
        camera = mounting.camera_pose(got.pose)
        if label_of is not None:
            labels[stamp] = tmp / f"label_{len(frames):06d}.png"
            cv2.imwrite(str(labels[stamp]), label_of(camera))
        frames.append((len(frames), stamp, Pose(camera.q, camera.t + origin), path, labels.get(stamp)))
    return frames, without_pose


def _decode(msg, where: Path, topic: str) -> np.ndarray:
    """BGR uint8 of an Image (rgb8, bgr8, mono8) or a CompressedImage."""
    if hasattr(msg, "encoding"):
        channels = {"rgb8": 3, "bgr8": 3, "mono8": 1}.get(msg.encoding)
        if channels is None:
            raise BagError(f"{where}: {topic}: encoding {msg.encoding!r} is not rgb8, bgr8 or mono8")
        img = np.asarray(msg.data, np.uint8).reshape(msg.height, msg.width, channels)
        return {"rgb8": img[..., ::-1], "bgr8": img}.get(msg.encoding, np.repeat(img, 3, axis=2))
    img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise BagError(f"{where}: {topic}: an image at {stamp_ns(msg.header.stamp)} does not decode")
    return img
