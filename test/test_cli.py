import json
import shutil

import pytest
from cli_in_process import dels3d
from node_process import run_cli

pytestmark = pytest.mark.tools


def run(*args, **kw):
    return run_cli(list(args), 300, **kw)


def test_bench_map_prints_one_json_object_on_the_last_line():
    res = run("bench", "map", "--points", "200000", "--extent", "120", "--repeats", "1", "--queries", "50",
              "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["bench"] == "map" and out["points"] == 200000
    for key in ("tiling_s", "road_grid_build_s", "tile_query_median_ms", "peak_rss_mb"):
        assert out[key] > 0
    assert out["cpus"] >= 1 and out["versions"]["numpy"]


def test_bench_render_scale_prints_one_json_object_with_a_row_per_map_size():
    res = run("bench", "render-scale", "--points", "100000", "300000", "--frames", "2", "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["bench"] == "render_scale" and [r["map_points"] for r in out["results"]] == [100000, 300000]
    assert all(0 < r["visible_points"] <= r["map_points"] and r["median_ms"] > 0 for r in out["results"])


def test_eval_pose_reports_the_noisy_pose_row_reproducibly_per_seed(tiny_dataset):
    def row(seed, method="noisy"):
        res = dels3d("eval", "pose", "--dataset", str(tiny_dataset), "--simulations", "3", "--seed", str(seed),
                     "--method", method, "--no-render", "--json")
        assert res.returncode == 0, res.stderr
        return json.loads(res.stdout.strip().splitlines()[-1])

    a, b, c = row(0), row(0), row(1)
    filtered = row(0, "kalman")
    # (tiny's frames are 7 m apart around 7 m corners, too sparse for a constant-velocity model to gain;
    # test_kalman.py checks that it halves the noise on a drive sampled like the real ones)
    assert filtered["method"] == "kalman" and filtered["accel_sigma"] > 0
    assert filtered["median_translation_m"] != a["median_translation_m"]
    assert a == b and a != c and a["simulations"] == 3 and a["frames"] > 0
    # |eps_t| ~ U(0, 7.5 m) and eps_r ~ U(0, 15 deg): medians near 3.75 m and 7.5 deg
    assert 2.5 < a["median_translation_m"] < 5.0 and 5.0 < a["median_rotation_deg"] < 10.0
    assert a["median_translation_m_sd"] > 0
    # the noise is drawn the same way on turns and on the straight: their medians are alike
    assert 0 < a["turning_frames"] < a["frames"]
    assert 0.5 < a["turning_median_rotation_deg"] / a["straight_median_rotation_deg"] < 2.0, a


# What the shipped weights give on SynthTown tiny (seed 0; a town they never saw), the whole chain the nodes run
# (road prior, two CNN passes, GRU): `dels3d eval pose --dataset <tiny> --method cnn_rnn_it2 --no-render
# --simulations 2 --json`. A commit that moves these (the pose path, the renderer, the weights, the data) must
# re-measure the README's figures that come from the pose chain, and update this pin with them.
PINNED_CNN_RNN_IT2_ON_TINY = {"median_translation_m": 0.8236, "median_rotation_deg": 1.3637,
                              "nees_translation": 4.2558, "nees_rotation": 3.2273}
# the GRU given no odometry: its fallback answers, the GRU shipped before (pose_gru_no_odometry), with its figures
PINNED_WITHOUT_ODOMETRY_ON_TINY = {"median_translation_m": 1.1507, "median_rotation_deg": 2.4189,
                                   "nees_translation": 10.3108, "nees_rotation": 24.3265}


# The chain with the alignment (params/stack_align.yaml: pose_cnn's tracker with the car's odometry, then the GRU
# trained on its poses): `... --method cnn_align_rnn ...`, the same way.
PINNED_ALIGNED_CHAIN_ON_TINY = {"median_translation_m": 0.3329, "median_rotation_deg": 0.3731,
                                "nees_translation": 1.1506, "nees_rotation": 3.769}


@pytest.mark.parametrize("method, extra, pinned", [("cnn_rnn_it2", [], PINNED_CNN_RNN_IT2_ON_TINY),
                                                   ("cnn_rnn_it2", ["--no-odometry"], PINNED_WITHOUT_ODOMETRY_ON_TINY),
                                                   ("cnn_align_rnn", [], PINNED_ALIGNED_CHAIN_ON_TINY)])
def test_the_shipped_pose_chain_gives_its_pinned_figures_on_tiny(tiny_dataset, method, extra, pinned):
    res = dels3d("eval", "pose", "--dataset", str(tiny_dataset), "--method", method, "--no-render",
                 "--simulations", "2", "--threads", "1", "--json", *extra)
    assert res.returncode == 0, res.stderr
    row = json.loads(res.stdout.strip().splitlines()[-1])
    got = {key: row[key] for key in pinned}
    assert got == pytest.approx(pinned, rel=0.01), "the shipped chain's figures moved: re-measure"


def test_eval_outage_offline_keeps_a_pose_below_the_noise_through_the_outage_and_says_how(tiny_dataset, tmp_path):
    def outage(*extra):
        res = dels3d("eval", "outage", "--offline", "--dataset", str(tiny_dataset), "--bags", str(tmp_path),
                     "--outage-s", "8", "--json", *extra)
        assert res.returncode == 0, res.stderr
        return json.loads(res.stdout.strip().splitlines()[-1])

    fused, alone = outage(), outage("--no-odometry")
    assert fused["frames_with_pose"] == fused["frames"]
    assert fused["frames_with_pose_during"] == fused["frames_during"] > 5
    assert fused["median_translation_m_during"] < fused["noisy_median_translation_m"]
    assert fused["odometry"] and fused["offline"] and not alone["odometry"]
    # the GRU with odometry answers through the outage and beats dead reckoning from the pose it started from
    # (0.39 against 0.67 m; the dead-reckoning filter it replaces held 0.97 m here), its covariance honest
    assert fused["median_translation_m_during"] < fused["dead_reckoning_median_translation_m_during"]
    assert 1.0 < fused["nees_translation_during"] < 6.0 and 1.0 < fused["nees_rotation_during"] < 6.0
    assert alone["median_translation_m_during"] != fused["median_translation_m_during"]


def test_map_info_validates_and_names_the_bad_field(small_map, tmp_path):
    ok = dels3d("map", "info", str(small_map))
    assert ok.returncode == 0 and "road prior: cells of 0.05 m in" in ok.stdout
    bad = dels3d("map", "info", str(tmp_path / "missing"))
    assert bad.returncode == 2 and "does not exist" in bad.stderr
    copy = tmp_path / "copy"
    shutil.copytree(small_map, copy)
    road = sorted((copy / "tiles").glob("*.road.npy"))[0]
    road.write_bytes(road.read_bytes()[:-10])                 # truncated: every tile is read to find it
    bad = dels3d("map", "info", str(copy))
    assert bad.returncode == 2 and str(road) in bad.stderr and "points" in bad.stdout


@pytest.mark.parametrize("args", [["--help"], ["map", "simple", "--help"], ["bench", "map", "--help"],
                                  ["demo", "--help"]])
def test_help_explains_each_command(args):
    res = run(*args)
    assert res.returncode == 0 and "usage: dels3d" in res.stdout


def test_bench_map_on_a_dataset_serves_and_renders_its_drive_and_reports_each_nodes_memory(tiny_dataset, tmp_path):
    # 4 s of drive: in a loaded suite the first tiles took longer than a 1.5 s one (CI: no complete label map)
    res = run("bench", "map", "--dataset", str(tiny_dataset), "--frames", "12", "--rate", "3", "--bags",
              str(tmp_path), "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    (row,) = out["results"]
    assert out["bench"] == "map_serving" and row["frames"] == 12 and row["label_maps"] == 12, row
    assert 0 < row["complete_label_maps"] <= 12 and 0 < row["first_complete_label_map_s"] < 30, row
    assert row["peak_rss_mb"]["map_server"] > 50 and row["peak_rss_mb"]["renderer"] > 50
    assert row["renderer_cpu_ms_per_frame"] > 0 and row["renderer_cpu_over_first"] == 1.0
