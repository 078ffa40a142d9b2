import numpy as np
import pytest

from dels3d_ros.core.camera import PinholeCamera
from dels3d_ros.core.geometry import Pose

CAM = PinholeCamera(fx=500.0, fy=480.0, cx=303.5, cy=255.5, width=608, height=512)


def test_projection_follows_the_optical_frame():
    uv, z = CAM.project(np.array([[0.0, 0.0, 10.0], [1.0, -2.0, 4.0], [0.0, 0.0, -1.0]]))
    np.testing.assert_allclose(uv[0], [CAM.cx, CAM.cy])
    np.testing.assert_allclose(uv[1], [CAM.cx + 500.0 / 4, CAM.cy - 480.0 * 2 / 4])
    assert np.isnan(uv[2]).all() and z[2] == -1.0
    assert CAM.in_image(uv).tolist() == [True, True, False]


def test_scaled_intrinsics_see_the_same_rays():
    pts = np.random.default_rng(0).uniform([-5, -3, 2], [5, 3, 30], (100, 3))
    half = CAM.scaled(304, 256)
    uv_full, _ = CAM.project(pts)
    uv_half, _ = half.project(pts)
    # Pixel centres at integers: pixel i of the full image spans [i-0.5, i+0.5).
    np.testing.assert_allclose((uv_full + 0.5) / 2 - 0.5, uv_half, atol=1e-9)
    assert (half.width, half.height) == (304, 256)


def test_project_world_uses_the_camera_to_map_pose():
    pose = Pose.from_euler(0.0, 0.0, 0.5, [3.0, 4.0, 1.5])
    point_cam = np.array([[0.5, -0.2, 12.0]])
    uv_w, z_w = CAM.project_world(pose.transform(point_cam), pose)
    uv_c, z_c = CAM.project(point_cam)
    np.testing.assert_allclose(uv_w, uv_c, atol=1e-9)
    np.testing.assert_allclose(z_w, z_c)


@pytest.mark.parametrize("fx,w,cx,match", [
    (0.0, 608, 300.0, "focal"), (np.nan, 608, 300.0, "focal"), (500.0, 0, 300.0, "size"),
    (1e-300, 608, 300.0, "field of view"),   # finite and > 0, but 180 deg: once crashed the renderer
    (1e30, 608, 300.0, "field of view"), (500.0, 10**6, 300.0, "size"), (500.0, 608, 5000.0, "principal point"),
])
def test_intrinsics_no_pinhole_camera_has_are_rejected(fx, w, cx, match):
    with pytest.raises(ValueError, match=match):
        PinholeCamera(fx, 480.0, cx, 250.0, w, 512)


def test_a_lens_s_distortion_is_undone_by_its_rectification_and_bad_lenses_are_refused():
    from dels3d_ros.core.distortion import Lens, remap

    cam = PinholeCamera(300.0, 300.0, 151.5, 127.5, 304, 256)
    y, x = np.mgrid[0:256, 0:304]
    image = np.stack([x % 64 * 4, y % 32 * 8, (x + y) % 256], axis=2).astype(np.uint8)
    lens = Lens("plumb_bob", (-0.25, 0.05, 0.001, -0.001, 0.0))
    distorted = remap(image, lens.distort_maps(cam))
    back = remap(distorted, lens.rectify_maps(cam, cam))
    inner = (slice(40, -40), slice(40, -40))
    error = np.abs(back[inner].astype(int) - image[inner]).mean()
    assert error < 6                                                          # interpolated twice
    assert np.abs(distorted[inner].astype(int) - image[inner]).mean() > 3 * error   # the lens does move pixels
    assert not Lens("plumb_bob", (0.0,) * 5).distorted and not Lens("", ()).distorted
    with pytest.raises(ValueError, match="not one of"):
        Lens("kannala", (0.1, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="has 5 coefficients"):
        Lens("plumb_bob", (0.1, 0.0))
