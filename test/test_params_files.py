import importlib
import json

import pytest
import yaml

pytest.importorskip("torch")


@pytest.mark.parametrize("node", ["renderer", "pose_cnn", "pose_gru", "segmenter"])
def test_the_params_file_holds_exactly_the_parameters_the_node_declares_within_their_ranges(node):
    params = importlib.import_module(f"dels3d_ros.nodes.{node}").PARAMS
    with open(f"params/{node}.yaml") as f:
        doc = yaml.safe_load(f)
    assert list(doc) == [node]
    values = doc[node]["ros__parameters"]
    assert list(values) == [p.name for p in params]
    for p in params:
        assert p.description and type(values[p.name]) is type(p.default), p.name
        assert p.range is None or p.range[0] <= p.default <= p.range[1] and p.range[0] <= values[p.name] <= p.range[1]


def test_the_alignment_stack_turns_pose_cnns_alignment_on_and_gives_pose_gru_weights_made_for_it():
    from pathlib import Path

    from dels3d_ros.launch.stack import StackConfig, merged_params

    specs = {s.name: s for s in StackConfig.load(Path("params/stack_align.yaml")).nodes}
    plain = {s.name for s in StackConfig.load(Path("params/stack.yaml")).nodes}
    assert set(specs) == plain
    cnn, gru = merged_params(specs["pose_cnn"]), merged_params(specs["pose_gru"])
    assert cnn["align"] is True and cnn["map_path"]
    weights = Path(gru["weights"])
    assert weights.is_file() and "align" in json.loads(weights.with_suffix(".json").read_text())["variant"]


def test_the_defaults_several_nodes_share_are_one_in_the_code_and_in_the_params_files():
    from dels3d_ros.core.camera import COARSE_LABEL_MAP_SIZE, REFINED_LABEL_MAP_SIZE
    from dels3d_ros.core.localization.outage import OutagePolicy
    from dels3d_ros.core.map.map_store import TILE_RADIUS

    shared = {"tile_radius": (("renderer", "pose_cnn"), TILE_RADIUS),     # pose_cnn's passes see the renderer's map
              "gnss_timeout_s": (("renderer", "pose_gru"), OutagePolicy().timeout_s),   # one outage, one start
              "threads": (("pose_cnn", "pose_gru", "segmenter"), 1), "device": (("pose_cnn", "pose_gru", "segmenter"),
                                                                              "auto")}
    for name, (nodes, value) in shared.items():
        for node in nodes:
            declared = {p.name: p for p in importlib.import_module(f"dels3d_ros.nodes.{node}").PARAMS}
            with open(f"params/{node}.yaml") as f:
                assert yaml.safe_load(f)[node]["ros__parameters"][name] == value, (node, name)
            assert declared[name].default == value, (node, name)
        assert len({id(p) for node in nodes for p in importlib.import_module(f"dels3d_ros.nodes.{node}").PARAMS
                    if p.name == name}) == 1, f"{name}: declared more than once"
    renderer = {p.name: p.default for p in importlib.import_module("dels3d_ros.nodes.renderer").PARAMS}
    assert (renderer["output_width"], renderer["output_height"]) == COARSE_LABEL_MAP_SIZE
    assert (renderer["refined_width"], renderer["refined_height"]) == REFINED_LABEL_MAP_SIZE
