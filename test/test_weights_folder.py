"""A weights folder for the whole graph (`stack --weights`): each node's networks taken from it under the names the
stack gives them, and a folder whose models do not fit together refused, naming the model and the field."""

import json
import shutil
from pathlib import Path

import pytest

from dels3d_ros.core.weights import SHIPPED_WEIGHTS
from dels3d_ros.launch.stack import StackConfig, merged_params, with_weights

FOLDER_MODELS = ("pose_cnn", "pose_gru", "pose_gru_align", "segnet", "segnet_pose_rnn")


@pytest.fixture
def folder(tmp_path):
    for stem in FOLDER_MODELS:
        for suffix in (".safetensors", ".json"):
            shutil.copy(SHIPPED_WEIGHTS / f"{stem}{suffix}", tmp_path / f"{stem}{suffix}")
    return tmp_path


def test_every_network_of_the_stack_loads_from_the_folder_under_the_name_the_stack_gives_it(folder):
    plain = {s.name: merged_params(s) for s in with_weights(StackConfig.load(Path("params/stack.yaml")), folder).nodes}
    assert plain["pose_cnn"]["weights"] == str(folder / "pose_cnn.safetensors")
    assert plain["pose_gru"]["weights"] == str(folder / "pose_gru.safetensors")
    assert plain["segmenter"]["weights"] == str(folder / "segnet_pose_rnn.safetensors")
    assert plain["segmenter"]["fallback_weights"] == str(folder / "segnet.safetensors")
    assert not plain["pose_cnn"]["segmenter_weights"], "without alignment pose_cnn segments nothing"
    align = {s.name: merged_params(s)
             for s in with_weights(StackConfig.load(Path("params/stack_align.yaml")), folder).nodes}
    assert align["pose_gru"]["weights"] == str(folder / "pose_gru_align.safetensors")
    assert align["pose_cnn"]["segmenter_weights"] == str(folder / "segnet.safetensors")


def test_a_folder_without_a_network_the_stack_runs_is_refused_naming_the_file_and_the_node(folder):
    (folder / "segnet_pose_rnn.safetensors").unlink()
    with pytest.raises(ValueError, match="no segnet_pose_rnn.safetensors for segmenter's weights"):
        with_weights(StackConfig.load(Path("params/stack.yaml")), folder)


@pytest.mark.parametrize(("stem", "field", "change"), [
    ("segnet", "num_classes", lambda side: side["config"].update(num_classes=19)),
    ("pose_cnn", "aspect", lambda side: side.update(input_size=[160, 90])),
])
def test_models_of_another_class_table_or_image_aspect_are_refused_naming_the_model_and_the_field(
        folder, stem, field, change):
    side = json.loads((folder / f"{stem}.json").read_text())
    change(side)
    (folder / f"{stem}.json").write_text(json.dumps(side))
    with pytest.raises(ValueError, match=f"do not fit together: .*'s {field} ") as refused:
        with_weights(StackConfig.load(Path("params/stack.yaml")), folder)
    assert f"{stem}'s" in str(refused.value)
