"""The alignment (core/localization/alignment.py, align_track.py) on the real renderer and SynthTown tiny's map."""

from dataclasses import replace

import cv2
import numpy as np
import pytest

from dels3d_ros.core.camera import PinholeCamera
from dels3d_ros.core.datasets.format import Dataset
from dels3d_ros.core.geometry import Pose, rotation_error, translation_error
from dels3d_ros.core.localization.align_track import AlignmentTrack, TrackPolicy, configs_for
from dels3d_ros.core.localization.alignment import (
    Aligner,
    AlignmentConfig,
    BoundaryField,
    ChamferProblem,
    class_boundaries,
    covariance_to_camera,
    covariance_to_map,
    exp_so3,
    log_so3,
    nearest_downsample_offset,
    retract,
)
from dels3d_ros.core.map.semantic_map import SemanticMap
from dels3d_ros.core.render.renderer import map_splat_table, renderer_for_map


@pytest.fixture(scope="module")
def tiny(tiny_dataset):
    ds = Dataset.load(tiny_dataset)
    smap = SemanticMap.load(ds.map_path)
    renderer = renderer_for_map(smap)

    def render(pose, camera, lod_pixels):
        out = renderer.render(pose, camera, with_depth=True, lod_pixels=lod_pixels)
        return out.labels, out.depth
    render.splat = map_splat_table(smap)
    yield ds, render
    renderer.release()


def _aligner(ds, render, which: int, **changes):
    """The tracker's (0) or the search's (1) aligner for true labels (no offset), as the node makes them."""
    configs = configs_for((304, 256), ds.camera, label_offset_px=0.0)
    config = (configs.track, configs.search)[which]
    return Aligner(render, ds.camera, replace(config, **changes), splat=render.splat)


def _truth_labels(ds, k):
    """What a perfect segmenter would give: the test round's true labels at the segmenter's size."""
    r = ds.rounds[ds.split("test")[0]]
    return cv2.resize(ds.labels(r.name, r.frames[k]), (304, 256), interpolation=cv2.INTER_NEAREST_EXACT)


def _nudged(pose, metres, degrees, seed):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    step = np.r_[rng.normal(size=3), 0, 0, 0]
    step[:3] *= metres / np.linalg.norm(step[:3])
    step[3:] = np.deg2rad(degrees) * axis / np.linalg.norm(axis)
    return Pose.from_matrix(retract(pose.as_matrix(), step))


def test_the_jacobian_is_the_derivative_of_the_residual_through_the_pinhole_and_the_pose_update():
    cam = PinholeCamera(80, 80, 75.5, 63.5, 152, 128)
    yy, xx = np.mgrid[:132, :156].astype(np.float32) - 2          # padded by 2, as from_labels makes them
    field = (0.05 * xx - 0.03 * yy + 10)[None]                        # linear: bilinear sampling is exact
    lut = np.full(256, -1)
    lut[15] = 0
    bf = BoundaryField(cam, np.array([15]), field.astype(np.float32), lut, 1e9)
    x = np.random.default_rng(1).normal(size=(40, 3)) * [2, 1, 1] + [0, 0, 8]
    problem = ChamferProblem(bf, x, np.full(40, 15), AlignmentConfig(), 152)
    m = retract(np.eye(4), np.array([0.3, -0.2, 0.5, 0.05, -0.1, 0.02]))
    r, j = problem.residuals(m)
    numeric = np.stack([(problem.residuals(retract(m, e), False)[0] - problem.residuals(retract(m, -e), False)[0])
                        / 2e-6 for e in np.eye(6) * 1e-6], axis=1)
    assert np.abs(j).max() > 1.0
    np.testing.assert_allclose(j, numeric, atol=1e-4 * np.abs(j).max())


def test_rotation_vectors_round_trip_through_rodrigues():
    for w in ([0.0, 0.0, 0.0], [1e-7, 0, 0], [0.3, -0.2, 0.1], [0, 2.5, 0.5]):
        r = exp_so3(np.array(w))
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(log_so3(r), w, atol=1e-9)


def test_boundaries_follow_class_changes_and_the_skyline_but_not_the_renders_holes():
    labels = np.zeros((6, 6), np.uint8)
    labels[2:, :3] = 15          # building, empty (sky) above it
    labels[2:, 3:] = 2           # road beside it
    labels[4, 4] = 0             # a hole in the road
    edge = class_boundaries(labels)
    assert edge[2, :].all()                             # the skyline, both classes
    assert edge[3:, 2].all() and edge[3:, 3].sum() >= 2  # building | road
    assert not edge[3, 4] and not edge[4, 5]            # above and beside the hole: not boundaries
    assert edge[5, 4]            # below it: a skyline, as far as one pixel can tell


def test_the_offset_of_nearest_neighbour_downsampling_is_where_opencv_puts_an_edge():
    full = np.zeros((8, 16), np.uint8)
    full[:, 7:] = 1                                   # an edge between full-size pixels 6 and 7 (x = 6.5)
    half = cv2.resize(full, (8, 4), interpolation=cv2.INTER_NEAREST)
    exact = cv2.resize(full, (8, 4), interpolation=cv2.INTER_NEAREST_EXACT)
    # at half size the true edge lies at (6.5 + 0.5) / 2 - 0.5 = 3.0; nearest puts it after pixel 3 (3.5),
    # nearest-exact at 3.0 +- 0.5 too but from the block centre: the offset is their difference's mean
    assert np.argmax(half[0]) == 4 and np.argmax(exact[0]) == 3
    assert nearest_downsample_offset(608, 304) == 0.25 and nearest_downsample_offset(304, 304) == 0.0


def test_covariances_go_to_the_camera_frame_and_back():
    pose = Pose.from_euler(0.1, -0.2, 1.3, [1, 2, 3])
    a = np.random.default_rng(0).normal(size=(6, 6))
    cov = a @ a.T
    np.testing.assert_allclose(covariance_to_map(pose, covariance_to_camera(pose, cov)), cov, atol=1e-12)


def test_the_tracker_takes_a_pose_a_fifth_of_a_metre_and_0_4_deg_off_back_to_the_truth(tiny):
    # the tracker's regime: its start is the last aligned pose carried one frame by odometry (from 0.5 m / 1 deg
    # its one solve runs out of iterations on 8 of 11 frames and says so; from there the search is for)
    ds, render = tiny
    r = ds.rounds[ds.split("test")[0]]
    aligner = _aligner(ds, render, 0)
    cov = np.diag([0.2 ** 2] * 3 + [np.deg2rad(0.4) ** 2] * 3)
    before, after = [], []
    for k in range(0, len(r.frames), 3):
        start = _nudged(r.poses[k], 0.2, 0.4, k)
        res = aligner.align(_truth_labels(ds, k), start, cov)
        if not res.converged:                              # then it says why and gives the start back
            assert res.pose is start and res.reason
            continue
        before.append((translation_error(start, r.poses[k]), np.rad2deg(rotation_error(start, r.poses[k]))))
        after.append((translation_error(res.pose, r.poses[k]), np.rad2deg(rotation_error(res.pose, r.poses[k]))))
        assert res.renders == 1 and res.points > 100 and res.inlier_share > 0.6
        # its covariance: below the prior where the images fix the pose, positive definite
        assert np.all(np.linalg.eigvalsh(res.covariance) > 0) and np.trace(res.covariance) < np.trace(cov)
    assert len(after) >= 9, after
    t, rot = np.median(after, axis=0)
    # measured 0.076 m / 0.33 deg: the map is LiDAR points 5 cm apart splatted at 4 px, the labels a mesh's
    assert t < 0.12 and rot < 0.4, after
    assert np.median(before, axis=0)[0] == pytest.approx(0.2)


def test_the_search_finds_poses_four_to_five_metres_along_the_road(tiny):
    ds, render = tiny
    r = ds.rounds[ds.split("test")[0]]
    aligner = _aligner(ds, render, 1)
    cov = np.diag([1.0] * 3 + [np.deg2rad(1.0) ** 2] * 3)
    found = []
    for k in range(0, len(r.frames), 6):
        truth = r.poses[k]
        forward = truth.rotation.apply([0, 0, 1.0])
        forward[2] = 0
        for off in (5.0, -4.0):
            start = Pose(truth.q, truth.t + off * forward / np.linalg.norm(forward))
            res = aligner.align(_truth_labels(ds, k), start, cov)
            found.append(res.converged and abs(res.search_shift_m + off) <= 2.0
                         and translation_error(res.pose, truth) < 0.15)
    assert np.mean(found) >= 0.8, found


def test_an_alignment_with_nothing_to_align_gives_the_start_pose_back_and_says_why(tiny):
    ds, render = tiny
    pose = ds.rounds[ds.split("test")[0]].poses[0]
    cov = np.diag([0.25] * 3 + [1e-4] * 3)
    sky = np.ones((256, 304), np.uint8)                 # a segmentation of sky alone: no map class boundary
    res = _aligner(ds, render, 0).align(sky, pose, cov)
    assert not res.converged and res.reason == "too few map boundary points"
    assert res.pose is pose and res.covariance is cov


def test_a_result_further_than_the_gate_from_the_start_is_refused(tiny):
    ds, render = tiny
    r = ds.rounds[ds.split("test")[0]]
    start = _nudged(r.poses[3], 0.6, 0.0, 3)
    cov = np.diag([0.05 ** 2] * 3 + [np.deg2rad(0.05) ** 2] * 3)         # far too sure of the start
    free = _aligner(ds, render, 0).align(_truth_labels(ds, 3), start, cov * 1e4)
    assert free.converged and translation_error(free.pose, r.poses[3]) < 0.2
    res = _aligner(ds, render, 0).align(_truth_labels(ds, 3), start, cov)
    assert not res.converged and res.reason.startswith("moved") and res.pose is start


def test_the_tracker_carries_the_track_by_odometry_and_falls_back_to_the_search_without_it(tiny):
    ds, render = tiny
    r = ds.rounds[ds.split("test")[0]]
    stamps = np.asarray(r.stamps_ns) / 1e9
    track = AlignmentTrack(render, ds.camera, *configs_for((304, 256), ds.camera, label_offset_px=0.0),
                           TrackPolicy(max_gap_s=2.0), splat=render.splat)
    cnn_cov = np.diag([1.5 ** 2] * 3 + [np.deg2rad(1.5) ** 2] * 3)
    modes, errors, renders = [], [], []
    for k in range(6):
        motion = None if k == 0 else r.poses[k - 1].inverse() @ r.poses[k]
        out = track.update(stamps[k], _truth_labels(ds, k), _nudged(r.poses[k], 1.5, 1.0, k),
                           cnn_cov, motion)
        modes.append(out.mode)
        errors.append(translation_error(out.result.pose, r.poses[k]))
        renders.append(out.result.renders)
    assert modes[0] == "search" and modes[1:] == ["track"] * 5, modes
    # tiny's frames are 7 m apart, past TrackPolicy.far_m: each tracked one is solved coarse to fine (2 renders)
    hops = [translation_error(r.poses[k - 1], r.poses[k]) for k in range(1, 6)]
    assert renders[1:] == [1 if h <= TrackPolicy().far_m else 2 for h in hops] and max(hops) > 4, (renders, hops)
    assert np.median(errors) < 0.1 and max(errors) < 0.3, errors
    track.reset()
    assert track.predict(stamps[1], None) is None


def test_a_frame_both_solves_refuse_gets_the_prediction_with_the_cnns_covariance_or_coasting_its_own(tiny):
    ds, render = tiny
    r = ds.rounds[ds.split("test")[0]]
    stamps = np.asarray(r.stamps_ns) / 1e9
    configs = configs_for((304, 256), ds.camera, label_offset_px=0.0)
    cnn_cov = np.diag([1.5 ** 2] * 3 + [np.deg2rad(1.5) ** 2] * 3)
    sky = np.ones((256, 304), np.uint8)                 # nothing to align: both solves refuse
    motion = r.poses[0].inverse() @ r.poses[1]
    outs = {}
    for coast in (False, True):
        track = AlignmentTrack(render, ds.camera, *configs, TrackPolicy(max_gap_s=2.0, coast=coast), splat=render.splat)
        first = track.update(stamps[0], _truth_labels(ds, 0), _nudged(r.poses[0], 1.0, 1.0, 0), cnn_cov)
        assert first.mode == "search"
        cnn = _nudged(r.poses[1], 1.5, 1.0, 1)
        outs[coast] = (first.result.pose @ motion, cnn, track.update(stamps[1], sky, cnn, cnn_cov, motion))
    for coast, mode in ((False, "fallback"), (True, "coast")):
        predicted, cnn, out = outs[coast]
        assert out.mode == mode and not out.result.converged
        # the search started from the track's prediction, not from the CNN's pose 1.5 m off
        assert translation_error(out.result.pose, predicted) < 1e-9
        assert translation_error(out.result.pose, r.poses[1]) < translation_error(cnn, r.poses[1])
    assert outs[False][2].result.covariance is cnn_cov
    assert np.trace(outs[True][2].result.covariance) < np.trace(cnn_cov)      # the prediction's own


def test_the_track_is_kept_against_a_cnn_far_off_only_while_the_cnns_heading_is_the_one_that_is_off(tiny):
    ds, render = tiny
    r = ds.rounds[ds.split("test")[0]]
    stamps = np.asarray(r.stamps_ns) / 1e9
    configs = configs_for((304, 256), ds.camera, label_offset_px=0.0)
    cnn_cov = np.diag([1.5 ** 2] * 3 + [np.deg2rad(1.5) ** 2] * 3)
    motion = r.poses[0].inverse() @ r.poses[1]
    modes = {}
    for degrees in (0.5, 8.0):        # the CNN's pose 10 m off (6.7 of its sigmas), its heading near or far off
        track = AlignmentTrack(render, ds.camera, *configs, TrackPolicy(max_gap_s=2.0), splat=render.splat)
        assert track.update(stamps[0], _truth_labels(ds, 0), _nudged(r.poses[0], 1.0, 1.0, 0), cnn_cov).mode == \
            "search"
        out = track.update(stamps[1], _truth_labels(ds, 1), _nudged(r.poses[1], 10.0, degrees, 1), cnn_cov, motion)
        modes[degrees] = out.mode
        if out.mode == "track":
            assert translation_error(out.result.pose, r.poses[1]) < 0.2
    # a CNN that agrees on the heading but not the place says the track slid (a look-alike): search from it;
    # one whose heading is off is itself what is off (a turn), and the track goes on
    assert modes[0.5] in ("search", "fallback") and modes[8.0] == "track", modes
