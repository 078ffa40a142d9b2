import numpy as np
import pytest
from scipy.spatial.transform import Rotation

torch = pytest.importorskip("torch")

from dels3d_ros.core.evaluation.metrics import nees  # noqa: E402
from dels3d_ros.core.geometry import Pose  # noqa: E402
from dels3d_ros.core.localization.inference import PoseSmoother, StreamPolicy  # noqa: E402
from dels3d_ros.core.models.pose_gru import PoseGRU, PoseGRUConfig  # noqa: E402
from dels3d_ros.core.models.rigid import so3_exp, so3_log  # noqa: E402
from dels3d_ros.core.training.losses import pose_sequence_loss  # noqa: E402
from dels3d_ros.core.weights import WeightsError, save_weights  # noqa: E402


def drive(n=60, rng=None, speed=10.0, dt=0.1, sigma=0.0):
    """A camera driving a gentle curve 300 m from the map origin, optionally with noisy measurements."""
    rng = rng or np.random.default_rng(0)
    truth, measured = [], []
    for k in range(n):
        yaw = 0.3 + 0.01 * k
        p = Pose.from_euler(-np.pi / 2, 0.0, yaw - np.pi / 2, [300 + speed * dt * k, 200 + 0.05 * k * k * dt, 1.5])
        truth.append(p)
        noise = Pose.from_rotation(Pose.identity().rotation, np.zeros(3)) if sigma == 0 else Pose.from_euler(
            *rng.normal(0, np.deg2rad(sigma), 3), rng.normal(0, sigma, 3))
        measured.append(p @ noise)
    return np.arange(n) * dt, truth, measured


def test_so3_exp_and_log_invert_each_other_with_finite_gradients_at_zero():
    w = torch.tensor([[0.0, 0.0, 0.0], [0.3, -0.2, 0.1], [1e-7, 0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    r = so3_exp(w)
    assert torch.allclose(r @ r.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(3, 3, 3), atol=1e-12)
    back = so3_log(r)
    assert torch.allclose(back, w, atol=1e-9)
    back.sum().backward()
    assert torch.all(torch.isfinite(w.grad))


def test_an_untrained_gru_returns_its_measurements_and_streaming_equals_the_whole_sequence(tmp_path):
    stamps, _, measured = drive(rng=np.random.default_rng(1), sigma=0.5)
    torch.manual_seed(0)                      # the weights must not depend on which tests ran before
    net = PoseGRU()
    assert [m.hidden_size for m in net.cells] == [32, 32]                 # the paper's 2 x 32
    save_weights(tmp_path / "zero.safetensors", net.state_dict(), {"config": vars(PoseGRUConfig())})
    out = PoseSmoother(tmp_path / "zero.safetensors").smooth(stamps, measured)
    assert max(np.linalg.norm(p.t - m.t) for (p, _), m in zip(out, measured, strict=True)) < 1e-4
    with torch.no_grad():                                                 # a net that does something
        net.head.weight.normal_(0, 0.3)
    save_weights(tmp_path / "gru.safetensors", net.state_dict(), {"config": vars(PoseGRUConfig())})
    # a random net may wander off its measurements: no jump resets here, this is about carrying the state
    smoother = PoseSmoother(tmp_path / "gru.safetensors", policy=StreamPolicy(max_jump_m=1e6))
    whole = smoother.smooth(stamps, measured)
    streamed = [smoother.update(s, m) for s, m in zip(stamps, measured, strict=True)]
    moved = max(np.linalg.norm(p.t - m.t) for (p, _), m in zip(whole, measured, strict=True))
    assert moved > 0.05
    for (a, cov_a), (b, cov_b, reset) in zip(whole, streamed, strict=True):
        assert np.linalg.norm(a.t - b.t) < 1e-5 and abs(np.dot(a.q, b.q)) > 1 - 1e-10 and not reset
        assert np.allclose(cov_a, cov_b, rtol=1e-5)
        assert np.all(np.linalg.eigvalsh(cov_a) > 0)


def test_a_time_gap_an_out_of_order_stamp_or_a_jump_resets_the_stream(tmp_path):
    save_weights(tmp_path / "gru.safetensors", PoseGRU().state_dict(), {})
    smoother = PoseSmoother(tmp_path / "gru.safetensors", policy=StreamPolicy(max_gap_s=1.0, max_jump_m=15.0))
    stamps, truth, _ = drive(10)
    resets = [smoother.update(s, p)[2] for s, p in zip(stamps, truth, strict=True)]
    assert not any(resets)
    assert smoother.update(stamps[-1] + 5.0, truth[-1])[2]                # 5 s of silence
    assert smoother.update(stamps[-1] + 4.0, truth[-1])[2]                # back in time
    jumped = Pose(truth[-1].q, truth[-1].t + [40.0, 0.0, 0.0])
    assert smoother.update(stamps[-1] + 5.1, jumped)[2]


def test_the_gru_learns_to_smooth_noisy_poses_and_its_variances_fit_its_errors():
    torch.manual_seed(0)
    rng = np.random.default_rng(2)
    net = PoseGRU()
    opt = torch.optim.NAdam(net.parameters(), lr=3e-3)

    def batch(n):
        seqs = [drive(40, rng, speed=rng.uniform(5, 12), sigma=0.8) for _ in range(n)]

        def stack(poses, origin):
            return (torch.tensor(np.stack([[p.rotation.as_matrix() for p in s] for s in poses]), dtype=torch.float32),
                    torch.tensor(np.stack([[p.t for p in s] for s in poses]) - origin, dtype=torch.float32))
        origin = np.array([300.0, 200.0, 1.5])
        mr, mt = stack([s[2] for s in seqs], origin)
        tr, tt = stack([s[1] for s in seqs], origin)
        return mr, mt, torch.full(mt.shape[:2], 0.1), tr, tt

    test = batch(16)
    pool = [batch(8) for _ in range(16)]         # drawn once: making drives took as long as training on them
    for step in range(100):
        mr, mt, dt, tr, tt = pool[step % len(pool)]
        r, t, lv, _ = net(mr, mt, dt)
        loss, _ = pose_sequence_loss(r, t, lv, tr, tt)
        opt.zero_grad()
        loss.backward()
        opt.step()
    mr, mt, dt, tr, tt = test
    with torch.no_grad():
        r, t, lv, _ = net(mr, mt, dt)
    err = (t - tt)[:, 10:].norm(dim=-1).median().item()
    raw = (mt - tt)[:, 10:].norm(dim=-1).median().item()
    assert err < 0.6 * raw, (err, raw)
    # NEES of the translation over the settled frames: 3 is ideal
    e_t = ((tt - t)[..., None, :] @ r).squeeze(-2)[:, 10:]
    nees_t = (e_t ** 2 / torch.exp(lv[:, 10:, :3])).sum(-1).mean().item()
    assert 1.0 < nees_t < 9.0, nees_t


def test_nees_is_three_for_errors_drawn_from_the_covariance():
    rng = np.random.default_rng(3)
    truths = [Pose.from_euler(*rng.uniform(-1, 1, 3), rng.uniform(-9, 9, 3)) for _ in range(4000)]
    cov = np.diag([0.5, 1.0, 2.0, 1e-4, 2e-4, 4e-4])
    ests = [Pose.from_rotation(Rotation.from_rotvec(rng.multivariate_normal(np.zeros(3), cov[3:, 3:])) * g.rotation,
                               g.t + rng.multivariate_normal(np.zeros(3), cov[:3, :3])) for g in truths]
    got = nees(ests, [cov] * len(ests), truths)
    assert got["nees_translation"] == pytest.approx(3.0, rel=0.08)
    assert got["nees_rotation"] == pytest.approx(3.0, rel=0.08)


def test_with_odometry_an_untrained_gru_dead_reckons_and_streaming_a_buffer_equals_the_whole_sequence(tmp_path):
    from dels3d_ros.core.localization.odometry import Odometry, body_twist

    stamps, truth, measured = drive(rng=np.random.default_rng(3), sigma=0.5)
    config = PoseGRUConfig(odometry=True)
    torch.manual_seed(0)
    net = PoseGRU(config)
    save_weights(tmp_path / "zero.safetensors", net.state_dict(), {"config": vars(config)})
    buffer = Odometry()
    for k in range(1, len(truth)):      # noise-free twists, sampled at each frame, as a car's odometer would
        buffer.add(stamps[k], *body_twist(truth[k - 1], truth[k], stamps[k] - stamps[k - 1]))
    motions = [None] + [buffer.motion(a, b) for a, b in zip(stamps[:-1], stamps[1:], strict=True)]
    zero = PoseSmoother(tmp_path / "zero.safetensors")
    assert zero.uses_odometry
    out = zero.smooth(stamps, measured, motions)
    # zero head: the first measurement, then the odometry's motions from it (the measurements' noise gone)
    start = measured[0] @ truth[0].inverse()
    assert max(np.linalg.norm(p.t - (start @ t).t) for (p, _), t in zip(out, truth, strict=True)) < 1e-3
    without = zero.smooth(stamps, measured)                              # no odometry: the measurements
    assert max(np.linalg.norm(p.t - m.t) for (p, _), m in zip(without, measured, strict=True)) < 1e-4
    with torch.no_grad():
        net.head.weight.normal_(0, 0.3)
    save_weights(tmp_path / "gru.safetensors", net.state_dict(), {"config": vars(config)})
    smoother = PoseSmoother(tmp_path / "gru.safetensors", policy=StreamPolicy(max_jump_m=1e6))
    whole = smoother.smooth(stamps, measured, motions)
    streamed = [smoother.update(s, m, buffer) for s, m in zip(stamps, measured, strict=True)]
    for (a, cov_a), (b, cov_b, _) in zip(whole, streamed, strict=True):
        assert np.linalg.norm(a.t - b.t) < 1e-4 and abs(np.dot(a.q, b.q)) > 1 - 1e-9
        assert np.allclose(cov_a, cov_b, rtol=1e-4)


def test_frames_without_odometry_get_the_pose_of_the_gru_made_without_it(tmp_path):
    from dels3d_ros.core.localization.odometry import Odometry, body_twist

    stamps, truth, measured = drive(n=30, rng=np.random.default_rng(4), sigma=0.5)
    torch.manual_seed(0)
    plain = PoseGRU()
    with torch.no_grad():
        plain.head.weight.normal_(0, 0.3)
    save_weights(tmp_path / "plain.safetensors", plain.state_dict(), {"config": vars(PoseGRUConfig())})
    config = PoseGRUConfig(odometry=True)
    save_weights(tmp_path / "odo.safetensors", PoseGRU(config).state_dict(),
                 {"config": vars(config), "without_odometry": "plain.safetensors"})
    policy = StreamPolicy(max_jump_m=1e6)
    smoother, alone = PoseSmoother(tmp_path / "odo.safetensors", policy=policy), \
        PoseSmoother(tmp_path / "plain.safetensors", policy=policy)
    expected = alone.smooth(stamps, measured)
    for (a, _), (b, _) in zip(smoother.smooth(stamps, measured), expected, strict=True):   # no odometry at all
        assert np.allclose(a.t, b.t) and np.allclose(a.q, b.q)
    buffer = Odometry()
    for k in range(1, 15):              # odometry for the first half of the drive only
        buffer.add(stamps[k], *body_twist(truth[k - 1], truth[k], stamps[k] - stamps[k - 1]))
    streamed = [smoother.update(s, m, buffer)[0] for s, m in zip(stamps, measured, strict=True)]
    plain_moved = [np.linalg.norm(p.t - e.t) for p, (e, _) in zip(streamed, expected, strict=True)]
    assert max(plain_moved[1:15]) > 0.05 and max(plain_moved[15:]) < 1e-5
    (tmp_path / "odo.json").write_text('{"config": {"odometry": true}, "without_odometry": "odo.safetensors"}')
    with pytest.raises(WeightsError, match="takes odometry"):
        PoseSmoother(tmp_path / "odo.safetensors")
