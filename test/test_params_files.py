import importlib

import pytest
import yaml

pytest.importorskip("torch")


@pytest.mark.parametrize("node", ["pose_cnn", "pose_gru"])
def test_the_params_file_holds_exactly_the_parameters_the_node_declares(node):
    params = importlib.import_module(f"dels3d_ros.nodes.{node}").PARAMS
    with open(f"params/{node}.yaml") as f:
        doc = yaml.safe_load(f)
    assert list(doc) == [node]
    values = doc[node]["ros__parameters"]
    assert list(values) == [p.name for p in params]
    assert values == {p.name: p.default for p in params}
    for p in params:
        assert p.description and (p.range is None or p.range[0] <= p.default <= p.range[1])
