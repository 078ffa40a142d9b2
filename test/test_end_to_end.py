"""The whole graph end to end: `dels3d demo` replays a tiny SynthTown drive (a town the weights never saw)
through map_server, renderer, pose_cnn, pose_gru and segmenter as real processes over real DDS, records
their outputs and reports; the planner example listens beside it; evo reads the recording. The demo is the one
the docs' quick start runs, as it is written there, from a folder of the user's."""

import json
import re
import shlex
import shutil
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
from node_process import NodeProcess, alive, run_cli, wait_until
from rosbags.rosbag2 import Reader
from test_docs import quick_start

from dels3d_ros.core.datasets.format import Dataset
from dels3d_ros.core.evaluation.drive_report import RECORDED_TOPICS, DriveRecording
from dels3d_ros.launch.processes import stop
from dels3d_ros.nodes.recorder import interface_msg_dirs
from dels3d_ros.nodes.viewer import DEFAULT_TOPICS

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parents[1]
# what the demo's graph publishes of the viewer's topics, and the label maps colourised. Not /tf_static: SynthTown's
# GPS/IMU poses are the camera's, no mounting goes out (test_viewer sends one)
VIEWED = [t for t in DEFAULT_TOPICS if t != "/tf_static"] + [
    "/dels3d/render/coarse/color", "/dels3d/render/refined/color"]


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """Where the demos of this module export the drive bag (once)."""
    return tmp_path_factory.mktemp("bags")


FOXGLOVE_CLIENT = ROOT / "test/foxglove_client"


def start_foxglove_client(viewer: NodeProcess, topics: list[str]) -> subprocess.Popen | None:
    """test/foxglove_client/client.mjs (Foxglove's own client libraries) on the viewer, or None without Node or
    the packages `make setup` installs."""
    if shutil.which("node") is None or not (FOXGLOVE_CLIENT / "node_modules").is_dir():
        return None
    assert viewer.wait_for("serving on ws://"), viewer.output
    port = int(re.search(r"serving on ws://[\d.]+:(\d+)", viewer.output).group(1))
    return subprocess.Popen(["node", str(FOXGLOVE_CLIENT / "client.mjs"), f"ws://127.0.0.1:{port}", "300", *topics],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


@pytest.fixture(scope="module")
def demo(tiny_dataset, tmp_path_factory):
    folder = tmp_path_factory.mktemp("user")
    command = next(line for block in quick_start(folder, tiny_dataset) for line in block.splitlines()
                   if line.startswith("dels3d demo"))
    args = [*shlex.split(command)[1:], "--json"]
    out = folder / args[args.index("--out") + 1]
    lines: list[str] = []
    planner = subprocess.Popen([sys.executable, str(ROOT / "examples/planner_client.py")], cwd=ROOT, text=True,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    threading.Thread(target=lambda: lines.extend(planner.stdout), daemon=True).start()
    # the live view beside it, as a user opens it: `dels3d view` and a Foxglove client on it
    viewer = NodeProcess("viewer", {"port": 0})
    client = start_foxglove_client(viewer, VIEWED)
    try:
        assert wait_until(lambda: any("listening" in line for line in lines), 30), lines
        run = run_cli(args, 300, cwd=folder)
        if client is not None:
            try:
                client.wait(10)         # it ends once it has decoded every topic; else it says what it got
            except subprocess.TimeoutExpired:
                client.terminate()
            viewed = json.loads(client.communicate(timeout=10)[0].strip().splitlines()[-1])
            viewed["viewer_log"] = viewer.output[-3000:]
        else:
            viewed = None
    finally:
        stop(planner, 30.0)     # SIGINT, SIGKILL after 30 s: a stuck planner must not hide the failure above
        stop(viewer.p)
        if client is not None:
            client.kill()
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-4000:]
    figures = json.loads(run.stdout.strip().splitlines()[-1])
    summary = json.loads(next(line for line in lines if '"planner_client"' in line))
    # shown by pytest when a test of this module fails: the nodes' logs, and their /diagnostics if outputs are missing
    print(run.stdout[-6000:], run.stderr[-6000:])
    return Dataset.load(tiny_dataset), out, figures, summary, viewed


def test_every_frame_gets_a_refined_pose_and_a_segmentation_with_its_stamp_closer_than_the_noise(demo):
    ds, out, figures, *_ = demo
    stamps = set(ds.rounds[ds.split("test")[0]].stamps_ns)
    rec = DriveRecording.read(out / "recording", interface_msg_dirs())
    missing = {key: len(stamps - set(got)) for key, got in (("refined", rec.poses["refined"]),
                                                            ("segmentation", rec.segmentation),
                                                            ("coarse", rec.maps["coarse"]),
                                                            ("refined_map", rec.maps["refined"]))}
    assert not any(missing.values()), (missing, figures)
    assert figures["frames_with_refined"] == figures["frames_with_segmentation"] == len(stamps), figures
    assert figures["replay"] == "lockstep", figures         # the demo's default: each frame once the last answered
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
    ds, _, figures, summary, _ = demo
    frames = len(ds.rounds[ds.split("test")[0]].frames)
    # the demo's warm-up frames are none: the drive's own frames, each once
    assert summary["received"] == summary["unique_stamps"] == frames, summary
    assert 0 <= summary["flagged"] <= frames


def test_a_foxglove_client_parses_every_schema_and_decodes_every_topic_of_the_live_view(demo):
    *_, viewed = demo
    if viewed is None:
        pytest.skip("no Node.js or no test/foxglove_client/node_modules (make setup installs them with npm)")
    assert not viewed["schema_errors"] and not viewed["decode_errors"] and not viewed["unadvertised"], viewed
    assert set(VIEWED) - set(viewed["decoded"]) == set(), (viewed["decoded"].keys(), viewed["viewer_log"])
    camera = viewed["decoded"]["/camera/image_raw"]
    assert camera["width"] > 0 and camera["encoding"] in ("rgb8", "bgr8"), camera
    assert viewed["decoded"]["/dels3d/render/refined/color"]["encoding"] == "rgb8", viewed
    assert viewed["decoded"]["/dels3d/pose/refined"]["frame_id"] == "map", viewed
    # the subprotocol Foxglove's client libraries offer alone (older apps do): refused, as the README says
    assert viewed["legacy_subprotocol"] == 400, viewed


def test_the_report_reads_as_a_page_with_labelled_figures_turns_classes_and_every_image(demo):
    from headless_browser import chromium, evaluate_in_page

    _, out, figures, *_ = demo
    # the figures behind the page's new sections
    assert figures["turning_frames"] + figures["straight_frames"] == figures["frames_with_refined"], figures
    assert figures["refined_rotation_deg_straight_median"] <= figures["refined_rotation_deg_straight_max"], figures
    assert 0 <= figures["refined_outside_2sigma_rotation"] <= figures["frames_with_refined"], figures
    with_prior, alone = figures["segmentation_per_class_iou"], figures["segmentation_per_class_iou_without_prior"]
    assert "car-lane" in with_prior and set(with_prior) == set(alone), figures
    assert figures["segmentation_miou_without_prior"] < figures["segmentation_miou"], figures
    if chromium() is None:
        pytest.skip("no chromium (make setup installs Debian's) to render the report in")
    page = evaluate_in_page(out / "report.html", """({
        images: Array.from(document.images).map(i => [i.getAttribute('src'), i.complete && i.naturalWidth > 0]),
        headers: Array.from(document.querySelectorAll('th')).map(t => t.textContent),
        cells: Array.from(document.querySelectorAll('td')).map(t => t.textContent),
        captions: document.querySelectorAll('figcaption').length})""")
    assert page["images"] and all(ok for _, ok in page["images"]), page["images"]
    assert {"paper (Zpark)", "target", "unit", "IoU with the prior (%)", "p95"} <= set(page["headers"]), page
    assert "refined (CNN + GRU): translation error, median" in page["cells"] and "car-lane" in page["cells"], page
    assert str(figures["refined_translation_m"]) in page["cells"], page
    assert page["captions"] == len(page["images"]), page


def test_evo_reads_the_recording_and_its_ape_is_our_translation_error(demo, tmp_path):
    _, out, figures, *_ = demo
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
    ended = stopped.strip().split(": ", 1)[1].split(", ")
    assert len(ended) == 6 and all(how.endswith(" exit 0 after SIGINT") for how in ended), stopped   # none forced
