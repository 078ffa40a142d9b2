import json

import numpy as np
import pytest

from dels3d_ros.core.datasets.format import Dataset
from dels3d_ros.core.evaluation.protocol import RenderAccuracy, RenderScores, evaluate_poses
from dels3d_ros.core.labels import DEFAULT_TABLE
from dels3d_ros.core.map.semantic_map import SemanticMap

pytestmark = pytest.mark.tools

SKY, ROAD, POLE, CAR = (DEFAULT_TABLE.by_name(n).id for n in ("sky", "car-lane", "light-pole", "car"))


def test_render_scores_leave_sky_and_movers_out_and_count_holes_as_wrong():
    truth = np.array([[SKY, SKY, CAR, ROAD, ROAD, ROAD, POLE, POLE]], np.uint8)
    render = np.array([[ROAD, 0, ROAD, ROAD, ROAD, 0, ROAD, POLE]], np.uint8)
    scores = RenderScores()
    scores.add(render, truth)
    assert scores.pixels == 5                                    # 3 road + 2 pole; sky and the car are out
    assert scores.coverage == pytest.approx(4 / 5) and scores.pixel_accuracy == pytest.approx(3 / 5)
    assert scores.accuracy_where_rendered == pytest.approx(3 / 4)
    per = scores.per_class()
    assert set(per) == {"car-lane", "light-pole"}
    assert per["car-lane"] == {"share": 0.6, "coverage": pytest.approx(2 / 3, abs=1e-4), "accuracy_where_rendered": 1.0}
    assert per["light-pole"]["accuracy_where_rendered"] == 0.5
    with pytest.raises(ValueError, match="differ in size"):
        scores.add(render[:, :4], truth)


def test_label_maps_rendered_at_the_truth_beat_those_at_noisy_poses(tiny_dataset):
    ds = Dataset.load(tiny_dataset)
    names = ds.split("test")
    rounds = [ds.rounds[n] for n in names]
    render = RenderAccuracy(ds, names, SemanticMap.load(ds.map_path), every=3)
    try:
        at_truth = render([p for r in rounds for p in r.poses])
        noisy = evaluate_poses(rounds, lambda r, noisy: noisy, simulations=2, seed=0, render=render)
        exact = evaluate_poses(rounds, lambda r, noisy: r.poses, simulations=2, seed=0, render=render)
    finally:
        render.release()
    assert exact["median_translation_m"] == 0.0 and exact["render_pixel_accuracy"] == pytest.approx(at_truth)
    assert at_truth > 0.6 and at_truth > noisy["render_pixel_accuracy"] + 0.2
    assert 2.0 < noisy["median_translation_m"] < 6.0 and noisy["render_pixel_accuracy_sd"] >= 0


def test_eval_heading_tells_a_cnn_that_takes_heading_errors_back_from_one_that_does_not(tiny_dataset, tmp_path):
    from cli_in_process import dels3d

    from dels3d_ros.core.models.pose_cnn import PoseCNN
    from dels3d_ros.core.weights import save_weights

    def run(*extra):
        res = dels3d("eval", "heading", "--dataset", str(tiny_dataset), "--threads", "1", "--json", *extra)
        assert res.returncode == 0, res.stderr
        return json.loads(res.stdout.strip().splitlines()[-1])

    shipped = run()
    assert shipped["turning"]["frames"] + shipped["straight"]["frames"] == 31
    assert shipped["straight"]["offset_left_median"] < 0.3                # it sees a heading error on straight road
    save_weights(tmp_path / "zero.safetensors", PoseCNN().state_dict(), {})   # zero head: returns the coarse pose
    blind = run("--weights", str(tmp_path / "zero.safetensors"))
    assert blind["straight"]["offset_left_median"] == pytest.approx(1.0, abs=1e-3)
    assert blind["turning"]["error_from_truth_median_deg"] == pytest.approx(0.0, abs=1e-3)
    bad = dels3d("eval", "heading", "--dataset", str(tiny_dataset), "--offset-deg", "0")
    assert bad.returncode == 2 and "--offset-deg" in bad.stderr
