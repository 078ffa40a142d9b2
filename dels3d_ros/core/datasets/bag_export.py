"""A dataset round as a drive bag: a rosbag2 directory (metadata.yaml + MCAP) with the topics that
bag_replay publishes. Written through core.bags.BagSink (the mcap library's writer, with chunk CRCs; no ROS needed);
`ros2 bag play`, Foxglove, rosbags and the mcap readers open it."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from rosbags.typesys import Stores, get_typestore
from tqdm import tqdm

from ..bags import BagSink
from ..camera import PinholeCamera
from ..distortion import Lens, remap
from ..geometry import Pose
from ..localization.mounting import Mounting
from ..localization.odometry import OdometryNoise
from ..localization.pose_track import TrackLimits, resample
from ..noise import GpsImuNoise
from .format import Dataset, DatasetError

TOPICS = {
    "/camera/image_raw": "sensor_msgs/msg/Image",
    "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
    "/gnss_imu/pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "/vehicle/twist": "geometry_msgs/msg/TwistWithCovarianceStamped",     # wheel speed + gyro, body frame
    "/ground_truth/pose": "geometry_msgs/msg/PoseStamped",
    "/ground_truth/labels": "sensor_msgs/msg/Image",
}
COMPRESSED = {"/camera/image_raw/compressed": "sensor_msgs/msg/CompressedImage"}   # image_transport's JPEG
TF_STATIC = {"/tf_static": "tf2_msgs/msg/TFMessage"}      # the mounting, as robot_state_publisher gives it
JPEG_QUALITY = 90
CAMERA_FRAME = "camera_optical"
BASE_FRAME = "base_link"
MAP_FRAME = "map"


@dataclass(frozen=True)
class GnssClock:
    """A GPS/IMU on its own clock, as a car's is: `rate_hz` poses a second, stamped `offset_ms` after the
    camera's first frame (modulo its period), from one period before the drive to one period after it."""

    rate_hz: float
    offset_ms: float = 0.0

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"GPS/IMU rate must be > 0 Hz, got {self.rate_hz}")

    @property
    def name(self) -> str:
        return f"gnss{self.rate_hz:g}hz{self.offset_ms:+g}ms"

    def stamps(self, first_ns: int, last_ns: int) -> list[int]:
        period = 1e9 / self.rate_hz
        origin = (self.offset_ms * 1e6) % period          # after first_ns; in integers past it (float64 of a
        k = np.arange(-1, int((last_ns - first_ns - origin) // period) + 2)       # stamp is off by ~100 ns)
        return [first_ns + int(round(origin + i * period)) for i in k]

    def record(self, stamps_ns: list[int], poses: list[Pose]) -> list[tuple[int, Pose]]:
        """Poses drawn at stamps_ns (the camera's frames), as this clock records them: interpolated to its
        stamps, extrapolated a period past the first and last frame."""
        at = self.stamps(stamps_ns[0], stamps_ns[-1])
        return list(zip(at, resample(stamps_ns, poses, at, TrackLimits(float("inf"), 1.0 / self.rate_hz)),
                        strict=True))


@dataclass(frozen=True)
class CarRecording:
    """How a car would have recorded the drive: its GPS/IMU's clock (None: a pose with every frame, with its
    stamp) and where its camera sits on base_link (identity: the poses are the camera's, as SynthTown's)."""

    gnss: GnssClock | None = None
    mounting: Mounting = field(default_factory=Mounting)
    compressed: bool = False          # JPEG images on /camera/image_raw/compressed instead of rgb8
    lens: Lens = field(default_factory=Lens)     # the images distorted by it, camera_info's D (P = K)

    @property
    def topics(self) -> dict[str, str]:
        """The export's topics and types."""
        topics = dict(TOPICS) if not self.compressed else \
            {**{t: m for t, m in TOPICS.items() if t != "/camera/image_raw"}, **COMPRESSED}
        return topics if self.mounting.is_identity else {**topics, **TF_STATIC}

    @property
    def name(self) -> str:
        """A suffix naming it ('' for SynthTown's own)."""
        parts = ([self.gnss.name] if self.gnss else []) + (["jpeg"] if self.compressed else [])
        if self.lens.distorted:
            parts.append(self.lens.model + "_".join(f"{v:g}" for v in self.lens.d))
        if not self.mounting.is_identity:
            values = (*self.mounting.position, *self.mounting.rotation.as_quat())
            parts.append("mount" + "_".join(f"{v:.4g}" for v in values))
        return "-".join(parts)


@dataclass(frozen=True)
class ExportReport:
    path: Path
    frames: int
    topics: dict[str, int]


class _Messages:
    """Builders for the typestore's message classes."""

    def __init__(self) -> None:
        self.ts = get_typestore(Stores.ROS2_KILTED)
        self.t = self.ts.types

    def header(self, stamp_ns: int, frame_id: str):
        sec, nsec = divmod(int(stamp_ns), 10**9)
        return self.t["std_msgs/msg/Header"](stamp=self.t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                             frame_id=frame_id)

    def image(self, hdr, array: np.ndarray, encoding: str):
        h, w = array.shape[:2]
        channels = 1 if array.ndim == 2 else array.shape[2]
        return self.t["sensor_msgs/msg/Image"](header=hdr, height=h, width=w, encoding=encoding, is_bigendian=0,
                                               step=w * channels, data=np.ascontiguousarray(array).reshape(-1))

    def camera_info(self, hdr, cam: PinholeCamera, lens: Lens):
        p = np.zeros((3, 4))
        p[:, :3] = cam.matrix
        roi = self.t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        return self.t["sensor_msgs/msg/CameraInfo"](
            header=hdr, height=cam.height, width=cam.width, distortion_model=lens.model,
            d=np.asarray(lens.d if lens.distorted else np.zeros(5), np.float64),
            k=cam.matrix.ravel(), r=np.eye(3).ravel(), p=p.ravel(), binning_x=0, binning_y=0, roi=roi)

    def pose(self, pose: Pose):
        return self.t["geometry_msgs/msg/Pose"](
            position=self.t["geometry_msgs/msg/Point"](x=float(pose.t[0]), y=float(pose.t[1]), z=float(pose.t[2])),
            orientation=self.t["geometry_msgs/msg/Quaternion"](x=float(pose.q[0]), y=float(pose.q[1]),
                                                               z=float(pose.q[2]), w=float(pose.q[3])))

    def twist(self, hdr, linear: np.ndarray, angular: np.ndarray, covariance: np.ndarray):
        vec = self.t["geometry_msgs/msg/Vector3"]
        twist = self.t["geometry_msgs/msg/Twist"](linear=vec(*map(float, linear)), angular=vec(*map(float, angular)))
        return self.t["geometry_msgs/msg/TwistWithCovarianceStamped"](
            header=hdr, twist=self.t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=covariance))

    def mounting(self, hdr, mounting: Mounting):
        """TFMessage with base_link -> camera_optical."""
        v, q = self.t["geometry_msgs/msg/Vector3"], self.t["geometry_msgs/msg/Quaternion"]
        transform = self.t["geometry_msgs/msg/Transform"](translation=v(*map(float, mounting.position)),
                                                          rotation=q(*map(float, mounting.rotation.as_quat())))
        return self.t["tf2_msgs/msg/TFMessage"](transforms=[self.t["geometry_msgs/msg/TransformStamped"](
            header=hdr, child_frame_id=CAMERA_FRAME, transform=transform)])

    def jpeg(self, hdr, rgb: np.ndarray):
        return self.t["sensor_msgs/msg/CompressedImage"](header=hdr, format="rgb8; jpeg compressed bgr8",
                                                         data=jpeg(rgb))


def jpeg(rgb: np.ndarray) -> np.ndarray:
    """An RGB image as a car's image_transport compresses it (JPEG bytes, bgr8 inside)."""
    ok, data = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise ValueError(f"an image of shape {rgb.shape} could not be JPEG-encoded")
    return data.reshape(-1)


def export_round(dataset: Dataset, round_name: str, out: Path, seed: int = 0,
                 noise: GpsImuNoise | None = None, odometry: OdometryNoise | None = None,
                 show_progress: bool = True, car: CarRecording | None = None) -> ExportReport:
    """Write one round as a rosbag2/MCAP directory; /gnss_imu/pose is the GT pose with the paper's noise (with
    each frame; or on the `car`'s GPS/IMU clock, the frames' noisy poses interpolated to it), /vehicle/twist the
    GT motion with odometry noise (its own random stream: the GPS/IMU draws are unchanged). With the car's camera
    mounting, the poses, the twist and the ground truth are base_link's (the camera's composed with the inverse
    mounting)."""
    if round_name not in dataset.rounds:
        raise DatasetError(f"{dataset.root}: no round {round_name!r} (has {sorted(dataset.rounds)})")
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out}: already exists; choose another --out or remove it")
    noise = noise or GpsImuNoise()
    r = dataset.rounds[round_name]
    m = _Messages()
    rng = np.random.default_rng(seed)
    covariance = noise.covariance().ravel()
    odometry = odometry or OdometryNoise()
    car = car or CarRecording()
    gnss, mounting = car.gnss, car.mounting
    truth = [mounting.base_pose(p) for p in r.poses]
    body_frame = CAMERA_FRAME if mounting.is_identity else BASE_FRAME
    twists = odometry.draw(truth, np.asarray(r.stamps_ns) / 1e9, np.random.default_rng([seed, 1]))
    twist_covariance = odometry.covariance().ravel()
    topics = car.topics
    lens_maps = car.lens.distort_maps(dataset.camera) if car.lens.distorted else None    # the ideal render, distorted
    counts = dict.fromkeys(topics, 0)
    with BagSink(out, m.ts) as sink:

        def write(topic: str, stamp: int, msg) -> None:
            sink.write(topic, topics[topic], stamp, m.ts.serialize_cdr(msg, topics[topic]))
            counts[topic] += 1

        def write_gnss(stamp: int, pose: Pose) -> None:
            pwc = m.t["geometry_msgs/msg/PoseWithCovariance"](pose=m.pose(pose), covariance=covariance)
            write("/gnss_imu/pose", stamp, m.t["geometry_msgs/msg/PoseWithCovarianceStamped"](
                header=m.header(stamp, MAP_FRAME), pose=pwc))

        noisy = [noise.perturb(gt, rng) for gt in truth]
        gnss_poses = list(zip(r.stamps_ns, noisy, strict=True)) if gnss is None else \
            gnss.record(list(r.stamps_ns), noisy)
        if not mounting.is_identity:       # first, before any frame: the graph needs it for the first one
            write("/tf_static", r.stamps_ns[0], m.mounting(m.header(r.stamps_ns[0], BASE_FRAME), mounting))
        rows = list(zip(r.frames, r.stamps_ns, truth, twists, strict=True))
        for frame, stamp, gt, (linear, angular) in tqdm(rows, desc=f"bag {round_name}", unit="frame",
                                                        disable=None if show_progress else True):
            while gnss_poses and gnss_poses[0][0] < stamp:     # in log-time order, as a recorder writes them
                write_gnss(*gnss_poses.pop(0))
            cam_hdr = m.header(stamp, CAMERA_FRAME)
            map_hdr = m.header(stamp, MAP_FRAME)
            write("/camera/camera_info", stamp, m.camera_info(cam_hdr, dataset.camera, car.lens))
            image = dataset.image(round_name, frame) if lens_maps is None else \
                remap(dataset.image(round_name, frame), lens_maps)
            if car.compressed:
                write("/camera/image_raw/compressed", stamp, m.jpeg(cam_hdr, image))
            else:
                write("/camera/image_raw", stamp, m.image(cam_hdr, image, "rgb8"))
            if gnss_poses and gnss_poses[0][0] == stamp:
                write_gnss(*gnss_poses.pop(0))
            write("/vehicle/twist", stamp, m.twist(m.header(stamp, body_frame), linear, angular, twist_covariance))
            write("/ground_truth/pose", stamp, m.t["geometry_msgs/msg/PoseStamped"](header=map_hdr, pose=m.pose(gt)))
            if dataset.label_path(round_name, frame).is_file():    # an imported drive may lack some
                write("/ground_truth/labels", stamp, m.image(cam_hdr, dataset.labels(round_name, frame), "mono8"))
        for stamp, pose in gnss_poses:
            write_gnss(stamp, pose)
    return ExportReport(out, len(r.frames), counts)
