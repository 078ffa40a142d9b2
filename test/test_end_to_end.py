"""The whole graph end to end: `dels3d demo` replays a tiny SynthTown drive (a town the weights never saw)
through map_server, renderer, pose_cnn, pose_gru and segmenter as real processes over real DDS, records
their outputs and reports; the planner example listens beside it; evo reads the recording."""

import json
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from evo import main_ape
from evo.core import metrics, sync
from evo.tools import file_interface
from mcap_ros2.reader import read_ros2_messages
from node_process import alive, run_cli, wait_until
from rosbags.rosbag2 import Reader

from dels3d_ros.cli.processes import stop
from dels3d_ros.core.datasets.format import Dataset
from dels3d_ros.core.drive_report import RECORDED_TOPICS, DriveRecording
from dels3d_ros.nodes.recorder import interface_msg_dirs

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """Where the demos of this module export the drive bag (once)."""
    return tmp_path_factory.mktemp("bags")


@pytest.fixture(scope="module")
def demo(tiny_dataset, bags, tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    lines: list[str] = []
    planner = subprocess.Popen([sys.executable, str(ROOT / "examples/planner_client.py")], cwd=ROOT, text=True,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    threading.Thread(target=lambda: lines.extend(planner.stdout), daemon=True).start()
    try:
        assert wait_until(lambda: any("listening" in line for line in lines), 30), lines
        run = run_cli(["demo", "--dataset", str(tiny_dataset), "--out", str(out), "--bags", str(bags), "--json"],
                      300, cwd=ROOT)
    finally:
        stop(planner, 30.0)     # SIGINT, SIGKILL after 30 s: a stuck planner must not hide the failure above
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-4000:]
    figures = json.loads(run.stdout.strip().splitlines()[-1])
    summary = json.loads(next(line for line in lines if '"planner_client"' in line))
    # shown by pytest when a test of this module fails: the nodes' logs, and their /diagnostics if outputs are missing
    print(run.stdout[-6000:], run.stderr[-6000:])
    return Dataset.load(tiny_dataset), out, figures, summary


def test_every_frame_gets_a_refined_pose_and_a_segmentation_with_its_stamp_closer_than_the_noise(demo):
    ds, out, figures, _ = demo
    stamps = set(ds.rounds[ds.split("test")[0]].stamps_ns)
    rec = DriveRecording.read(out / "recording", interface_msg_dirs())
    missing = {key: len(stamps - set(got)) for key, got in (("refined", rec.poses["refined"]),
                                                            ("segmentation", rec.segmentation),
                                                            ("coarse", rec.maps["coarse"]),
                                                            ("refined_map", rec.maps["refined"]))}
    assert not any(missing.values()), (missing, figures)
    assert figures["frames_with_refined"] == figures["frames_with_segmentation"] == len(stamps), figures
    assert figures["refined_translation_m"] < figures["noisy_translation_m"], figures
    assert figures["refined_rotation_deg"] < figures["noisy_rotation_deg"], figures
    # the label map at the refined pose is the better prior, and the segmentation is better than chance
    assert figures["render_refined_pixel_accuracy"] > figures["render_coarse_pixel_accuracy"], figures
    assert figures["segmentation_miou"] > 20, figures
    assert all(rec.segmentation[s].shape == (256, 304) for s in stamps)
    for name in ("report.html", "trajectory.png", "errors.png", "frames.png"):
        assert (out / name).stat().st_size > 1000, name
    # the MCAP file reads back with the mcap library too, every topic of the demo in it
    topics = {m.channel.topic for m in read_ros2_messages(str(next((out / "recording").glob("*.mcap"))))}
    assert topics == set(RECORDED_TOPICS)


def test_the_planner_example_receives_every_refined_pose(demo):
    ds, _, figures, summary = demo
    frames = len(ds.rounds[ds.split("test")[0]].frames)
    # the demo's warm-up frames are none: the drive's own frames, each once
    assert summary["received"] == summary["unique_stamps"] == frames, summary
    assert 0 <= summary["flagged"] <= frames


def test_evo_reads_the_recording_and_its_ape_is_our_translation_error(demo, tmp_path):
    _, out, figures, _ = demo
    with Reader(out / "recording") as reader:
        truth = file_interface.read_bag_trajectory(reader, "/ground_truth/pose")
        refined = file_interface.read_bag_trajectory(reader, "/dels3d/pose/refined")
    truth, refined = sync.associate_trajectories(truth, refined, max_diff=1e-3)
    ape = main_ape.ape(truth, refined, pose_relation=metrics.PoseRelation.translation_part, align=False)
    assert refined.num_poses == figures["frames_with_refined"]
    assert ape.stats["median"] == pytest.approx(figures["refined_translation_m"], abs=1e-3)
    # and `dels3d export tum` writes the same trajectory in the TUM format
    tum = tmp_path / "refined.tum"
    subprocess.run([sys.executable, "-m", "dels3d_ros.cli", "export", "tum", str(out / "recording"),
                    "--topic", "/dels3d/pose/refined", "--out", str(tum)], check=True, timeout=60, cwd=ROOT)
    rows = np.loadtxt(tum)
    assert rows.shape == (refined.num_poses, 8)
    np.testing.assert_allclose(rows[:, 1:4], refined.positions_xyz, atol=1e-9)


def test_a_demo_stopped_mid_drive_leaves_no_process_behind(tiny_dataset, bags, tmp_path):
    import psutil

    # SIGTERM to the demo alone, as `timeout` or systemd sends it; SIGINT ignored, as a script's `&` starts it
    proc = subprocess.Popen([sys.executable, "-m", "dels3d_ros.cli", "demo", "--dataset", str(tiny_dataset), "--out",
                             str(tmp_path / "demo"), "--bags", str(bags)], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True).start()
    try:
        assert wait_until(lambda: any("is true: starting" in line for line in lines), 120), "".join(lines)
        children = psutil.Process(proc.pid).children(recursive=True)
        assert len(children) >= 7, children        # five nodes, the recorder and the replay
        proc.send_signal(signal.SIGTERM)
        assert wait_until(lambda: not alive(children), 10), [c.cmdline() for c in alive(children)]
        assert proc.wait(10) != 0
    finally:
        proc.kill()
    stopped = next(line for line in lines if line.startswith("[stack] stopped in "))
    assert float(stopped.split()[3]) <= 5.0, stopped
