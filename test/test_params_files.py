import importlib
import json

import pytest
import yaml

pytest.importorskip("torch")


@pytest.mark.parametrize("node", ["map_server", "renderer", "pose_cnn", "pose_gru", "segmenter", "bag_replay",
                                  "recorder", "viewer"])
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
    from dels3d_ros.core.weights import weights_path

    weights = Path(weights_path(gru["weights"], "pose_gru.safetensors"))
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


def test_the_default_stack_file_and_its_params_files_are_found_from_any_working_directory(tmp_path, monkeypatch):
    from pathlib import Path

    from dels3d_ros.launch.stack import StackConfig, merged_params

    monkeypatch.chdir(tmp_path)       # no params/ here: the package's are found, and each node's file beside them
    config = StackConfig.load()
    assert [s.name for s in config.nodes] == ["map_server", "renderer", "pose_cnn", "pose_gru", "segmenter"]
    assert all(s.params_file.is_file() and s.params_file.parent == config.nodes[0].params_file.parent
               for s in config.nodes)
    assert merged_params(config.nodes[2])["image_transport"] == "raw"
    # a user's stack file naming params files from the working directory still loads
    (tmp_path / "params").mkdir()
    (tmp_path / "params/pose_cnn.yaml").write_text("pose_cnn:\n  ros__parameters:\n    threads: 2\n")
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine/stack.yaml").write_text("nodes:\n  - name: pose_cnn\n    params: params/pose_cnn.yaml\n")
    assert merged_params(StackConfig.load(Path("mine/stack.yaml")).nodes[0]) == {"threads": 2}
    (tmp_path / "mine/stack.yaml").write_text("nodes:\n  - name: pose_cnn\n    params: nowhere.yaml\n")
    with pytest.raises(ValueError, match=r"nodes\[0\].params: nowhere.yaml does not exist"):
        StackConfig.load(Path("mine/stack.yaml"))


def test_command_line_overrides_set_one_parameter_typed_as_its_params_file_and_refuse_what_is_not_there():
    from dels3d_ros.launch.stack import StackConfig, merged_params, with_overrides

    config = with_overrides(StackConfig.load(), ["pose_cnn.image_transport:=compressed", "pose_gru.threads:=2",
                                                 "renderer.base_frame:=1",
                                                 "pose_cnn.camera_in_base_link:=[0, 0, 1, 0, 0, 0, 1]"])
    specs = {s.name: merged_params(s) for s in config.nodes}
    assert specs["pose_cnn"]["image_transport"] == "compressed" and specs["pose_gru"]["threads"] == 2
    assert specs["renderer"]["base_frame"] == "1", "a string parameter keeps its text"
    assert specs["pose_cnn"]["camera_in_base_link"] == [0, 0, 1, 0, 0, 0, 1]
    assert merged_params(StackConfig.load().nodes[2])["image_transport"] == "raw", "the stack file is untouched"
    for bad, why in (("pose_cnn.image_transport=compressed", "expected node.parameter:=value"),
                     ("planner.rate:=1", "no node 'planner' in the stack"),
                     ("pose_cnn.transport:=raw", "pose_cnn has no parameter 'transport'"),
                     ("pose_cnn.threads:=[1", "the value is not YAML")):
        with pytest.raises(ValueError, match=why):
            with_overrides(StackConfig.load(), [bad])
