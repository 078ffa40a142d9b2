import json
import os
import subprocess
import sys

import pytest
from cli_in_process import dels3d
from safetensors.torch import load_file

torch = pytest.importorskip("torch")

from dels3d_ros.core.models.pose_cnn import PoseCNN, PoseCNNConfig  # noqa: E402
from dels3d_ros.core.weights import WeightsError, load_weights  # noqa: E402

pytestmark = pytest.mark.tools


def train(dataset, out, steps, *options):
    return dels3d("train", "pose-cnn", str(dataset), "--out", str(out), "--steps", str(steps), "--batch-size", "2",
                  "--size", "96x80", "--validate-every", "2", "--threads", "2", "--quiet", *options)


def test_train_pose_cnn_writes_weights_with_a_sidecar_and_resumes(tiny_dataset, tmp_path):
    out = tmp_path / "run"
    first = train(tiny_dataset, out, 4)
    assert first.returncode == 0, first.stderr
    assert json.loads(first.stdout.strip().splitlines()[-1])["steps"] == 4
    again = train(tiny_dataset, out, 6)                       # resumes from the checkpoint, reuses the cache
    assert again.returncode == 0, again.stderr
    assert "rendering the loss points" in first.stderr and "rendering the loss points" not in again.stderr
    net = PoseCNN()
    side = load_weights(net, out / "pose_cnn.safetensors")
    assert side["steps"] == 6 and [h[0] for h in side["history"]] == [2, 4, 6]
    assert side["dataset"] == str(tiny_dataset) and "train pose-cnn" in side["command"]
    assert side["input_size"] == [96, 80]
    assert side["validation_frames"] > 0 and side["validation_projection_loss_px"] > 0
    with pytest.raises(WeightsError, match=r"does not fit PoseCNN: .*shapes \['fc.0.bias \(1024,\) != \(512,\)"):
        load_weights(PoseCNN(PoseCNNConfig(fc_channels=(512, 128))), out / "pose_cnn.safetensors")
    with pytest.raises(WeightsError, match="make train"):
        load_weights(net, tmp_path / "nope.safetensors")


def test_the_correlation_pose_cnn_trains_into_weights_the_corrector_builds_it_from(tiny_dataset, tmp_path):
    from dels3d_ros.core.localization.inference import PoseCorrector
    from dels3d_ros.core.models.pose_cnn_correlation import CorrelationPoseCNN

    res = train(tiny_dataset, tmp_path / "corr", 2, "--architecture", "correlation")
    assert res.returncode == 0, res.stderr
    side = json.loads((tmp_path / "corr" / "pose_cnn_correlation.json").read_text())
    assert side["architecture"] == "correlation" and side["config"]["coarse_radius"] == 4
    assert isinstance(PoseCorrector(tmp_path / "corr" / "pose_cnn_correlation.safetensors").model, CorrelationPoseCNN)
    bad = train(tiny_dataset, tmp_path / "bad", 1, "--architecture", "correlation", "--variant", "posenet")
    assert bad.returncode == 2 and "--architecture regression" in bad.stderr


def test_the_pose_cnn_trains_on_several_towns_at_once_starting_from_given_weights(tiny_dataset, tmp_path):
    import shutil

    first = train(tiny_dataset, tmp_path / "one", 2)
    assert first.returncode == 0, first.stderr
    other = tmp_path / "other-town"
    shutil.copytree(tiny_dataset, other)
    init = tmp_path / "one" / "pose_cnn.safetensors"
    both = dels3d("train", "pose-cnn", str(tiny_dataset), str(other), "--init", str(init), "--lr", "1e-12",
                  "--out", str(tmp_path / "both"), "--steps", "1", "--batch-size", "2", "--size", "96x80",
                  "--threads", "2", "--quiet")
    assert both.returncode == 0, both.stderr
    assert both.stderr.count("rendering the loss points") == 2          # each town's frames cached apart
    one_side = json.loads((tmp_path / "one" / "pose_cnn.json").read_text())
    side = json.loads((tmp_path / "both" / "pose_cnn.json").read_text())
    frames = side["train_frames"] + side["validation_frames"]
    assert frames == 2 * (one_side["train_frames"] + one_side["validation_frames"])
    assert side["dataset"] == f"{tiny_dataset}, {other}" and side["init"].startswith(str(init))
    start, after = load_file(init), load_file(tmp_path / "both" / "pose_cnn.safetensors")
    assert torch.allclose(start["head.weight"], after["head.weight"], atol=1e-7)   # a learning rate of 1e-12
    assert not torch.equal(start["head.weight"], torch.zeros_like(start["head.weight"]))
    narrow = tmp_path / "narrow"
    assert dels3d("train", "pose-gru", str(tiny_dataset), "--variant", "no-cnn", "--simulations", "1", "--length",
                  "10", "--steps", "1", "--out", str(narrow), "--quiet").returncode == 0
    bad = dels3d("train", "pose-cnn", str(tiny_dataset), "--init", str(narrow / "pose_gru_no_cnn.safetensors"),
                 "--out", str(tmp_path / "bad"), "--steps", "1", "--size", "96x80", "--quiet")
    assert bad.returncode == 2 and "--init" in bad.stderr and "does not fit PoseCNN" in bad.stderr


def test_every_localization_model_trains_and_eval_pose_all_prints_table_1(tiny_dataset, tmp_path):
    weights = tmp_path / "weights"
    small = ["--steps", "3", "--validate-every", "3", "--threads", "2", "--quiet"]
    cnn = ["--batch-size", "2", "--size", "96x80"]
    for variant, stem, architecture in (("semantic", "pose_cnn", "regression"),
                                        ("semantic", "pose_cnn_correlation", "correlation"),
                                        ("no-semantic", "pose_cnn_no_semantic", "regression"),
                                        ("posenet", "posenet", "regression")):
        res = dels3d("train", "pose-cnn", str(tiny_dataset), "--variant", variant, "--architecture", architecture,
                     "--out", str(tmp_path / stem), *cnn, *small)
        assert res.returncode == 0, res.stderr
        weights.mkdir(exist_ok=True)
        for ext in (".safetensors", ".json"):
            (weights / (stem + ext)).write_bytes((tmp_path / stem / (stem + ext)).read_bytes())
    for variant, stem, extra in (("cnn", "pose_gru", ["--odometry"]), ("no-cnn", "pose_gru_no_cnn", [])):
        res = dels3d("train", "pose-gru", str(tiny_dataset), "--variant", variant, "--pose-cnn",
                  str(weights / "pose_cnn.safetensors"), "--out", str(tmp_path / stem), "--simulations", "1",
                  "--length", "10", "--batch-size", "2", *extra, *small)
        assert res.returncode == 0, res.stderr
        side = json.loads((tmp_path / stem / f"{stem}.json").read_text())
        assert side["variant"] == variant and side["train_drives"] == 3 and side["validation_drives"] == 6
        assert side["config"]["odometry"] == bool(extra)
        for ext in (".safetensors", ".json"):
            (weights / (stem + ext)).write_bytes((tmp_path / stem / (stem + ext)).read_bytes())
    res = dels3d("eval", "pose", "--dataset", str(tiny_dataset), "--method", "all", "--weights", str(weights),
              "--simulations", "2", "--render-every", "8", "--threads", "2")
    assert res.returncode == 0, res.stderr
    assert "Table 1 on" in res.stdout
    table = json.loads(res.stdout.strip().splitlines()[-1])
    rows = {r["method"]: r for r in table["rows"]}
    assert table["eval"] == "pose" and list(rows)[:3] == ["noisy", "road-prior", "kalman"]
    assert set(rows) == {"noisy", "road-prior", "kalman", "posenet", "cnn_wo_semantic", "cnn_w_semantic",
                         "cnn_w_semantic_it2", "cnn_w_semantic_it3", "cnn_correlation", "cnn_correlation_it2",
                         "rnn_wo_cnn", "cnn_kf", "cnn_rnn", "cnn_rnn_it2", "cnn_rnn_it3"}
    for row in rows.values():
        assert {"median_translation_m", "median_rotation_deg", "median_translation_m_sd",
                "render_pixel_accuracy"} <= set(row)
    assert {"nees_translation", "nees_rotation"} <= set(rows["cnn_rnn"]) and "nees_rotation" in rows["cnn_w_semantic"]
    assert rows["posenet"]["median_translation_m_sd"] == 0.0          # the image alone: no noise to vary with
    missing = dels3d("eval", "pose", "--dataset", str(tiny_dataset), "--method", "cnn_rnn", "--weights",
                  str(tmp_path / "none"), "--simulations", "1", "--no-render")
    assert missing.returncode == 2 and "make train" in missing.stderr


def test_segment_models_train_fine_tune_from_the_image_only_one_and_eval_seg_prints_table_2(tiny_dataset, tmp_path):
    from dels3d_ros.core.weights import SHIPPED_WEIGHTS

    weights = tmp_path / "weights"
    weights.mkdir()
    for stem in ("pose_cnn", "pose_gru", "pose_gru_no_odometry"):  # the localization the pose-rnn prior comes from
        for ext in (".safetensors", ".json"):
            (weights / (stem + ext)).write_bytes((SHIPPED_WEIGHTS / (stem + ext)).read_bytes())
    small = ["--steps", "2", "--validate-every", "2", "--batch-size", "2", "--size", "96x80", "--crop", "48x40",
             "--threads", "2", "--quiet"]
    runs = (("segnet", "none", "segnet"), ("segnet", "pose-rnn", "segnet_pose_rnn"), ("lraspp", None, "lraspp"))
    for model, prior, stem in runs:
        extra = ["--prior", prior, "--init", str(weights / "segnet.safetensors"), "--weights", str(weights),
                 "--simulations", "1"] if prior else []
        res = dels3d("train", model, str(tiny_dataset), "--out", str(tmp_path / stem), *small, *extra)
        assert res.returncode == 0, res.stderr
        side = json.loads((tmp_path / stem / f"{stem}.json").read_text())
        assert side["model"] == model and side["input_size"] == [96, 80]
        assert "mean_iou" in side["validation_scores_percent"]
        for ext in (".safetensors", ".json"):
            (weights / (stem + ext)).write_bytes((tmp_path / stem / (stem + ext)).read_bytes())
    side = json.loads((weights / "segnet_pose_rnn.json").read_text())
    assert side["initialised_from"].endswith("segnet.safetensors") and "prior_gain" in side["fresh_tensors"]
    assert side["frames_source"].startswith("cnn_rnn_it2 ")
    res = dels3d("eval", "seg", "--dataset", str(tiny_dataset), "--weights", str(weights), "--simulations", "2",
              "--every", "4", "--threads", "2")
    assert res.returncode == 0, res.stderr
    assert "Table 2 on" in res.stdout and "segcnn_gt_pose: skipped" in res.stderr
    table = json.loads(res.stdout.strip().splitlines()[-1])
    rows = {r["method"]: r for r in table["rows"]}
    assert table["eval"] == "seg" and list(rows) == ["lraspp", "render_pose_rnn", "segcnn_wo_pose", "segcnn_pose_rnn"]
    for row in rows.values():
        assert {"miou", "pix_acc", "mean_acc", "per_class", "ms_per_frame"} <= set(row)
        assert 0 <= row["miou"] <= 100 and "building" in row["per_class"]
    assert rows["segcnn_pose_rnn"]["simulations"] == 2 and rows["segcnn_wo_pose"]["simulations"] == 1
    assert rows["render_pose_rnn"]["ms_per_frame"] is None and rows["lraspp"]["ms_per_frame"] > 0
    missing = dels3d("train", "segnet", str(tiny_dataset), "--prior", "gt", "--init", str(tmp_path / "none"),
                  "--out", str(tmp_path / "gt"), *small)
    assert missing.returncode == 2 and "--prior none" in missing.stderr


def test_two_torchrun_processes_on_gloo_train_the_weights_one_process_does_with_the_same_global_batch(
        tiny_dataset, tmp_path):
    args = ["train", "pose-gru", str(tiny_dataset), "--variant", "no-cnn", "--simulations", "1", "--length", "10",
            "--batch-size", "4", "--steps", "4", "--validate-every", "2", "--threads", "1", "--quiet"]
    one = dels3d(*args, "--out", str(tmp_path / "one"))
    assert one.returncode == 0, one.stderr
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-port",
                str(29500 + os.getpid() % 1000)]
    two = subprocess.run([*torchrun, "-m", "dels3d_ros.cli", *args, "--out", str(tmp_path / "two")],
                         capture_output=True, text=True, timeout=600, env=env)
    assert two.returncode == 0, two.stderr[-3000:]
    a = load_file(tmp_path / "one" / "pose_gru_no_cnn.safetensors")
    b = load_file(tmp_path / "two" / "pose_gru_no_cnn.safetensors")
    assert a.keys() == b.keys()
    for k in a:        # float16 on disk; the gradients summed in another order
        assert torch.allclose(a[k].float(), b[k].float(), atol=2e-3), (k, (a[k].float() - b[k].float()).abs().max())
    assert json.loads((tmp_path / "two" / "pose_gru_no_cnn.json").read_text())["steps"] == 4


def test_calibrating_the_gru_on_a_town_makes_its_nees_there_three_without_moving_a_pose(tiny_dataset, tmp_path):
    import shutil

    from dels3d_ros.core.weights import SHIPPED_WEIGHTS

    weights = tmp_path / "weights"
    shutil.copytree(SHIPPED_WEIGHTS, weights)
    ev = ["eval", "pose", "--dataset", str(tiny_dataset), "--method", "cnn_rnn_it2", "--weights", str(weights),
          "--no-render", "--simulations", "1", "--threads", "1", "--json"]
    before = json.loads(dels3d(*ev).stdout.strip().splitlines()[-1])
    cal = dels3d("train", "calibrate", str(tiny_dataset), "--weights", str(weights), "--simulations", "1",
                 "--threads", "1")
    assert cal.returncode == 0, cal.stderr
    old = json.loads((SHIPPED_WEIGHTS / "pose_gru.json").read_text()).get("variance_scale", {}).get("rotation", 1)
    scale = json.loads((weights / "pose_gru.json").read_text())["variance_scale"]
    assert scale["rotation"] == pytest.approx(old * before["nees_rotation"] / 3, rel=1e-3)
    after = json.loads(dels3d(*ev).stdout.strip().splitlines()[-1])
    # about 3: each drive's first frame is the GRU without odometry's (its variances are not scaled)
    for key in ("nees_translation", "nees_rotation"):
        assert 2.4 < after[key] < 3.6 and abs(after[key] - 3) < abs(before[key] - 3), (before[key], after[key])
    assert after["median_translation_m"] == before["median_translation_m"]
    side = json.loads((weights / "pose_gru.json").read_text())
    side["variance_scale"] = {"rotation": -1}
    (weights / "pose_gru.json").write_text(json.dumps(side))
    bad = dels3d(*ev)
    assert bad.returncode != 0 and "variance_scale" in bad.stderr
