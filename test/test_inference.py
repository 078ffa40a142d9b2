import numpy as np
import pytest

torch = pytest.importorskip("torch")

from dels3d_ros.core.geometry import Pose  # noqa: E402
from dels3d_ros.core.localization.inference import PoseCorrector, covariance_in_map  # noqa: E402
from dels3d_ros.core.models.pose_cnn import PoseCNN, PoseCNNConfig  # noqa: E402
from dels3d_ros.core.models.pose_cnn_correlation import CorrelationPoseCNN, CorrelationPoseCNNConfig  # noqa: E402
from dels3d_ros.core.models.rigid import apply_correction  # noqa: E402
from dels3d_ros.core.weights import WeightsError, compact_state, load_weights, save_weights  # noqa: E402

SMALL = PoseCNNConfig(stage_channels=(8, 8, 16, 16, 16), fc_channels=(32, 16))


def test_the_served_correction_is_the_trained_one_composed_in_float64(tmp_path):
    torch.manual_seed(0)
    net = PoseCNN(SMALL)
    with torch.no_grad():
        net.head.weight.normal_(0, 0.05)
        net.head.bias.copy_(torch.tensor([0.02, -0.01, 0.03, 0.0, 0.4, -0.2, 1.1]))
    save_weights(tmp_path / "cnn.safetensors", net.state_dict(), {"config": vars(SMALL), "input_size": [96, 80]})
    corrector = PoseCorrector(tmp_path / "cnn.safetensors", threads=1)
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (512, 608, 3), dtype=np.uint8)            # full size: the corrector resizes
    labels = rng.integers(0, 30, (256, 304), dtype=np.uint8)
    coarse = Pose.from_euler(0.1, -0.05, 2.0, [412.3, -87.6, 1.7])
    served = corrector.correct([image], [labels], [coarse])[0]
    with torch.no_grad():
        out = net.eval()(*corrector.preprocess([image], [labels]))
    r, t = apply_correction(torch.tensor(coarse.rotation.as_matrix()[None]), torch.tensor(coarse.t[None]),
                            out.double())
    assert np.allclose(served.rotation.as_matrix(), r[0].numpy(), atol=1e-6)
    assert np.allclose(served.t, t[0].numpy(), atol=1e-5)
    assert np.linalg.norm(served.t - coarse.t) > 0.5                        # the correction did act
    calls = []

    def render(pose):
        calls.append(pose)
        return labels
    twice = corrector.refine(image, labels, coarse, render, iterations=3)
    assert len(calls) == 2 and np.linalg.norm(calls[0].t - served.t) < 1e-9
    assert np.linalg.norm(twice.t - served.t) > 0.5


def test_weights_that_do_not_fit_name_the_tensors_and_a_missing_file_says_how_to_make_it(tmp_path):
    save_weights(tmp_path / "cnn.safetensors", PoseCNN(SMALL).state_dict(), {"input_size": [96, 80]})
    with pytest.raises(WeightsError, match=r"does not fit PoseCNN: .*shapes \['fc.0.bias \(32,\) != \(1024,\)"):
        PoseCorrector(tmp_path / "cnn.safetensors")                        # the sidecar has no config: defaults
    with pytest.raises(WeightsError, match="make train"):
        PoseCorrector(tmp_path / "absent.safetensors")
    (tmp_path / "cnn.json").write_text('{"architecture": "transformer"}')
    with pytest.raises(WeightsError, match="unknown pose CNN architecture 'transformer'"):
        PoseCorrector(tmp_path / "cnn.safetensors")
    (tmp_path / "bad.json").write_text("{")
    (tmp_path / "bad.safetensors").write_bytes(b"x")
    with pytest.raises(WeightsError, match="not JSON"):
        PoseCorrector(tmp_path / "bad.safetensors")


def test_a_sidecar_naming_the_correlation_architecture_builds_that_network(tmp_path):
    config = CorrelationPoseCNNConfig(encoder_channels=(4, 8, 8), decoder_channels=8, head_channels=(8, 8),
                                      fc_channels=(16,))
    torch.manual_seed(0)
    net = CorrelationPoseCNN(config)
    with torch.no_grad():
        net.head.bias.copy_(torch.tensor([0.0, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0]))
    save_weights(tmp_path / "cnn.safetensors", net.state_dict(),
                 {"architecture": "correlation", "config": vars(config), "input_size": [96, 80]})
    corrector = PoseCorrector(tmp_path / "cnn.safetensors", threads=1)
    assert isinstance(corrector.model, CorrelationPoseCNN)
    rng = np.random.default_rng(0)
    coarse = Pose.from_euler(0.0, 0.0, 0.0, [10.0, 0.0, 0.0])
    moved = corrector.correct([rng.integers(0, 255, (80, 96, 3), dtype=np.uint8)],
                              [rng.integers(0, 30, (80, 96), dtype=np.uint8)], [coarse])[0]
    assert np.allclose(moved.t, [10.3, 0.0, 0.0], atol=1e-4)


def test_covariances_turn_with_the_pose_into_the_map_axes():
    pose = Pose.from_euler(0.0, 0.0, np.pi / 2, [0, 0, 0])                # x of the pose = y of the map
    cov = covariance_in_map(pose, np.log([4.0, 1.0, 1.0, 1e-4, 1e-4, 1e-4]))
    assert cov[1, 1] == pytest.approx(4.0) and cov[0, 0] == pytest.approx(1.0) and cov[3, 3] == pytest.approx(1e-4)


def test_the_cnn_covariance_from_its_residuals_matches_independent_errors_and_restarts_on_a_gap():
    from scipy.spatial.transform import Rotation

    from dels3d_ros.core.localization.inference import CORRELATED_ERROR_INFLATION, ResidualCovariance

    rng = np.random.default_rng(5)
    est = ResidualCovariance(window=400)
    sigma_t, sigma_r = 0.3, 0.01
    for k in range(400):
        truth = Pose.from_euler(0.0, 0.0, 0.002 * k, [2.0 * k, 0.1 * k, 1.5])
        noisy = Pose.from_rotation(Rotation.from_rotvec(rng.normal(0, sigma_r, 3)) * truth.rotation,
                                   truth.t + rng.normal(0, sigma_t, 3))
        cov, reset = est.update(0.25 * k, noisy)
        assert not reset
    assert np.allclose(np.sqrt(np.diag(cov)[:3]), sigma_t, rtol=0.15)
    assert np.allclose(np.sqrt(np.diag(cov)[3:]), sigma_r, rtol=0.15)
    cov, reset = est.update(0.25 * 400 + 5.0, noisy)                       # 5 s later: the prior again
    assert reset and cov[0, 0] == pytest.approx(est.prior_sigma_m ** 2)
    # after two passes the CNN's errors are correlated: its covariance is inflated by what the train split showed
    inflated = ResidualCovariance.for_passes(2)
    t_gain, r_gain = CORRELATED_ERROR_INFLATION[2]
    assert r_gain > t_gain > 1.0 and inflated.inflation == (t_gain, r_gain)
    assert np.allclose(np.diag(inflated.update(0.0, noisy)[0]), np.diag(est.update(0.0, noisy)[0]) *
                       np.repeat([t_gain, r_gain], 3))


def test_shipped_weights_keep_big_matrices_as_int8_and_load_back_within_their_rounding(tmp_path):
    torch.manual_seed(0)
    net = PoseCNN(SMALL)
    state = net.state_dict()
    compact = compact_state(state, int8_from=1000)
    big = [k for k, v in state.items() if v.dim() == 2 and v.numel() >= 1000]
    assert big == ["fc.0.weight"] and compact["fc.0.weight"].dtype == torch.int8
    assert compact["fc.0.bias"].dtype == torch.float16 and compact["stages.0.0.weight"].dtype == torch.float16
    save_weights(tmp_path / "cnn.safetensors", compact, {"config": vars(SMALL)})
    fresh = PoseCNN(SMALL)
    load_weights(fresh, tmp_path / "cnn.safetensors")
    loaded = fresh.state_dict()
    w = state["fc.0.weight"]
    step = w.abs().amax(1, keepdim=True) / 127          # one int8 step per row (its scale is float16: +6 %)
    assert ((loaded["fc.0.weight"] - w).abs() <= 0.6 * step).all()
    assert torch.equal(loaded["stages.0.1.num_batches_tracked"], state["stages.0.1.num_batches_tracked"])


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks a machine without CUDA")
def test_device_auto_is_the_cpu_here_and_a_device_that_is_not_there_is_a_clear_error(tmp_path):
    from dels3d_ros.core.devices import resolve_device

    assert resolve_device("auto") == torch.device("cpu") and resolve_device("CPU") == torch.device("cpu")
    for name, why in (("cuda", "sees no CUDA device"), ("cuda:1", "sees no CUDA device"), ("tpu", "not a device"),
                      ("mps", "not a device this package runs on")):
        with pytest.raises(ValueError, match=why):
            resolve_device(name)
    save_weights(tmp_path / "cnn.safetensors", PoseCNN(SMALL).state_dict(), {"config": vars(SMALL)})
    with pytest.raises(ValueError, match="device 'cuda': torch .* sees no CUDA device"):
        PoseCorrector(tmp_path / "cnn.safetensors", device="cuda")
    assert PoseCorrector(tmp_path / "cnn.safetensors", device="auto").device.type == "cpu"
