"""`dels3d train chain` and `--weights`: a user's drive, recorded as a car records it, imported, the whole chain
trained on it into one folder, and the graph run on that folder."""

import json
import subprocess
import sys

import pytest

from dels3d_ros.core.datasets.format import Dataset

pytestmark = pytest.mark.graph

CHAIN_FILES = ("pose_cnn", "pose_gru", "pose_gru_no_odometry", "segnet", "segnet_pose_rnn")


def dels3d(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "dels3d_ros.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def test_the_dry_run_prints_each_command_with_its_time_and_runs_none(tiny_dataset, tmp_path):
    run = dels3d("train", "chain", "--dataset", tiny_dataset, "--out", tmp_path / "w", "--dry-run")
    assert run.returncode == 0, run.stderr
    steps = [line for line in run.stdout.splitlines() if line.startswith("[")]
    assert len(steps) == 10 and steps[0].startswith("[1/10] the pose CNN (~")
    assert "not held out: give --calibrate-on" in run.stdout, "the calibration on the test rounds is said"
    assert f"dels3d train pose-cnn {tiny_dataset} --out {tmp_path}/w.work/pose_cnn --steps 12000" in run.stdout
    assert not (tmp_path / "w").exists() and not (tmp_path / "w.work").exists()
    bad = dels3d("train", "chain", "--dataset", tiny_dataset, "--calibrate-on", tmp_path / "nowhere", "--out",
                 tmp_path / "w")
    assert bad.returncode == 2 and f"--calibrate-on: {tmp_path}/nowhere/dataset.yaml: missing" in bad.stderr
    assert not (tmp_path / "w.work").exists(), "nothing is written before the inputs are checked"


def test_a_car_drive_imported_trains_the_whole_chain_and_the_graph_refines_every_frame_on_it(tiny_dataset, tmp_path):
    tiny = Dataset.load(tiny_dataset)
    data, bag = tmp_path / "mycar", tmp_path / "drive"
    # one of the town's drives recorded as a car records it, without 2D labels: the map labels it
    run = dels3d("bag", "export", tiny_dataset, "--round", tiny.split("train")[0], "--out", bag, "--car")
    assert run.returncode == 0, run.stderr
    run = dels3d("import", "bag", bag, "--out", data, "--map", tiny.map_path, "--labels-from-map")
    assert run.returncode == 0, run.stderr

    weights = tmp_path / "weights"
    chain = ("train", "chain", "--dataset", data, "--out", weights, "--calibrate-on", tiny_dataset, "--steps-scale",
             "0.002", "--no-tables", "--device", "cpu", "--threads", "1")     # a core left to the suite's other tests
    run = dels3d(*chain)
    assert run.returncode == 0, run.stderr[-3000:]
    for stem in CHAIN_FILES:
        side = json.loads((weights / f"{stem}.json").read_text())
        assert side["dataset"] == str(data), stem
        assert side["command"].startswith("dels3d train ") and "chain" not in side["command"], "the step's command"
    assert json.loads((weights / "pose_gru.json").read_text())["variance_scale"]["calibrated_on"] == [str(tiny_dataset)]
    again = dels3d(*chain)
    assert again.returncode == 0 and again.stderr.count("done before") == 8, "a rerun resumes, it does not retrain"

    # the town's test drive, as the car records it, through the graph on those weights
    demo = dels3d("demo", "--dataset", tiny_dataset, "--car", "--weights", weights, "--bags", tmp_path / "bags",
                  "--out", tmp_path / "demo", "--settle", "3", "--rate", "0", "--json")   # lockstep, no pacing
    assert demo.returncode == 0, demo.stdout[-3000:] + demo.stderr[-3000:]
    figures = json.loads(demo.stdout.strip().splitlines()[-1])
    assert figures["frames_with_refined"] == figures["frames"] == len(tiny.rounds[tiny.split("test")[0]].frames)
