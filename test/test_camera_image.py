"""Camera images as drivers send them: rgb8, bgr8, mono8, Bayer patterns and JPEG/PNG CompressedImage, each to
the same RGB array; what does not decode is refused with its reason."""

import cv2
import numpy as np
import pytest
from sensor_msgs.msg import CompressedImage

from dels3d_ros.nodes import conversions as conv
from dels3d_ros.nodes.camera_image import camera_image_rgb, check_camera_image


@pytest.fixture
def rgb():
    """A smooth colour image (demosaicing is exact only where colour changes slowly)."""
    y, x = np.mgrid[0:64, 0:96]
    return np.stack([x * 2, y * 3, 255 - x * 2], axis=2).astype(np.uint8)


def test_raw_encodings_become_the_same_rgb(rgb):
    hdr = conv.header()
    assert np.array_equal(camera_image_rgb(conv.image_to_msg(rgb, "rgb8", hdr)), rgb)
    assert np.array_equal(camera_image_rgb(conv.image_to_msg(rgb[..., ::-1], "bgr8", hdr)), rgb)
    gray = camera_image_rgb(conv.image_to_msg(rgb[..., 1], "mono8", hdr))
    assert gray.shape == rgb.shape and np.array_equal(gray[..., 0], rgb[..., 1])


@pytest.mark.parametrize("pattern", ["rggb", "bggr", "gbrg", "grbg"])
def test_a_bayer_image_is_demosaiced_with_its_colours_in_place(rgb, pattern):
    mosaic = np.zeros(rgb.shape[:2], np.uint8)
    channel = {"r": 0, "g": 1, "b": 2}
    for k, c in enumerate(pattern):          # the 2 x 2 cell, row by row
        mosaic[k // 2::2, k % 2::2] = rgb[k // 2::2, k % 2::2, channel[c]]
    msg = conv.image_to_msg(mosaic, "mono8", conv.header())
    msg.encoding = f"bayer_{pattern}8"
    out = camera_image_rgb(msg)
    inner = (slice(2, -2), slice(2, -2))
    assert np.abs(out[inner].astype(int) - rgb[inner]).max() <= 4


@pytest.mark.parametrize("fmt, ext", [("jpeg", ".jpg"), ("png", ".png"), ("rgb8; jpeg compressed bgr8", ".jpg")])
def test_a_compressed_image_decodes_to_the_rgb_it_was_made_from(rgb, fmt, ext):
    ok, data = cv2.imencode(ext, rgb[..., ::-1])
    msg = CompressedImage(header=conv.header(), format=fmt, data=data.tobytes())
    check_camera_image(msg)
    out = camera_image_rgb(msg)
    assert out.shape == rgb.shape and np.abs(out.astype(int) - rgb).mean() < (3 if ext == ".jpg" else 1e-9)


def test_what_does_not_decode_is_refused_with_its_reason(rgb):
    ok, data = cv2.imencode(".jpg", rgb)
    with pytest.raises(ValueError, match="does not decode"):
        camera_image_rgb(CompressedImage(format="jpeg", data=data.tobytes()[:50]))
    with pytest.raises(ValueError, match="format 'tiff'"):
        check_camera_image(CompressedImage(format="tiff", data=data.tobytes()))
    with pytest.raises(ValueError, match="no data"):
        check_camera_image(CompressedImage(format="jpeg", data=b""))
    with pytest.raises(ValueError, match="encoding '16UC1'"):
        check_camera_image(conv.image_to_msg(rgb[..., 0].astype(np.uint16), "16UC1", conv.header()))
