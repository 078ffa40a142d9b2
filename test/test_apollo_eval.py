"""`dels3d eval pose-files` against the official ApolloScape toolkit: its own result and ground-truth files
(test/data/apolloscape_eval/, copied from ApolloScapeAuto/dataset-api, see SOURCE.md) give its res.txt."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dels3d_ros.core.datasets.apollo_eval import euler_to_quaternions, score_scenes
from dels3d_ros.core.datasets.format import DatasetError
from dels3d_ros.core.geometry import Pose

pytestmark = pytest.mark.tools

DATA = Path(__file__).parent / "data" / "apolloscape_eval"


def official_res() -> dict[str, tuple[float, float]]:
    rows = (line.split() for line in (DATA / "res.txt").read_text().splitlines())
    return {scene: tuple(float(v) for v in values.split(",")) for scene, values in rows}


def test_the_official_result_files_score_as_the_official_res_txt_to_4_decimals(tmp_path):
    res = subprocess.run([sys.executable, "-m", "dels3d_ros.cli", "eval", "pose-files", "--gt", str(DATA / "Test_gt"),
                          "--est", str(DATA / "Test"), "--res-file", str(tmp_path / "res.txt"), "--json"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    scenes = json.loads(res.stdout.splitlines()[-1])["scenes"]
    expected = official_res()
    assert set(scenes) == {"Road03"}                  # the scene whose both files the toolkit's repository holds
    got = scenes["Road03"]
    assert (round(got["median_translation_m"], 4), round(got["median_rotation_deg"], 4)) == expected["Road03"]
    assert (tmp_path / "res.txt").read_text() == "Road03 0.6506,0.5081\n"
    assert "Road03: 0.6506 0.5081" in res.stdout


def test_the_quaternions_are_those_of_our_euler_convention():
    rpy = np.array([[0.3, -0.2, 2.1], [-1.43, -0.01, -2.56]])
    for angles, q in zip(rpy, euler_to_quaternions(rpy), strict=True):
        ours = Pose.from_euler(*angles, [0, 0, 0]).q            # (x, y, z, w)
        assert abs(abs(np.dot(ours, np.roll(q, -1))) - 1) < 1e-12


def test_a_result_file_missing_an_image_is_refused_with_its_name(tmp_path):
    import shutil
    shutil.copytree(DATA / "Test", tmp_path / "Test")
    f = next((tmp_path / "Test").rglob("Camera 5.txt"))
    f.write_text("".join(f.read_text().splitlines(keepends=True)[1:]))
    with pytest.raises(DatasetError, match="Camera 5.txt: 325 images, ground truth 326"):
        score_scenes(DATA / "Test_gt", tmp_path / "Test")
