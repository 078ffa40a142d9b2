import pytest

from dels3d_ros.core.pairing import ExactStampPairer


def test_items_pair_by_exact_stamp_whatever_input_comes_first():
    p = ExactStampPairer(("image", "label_map"))
    assert p.add("image", 10, "i10") is None and p.add("label_map", 20, "l20") is None
    assert p.add("label_map", 10, "l10") == {"image": "i10", "label_map": "l10"}
    assert p.add("image", 20, "i20") == {"image": "i20", "label_map": "l20"}
    assert p.pending == 0 and p.evicted == 0 and p.late == 0


def test_a_frame_that_lost_an_input_is_evicted_when_a_newer_one_completes_and_late_items_are_counted():
    p = ExactStampPairer(("image", "label_map"))
    p.add("image", 1, "i1")                                    # its label map was dropped upstream
    p.add("image", 2, "i2")
    assert p.add("label_map", 2, "l2") is not None
    assert p.pending == 0 and p.evicted == 1
    assert p.add("label_map", 1, "l1") is None and p.late == 1 and p.pending == 0


def test_the_cache_is_bounded():
    p = ExactStampPairer(("a", "b"), capacity=3)
    for stamp in range(10):
        p.add("a", stamp, stamp)
    assert p.pending == 3 and p.evicted == 7
    assert p.add("b", 9, "b9") == {"a": 9, "b": "b9"}


def test_bad_configuration_and_unknown_inputs_are_named():
    with pytest.raises(ValueError, match="two distinct inputs"):
        ExactStampPairer(("a", "a"))
    with pytest.raises(ValueError, match="capacity"):
        ExactStampPairer(("a", "b"), capacity=0)
    with pytest.raises(KeyError, match="unknown input 'c'"):
        ExactStampPairer(("a", "b")).add("c", 1, None)


def test_an_item_that_waited_too_long_for_its_partner_is_handed_over_alone_and_its_partner_is_late():
    p = ExactStampPairer(("image", "label_map"))
    p.add("image", 1, "i1", arrival=10.0)
    p.add("image", 2, "i2", arrival=10.4)
    p.add("label_map", 3, "l3", arrival=10.5)                 # a label map waiting for its image is not taken
    assert p.take_stale("image", arrived_before=10.2) == [(1, {"image": "i1"})]
    assert p.take_stale("image", arrived_before=10.2) == []
    assert p.add("label_map", 1, "l1", arrival=10.6) is None and p.late == 1
    assert p.add("label_map", 2, "l2", arrival=10.7) == {"image": "i2", "label_map": "l2"}
    assert p.pending == 1
