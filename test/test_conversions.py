import numpy as np
import pytest
from sensor_msgs.msg import Image, PointCloud2, PointField

from dels3d_ros.core.camera import PinholeCamera
from dels3d_ros.core.geometry import Pose
from dels3d_ros.core.map.semantic_map import Tile
from dels3d_ros.nodes import conversions as conv

HDR = conv.header(frame_id="map")


def test_cloud_round_trip_keeps_every_point():
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(1000, 3)).astype(np.float32)
    labels = rng.integers(0, 30, 1000).astype(np.uint8)
    msg = conv.cloud_to_msg(xyz, labels, HDR)
    assert [f.name for f in msg.fields] == ["x", "y", "z", "label"] and msg.point_step == 13
    xyz2, labels2 = conv.msg_to_cloud(msg)
    assert np.array_equal(xyz2, xyz) and np.array_equal(labels2, labels)


def test_foreign_cloud_layouts_are_read_big_endian_padded_and_reordered():
    xyz = np.arange(12, dtype=np.float32).reshape(4, 3)
    dt = np.dtype({"names": ["label", "z", "y", "x"], "formats": ["u1", ">f4", ">f4", ">f4"],
                   "offsets": [0, 4, 8, 12], "itemsize": 20})
    buf = np.zeros(4, dt)
    buf["x"], buf["y"], buf["z"], buf["label"] = xyz[:, 0], xyz[:, 1], xyz[:, 2], [1, 2, 3, 4]
    fields = [PointField(name=n, offset=o, datatype=d, count=1)
              for n, o, d in (("label", 0, 2), ("z", 4, 7), ("y", 8, 7), ("x", 12, 7))]
    msg = PointCloud2(height=2, width=2, fields=fields, is_bigendian=True, point_step=20, row_step=48,
                      data=np.concatenate([np.frombuffer(buf[:2].tobytes() + bytes(8), np.uint8),
                                           np.frombuffer(buf[2:].tobytes() + bytes(8), np.uint8)]).tobytes())
    got, labels = conv.msg_to_cloud(msg)
    assert np.array_equal(got, xyz) and labels.tolist() == [1, 2, 3, 4]


def test_cloud_without_a_label_field_is_refused():
    msg = conv.cloud_to_msg(np.zeros((2, 3), np.float32), np.zeros(2, np.uint8), HDR)
    msg.fields = msg.fields[:3]
    with pytest.raises(ValueError, match=r"fields \['label'\] missing"):
        conv.msg_to_cloud(msg)


@pytest.mark.parametrize("encoding,shape,dtype", [("mono8", (5, 7), np.uint8), ("rgb8", (5, 7, 3), np.uint8),
                                                 ("32FC1", (5, 7), np.float32)])
def test_image_round_trip(encoding, shape, dtype):
    a = (np.random.default_rng(1).random(shape) * 200).astype(dtype)
    assert np.array_equal(conv.msg_to_image(conv.image_to_msg(a, encoding, HDR)), a)


def test_image_rows_with_padding_are_honoured():
    a = np.arange(15, dtype=np.uint8).reshape(3, 5)
    padded = np.zeros((3, 8), np.uint8)
    padded[:, :5] = a
    msg = Image(height=3, width=5, encoding="mono8", step=8, data=padded.tobytes())
    assert np.array_equal(conv.msg_to_image(msg), a)
    msg.step = 4
    with pytest.raises(ValueError, match="step"):
        conv.msg_to_image(msg)


def test_pose_camera_and_a_tiles_road_cells_round_trip():
    p = Pose.from_euler(0.1, 0.2, 0.3, [1, 2, 3])
    q = conv.msg_to_pose(conv.pose_to_msg(p))
    np.testing.assert_allclose(q.as_matrix(), p.as_matrix(), atol=1e-12)
    cam = PinholeCamera(500, 480, 303.5, 255.5, 608, 512)
    assert conv.msg_to_camera(conv.camera_to_msg(cam, HDR)) == cam
    xyz, labels = np.zeros((3, 3), np.float32), np.ones(3, np.uint8)
    mask = np.random.default_rng(2).random((23, 23)) < 0.2
    msg = conv.tile_to_msg(Tile("1_-2", xyz, labels), 1.15, HDR, mask)
    assert np.array_equal(conv.msg_to_road_block(msg, 23), mask)
    assert conv.msg_to_road_block(conv.tile_to_msg(Tile("1_-2", xyz, labels), 1.15, HDR), 23) is None
    with pytest.raises(ValueError, match="road_bits"):
        conv.msg_to_road_block(msg, 24)


def test_zero_focal_length_camera_info_is_refused():
    msg = conv.camera_to_msg(PinholeCamera(500, 480, 303.5, 255.5, 608, 512), HDR)
    msg.k = [0.0] * 9
    with pytest.raises(ValueError, match="focal"):
        conv.msg_to_camera(msg)
