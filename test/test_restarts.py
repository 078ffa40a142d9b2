"""Each node of the whole graph SIGKILLed mid-drive and restarted by the stack (`dels3d eval restarts` on a tiny
SynthTown drive, a town the weights never saw): the graph recovers and the recording holds what it counted."""

import json
from pathlib import Path

import pytest
from node_process import run_cli

from dels3d_ros.cli.eval_restarts import lost_once_matched

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parents[1]


def test_each_node_killed_mid_drive_is_restarted_and_the_graph_recovers_with_the_recording_whole(tiny_dataset,
                                                                                                 tmp_path):
    run = run_cli(["eval", "restarts", "--dataset", str(tiny_dataset), "--bags", str(tmp_path / "bags"),
                   "--recovered-after", "3", "--json"], 400, cwd=ROOT)
    # shown by pytest on a failure, whole (an assertion message is cut): the stack's and the nodes' logs
    print(run.stdout[-4000:], run.stderr[-12000:])
    last = run.stdout.strip().splitlines()[-1] if run.stdout.strip() else ""
    assert last.startswith("{"), run.stdout[-2000:] + run.stderr[-6000:]
    out = json.loads(last)
    assert run.returncode == 0, (out, run.stderr[-4000:])
    assert list(out["restarts"]) == ["map_server", "renderer", "pose_cnn", "pose_gru", "segmenter"]
    assert out["all_recovered"], out["restarts"]
    # a node that held frames when it died costs frames: the kills happened (map_server's death costs none,
    # the renderer holds its tiles)
    assert out["restarts"]["pose_cnn"]["frames_lost_pose"] > 0, out["restarts"]
    assert out["restarts"]["segmenter"]["frames_lost_seg"] > 0, out["restarts"]
    rec = out["recording"]
    # what the recorder counted is what it wrote; it may lack the first poses of a restarted pose_gru (they
    # reached the player before the recorder had matched the new publisher: volatile topics, as ROS defaults),
    # nothing once it has
    assert rec["matches"] and rec["refined_received_by_player"] > 20, rec
    assert rec["refined_lost_once_matched"] == 0 and rec["refined_missing"] < rec["refined_received_by_player"] / 2, rec


def test_a_pose_missing_from_the_recording_counts_as_lost_only_once_the_recorder_had_the_publisher():
    sent = list(range(10))
    restart_at = [5]                          # pose_gru killed before sent[5]: stamps 5, 6 precede the re-match
    received = set(range(10)) - {4}           # the player missed 4 (the old pose_gru died with it)
    recorded = {0, 1, 3, 7, 8, 9}
    assert lost_once_matched(sent, received, recorded, restart_at) == [2]
    assert lost_once_matched(sent, received, recorded | {2}, restart_at) == []
    assert lost_once_matched(sent, received, (recorded | {2}) - {8}, restart_at) == [8]
    assert lost_once_matched(sent, received, recorded | {2}, []) == [5, 6]
