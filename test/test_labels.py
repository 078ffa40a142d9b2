import numpy as np
import pytest

from dels3d_ros.core.labels import (
    APOLLOSCAPE_TO_NAME,
    DEFAULT_TABLE,
    KITTI360_TO_NAME,
    ClassTable,
    SemanticClass,
    id_mapping,
)

T = DEFAULT_TABLE


def test_loss_weights_follow_the_authors_rule():
    w = T.loss_weights()
    for name in ("light-pole", "tele-pole", "traffic-light", "traffic-sign"):
        assert w[T.by_name(name).id] == 100.0
    for name in ("curb", "traffic-fence"):
        assert w[T.by_name(name).id] == 10.0
    assert w[T.by_name("sky").id] == pytest.approx(0.1)
    movers = [c for c in T.classes if not c.is_static]
    assert {c.name for c in movers} >= {"car", "person", "bicycle", "truck", "bus", "rider"}
    assert all(w[c.id] == 0.0 for c in movers)
    assert w[T.by_name("building").id] == 1.0


def test_zpark_classes_are_present_and_road_classes_marked():
    zpark = ["sky", "car-lane", "ped-lane", "bike-lane", "curb", "traffic-cone", "traffic-stack", "traffic-fence",
             "light-pole", "traffic-light", "tele-pole", "traffic-sign", "billboard", "temp-building", "building",
             "security-stand", "plants", "object"]
    for name in zpark:
        T.by_name(name)
    road = T.road_mask(T.ids)
    assert {T.classes[i].name for i in np.flatnonzero(road)} == {"car-lane", "ped-lane", "bike-lane"}


def test_dataset_id_maps_land_on_the_right_classes():
    kitti = id_mapping(KITTI360_TO_NAME)
    assert T[int(kitti[7])].name == "car-lane" and T[int(kitti[26])].name == "car"
    assert T[int(kitti[23])].name == "sky" and kitti[0] == 0 and kitti[255] == 0
    apollo = id_mapping(APOLLOSCAPE_TO_NAME)
    assert T[int(apollo[49])].name == "car-lane" and T[int(apollo[161])].name == "car"
    assert T[int(apollo[82])].name == "light-pole" and apollo[255] == 0


def test_records_round_trip_and_bad_records_name_the_row():
    assert ClassTable.from_records(T.to_records()) == T
    bad = T.to_records()
    bad[3]["color"] = [1, 2]
    with pytest.raises(ValueError, match=r"classes\[3\]"):
        ClassTable.from_records(bad)
    with pytest.raises(ValueError, match="duplicate"):
        ClassTable((SemanticClass(1, "a", (0, 0, 0)), SemanticClass(1, "b", (0, 0, 0))))


def test_colorize_and_validity_lookups():
    labels = np.array([[0, 2], [15, 250]], np.uint8)
    rgb = T.colorize(labels)
    assert rgb.shape == (2, 2, 3) and tuple(rgb[1, 0]) == T[15].color
    assert T.valid_mask(labels).tolist() == [[True, True], [True, False]]
