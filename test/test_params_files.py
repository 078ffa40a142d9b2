import importlib

import pytest
import yaml

pytest.importorskip("torch")


@pytest.mark.parametrize("node", ["pose_cnn", "pose_gru", "segmenter"])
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
