import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dels3d_ros.core.geometry import Pose, rotation_error, translation_error

finite = st.floats(-100, 100, allow_nan=False)
angles = st.floats(-np.pi, np.pi, allow_nan=False)


@st.composite
def poses(draw):
    q = np.array([draw(st.floats(-1, 1)) for _ in range(4)])
    if np.linalg.norm(q) < 1e-3:
        q = np.array([0.0, 0.0, 0.0, 1.0])
    return Pose(q / np.linalg.norm(q), np.array([draw(finite) for _ in range(3)]))


def assert_same_pose(a: Pose, b: Pose, atol=1e-6):
    assert rotation_error(a, b) < 1e-5
    np.testing.assert_allclose(a.t, b.t, atol=atol)


@given(poses())
def test_pose_composed_with_its_inverse_is_identity(p):
    assert_same_pose(p @ p.inverse(), Pose.identity())
    assert_same_pose(p.inverse() @ p, Pose.identity())


@given(poses(), poses(), poses())
def test_composition_is_associative_and_matches_matrix_product(a, b, c):
    assert_same_pose((a @ b) @ c, a @ (b @ c), atol=1e-5)
    np.testing.assert_allclose((a @ b).as_matrix(), a.as_matrix() @ b.as_matrix(), atol=1e-8)


@given(poses())
def test_matrix_round_trip_and_transform_agree(p):
    assert_same_pose(Pose.from_matrix(p.as_matrix()), p)
    pts = np.array([[1.0, 2.0, 3.0], [-4.0, 0.5, 9.0]])
    h = np.c_[pts, np.ones(2)] @ p.as_matrix().T
    np.testing.assert_allclose(p.transform(pts), h[:, :3], atol=1e-9)
    np.testing.assert_allclose(p.inverse().transform(p.transform(pts)), pts, atol=1e-8)


@given(st.floats(-3.0, 3.0), st.floats(-1.5, 1.5), st.floats(-3.0, 3.0))
def test_euler_follows_apolloscape_rz_ry_rx(roll, pitch, yaw):
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    p = Pose.from_euler(roll, pitch, yaw, [1, 2, 3])
    np.testing.assert_allclose(p.as_matrix()[:3, :3], rz @ ry @ rx, atol=1e-9)
    r2, p2, y2 = p.as_euler()
    assert_same_pose(Pose.from_euler(r2, p2, y2, [1, 2, 3]), p)


@given(poses(), poses(), st.floats(0.0, 1.0))
def test_interpolation_hits_endpoints_and_splits_the_rotation(a, b, s):
    assert_same_pose(a.interpolate(b, 0.0), a)
    assert_same_pose(a.interpolate(b, 1.0), b, atol=1e-5)
    m = a.interpolate(b, s)
    total = rotation_error(a, b)
    assert rotation_error(a, m) == pytest.approx(s * total, abs=1e-5)
    np.testing.assert_allclose(m.t, (1 - s) * a.t + s * b.t, atol=1e-9)


@given(poses(), poses(), poses())
def test_error_metrics_are_symmetric_and_obey_the_triangle_inequality(a, b, c):
    assert translation_error(a, b) == pytest.approx(translation_error(b, a))
    assert rotation_error(a, b) == pytest.approx(rotation_error(b, a), abs=1e-9)
    assert rotation_error(a, c) <= rotation_error(a, b) + rotation_error(b, c) + 1e-6
    assert 0.0 <= rotation_error(a, b) <= np.pi + 1e-9


@settings(max_examples=50)
@given(st.floats(0.0, np.pi - 1e-3))
def test_rotation_error_is_the_rotation_angle(angle):
    a = Pose.identity()
    b = Pose.from_rotation(Rotation.from_rotvec([0.0, angle, 0.0]), [0, 0, 0])
    assert rotation_error(a, b) == pytest.approx(angle, abs=1e-6)


def test_quaternion_close_to_unit_is_normalised_and_far_is_rejected():
    p = Pose(np.array([0.0, 0.0, 0.0, 1.005]), np.zeros(3))
    assert np.linalg.norm(p.q) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="norm"):
        Pose(np.array([0.0, 0.0, 0.0, 2.0]), np.zeros(3))


@pytest.mark.parametrize("q,t", [([0, 0, 0, np.nan], [0, 0, 0]), ([0, 0, 0, 1], [np.inf, 0, 0])])
def test_non_finite_poses_are_rejected(q, t):
    with pytest.raises(ValueError, match="finite"):
        Pose(np.array(q, float), np.array(t, float))


def test_equal_rotations_get_equal_quaternions():
    a = Pose(np.array([0.0, 0.0, 0.6, -0.8]), np.zeros(3))
    assert a.q[3] >= 0
    np.testing.assert_allclose(a.q, [0.0, 0.0, -0.6, 0.8])


def test_interpolation_past_the_end_extrapolates_at_constant_velocity():
    a = Pose.from_euler(0.0, 0.1, 0.2, [0, 0, 0])
    b = Pose.from_euler(0.0, 0.1, 0.5, [1, 2, 0])
    c = a.interpolate(b, 2.0)
    assert rotation_error(b, c) == pytest.approx(rotation_error(a, b), abs=1e-9)
    np.testing.assert_allclose(c.t, [2, 4, 0], atol=1e-12)
    assert_same_pose(a.interpolate(b, -1.0).interpolate(a, 0.5), a.interpolate(b, -0.5))
