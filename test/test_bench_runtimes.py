"""`dels3d bench runtimes`: each runtime that is there gives eager's outputs within the stated tolerance; one
that is not (an optional package missing, a model it cannot export or run) is reported with its reason."""

import contextlib
import json
import sys

import pytest
from cli_in_process import dels3d

pytestmark = pytest.mark.tools

RUNTIMES = ("eager", "compile", "onnxruntime", "openvino")


def bench(*args: str) -> dict:
    res = dels3d("bench", "runtimes", "--repeats", "2", "--warmup", "1", "--json", *args)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


@contextlib.contextmanager
def not_installed(package: str):
    """`import package` fails as if it were not installed (only that key of sys.modules changes: restoring the
    whole dict, as mock.patch.dict does, would drop the modules torch imported meanwhile and break torch)."""
    saved = sys.modules.get(package, contextlib)             # contextlib: a marker for "was not there"
    sys.modules[package] = None
    try:
        yield
    finally:
        if saved is contextlib:
            del sys.modules[package]
        else:
            sys.modules[package] = saved


def check(out: dict, models: tuple[str, ...], runtimes: tuple[str, ...]) -> None:
    """Eager there for every model, every other runtime either timed and agreeing or unavailable with a reason."""
    timed = {(r["model"], r["runtime"]): r for r in out["results"]}
    missing = {(u["model"], u["runtime"]): u["reason"] for u in out["unavailable"]}
    for model in models:
        assert (model, "eager") in timed, out["unavailable"]
        for rt in runtimes:
            assert ((model, rt) in timed) != ((model, rt) in missing), (model, rt)
            if (model, rt) in timed:
                row = timed[model, rt]
                assert row["agreement"]["agrees"], (row, out["tolerance"])
                assert row["median_ms"] > 0 and row["frames"] == 2 and row["ratio_to_eager"] > 0, row
            else:
                assert missing[model, rt].strip(), (model, rt)
    assert out["all_agree"] and set(out["tolerance"]) >= {"max_abs", "label_mismatch_share"}


@pytest.mark.bench
def test_every_available_runtime_agrees_with_eager_and_the_others_say_why():
    # the pose CNN on all four but OpenVINO, hidden as if it were not installed; the segment CNN with its prior
    # (the graph with the most to go wrong: bincount, gather) on the exported runtimes (torch.compile compiling
    # it would take most of a minute on 2 cores)
    with not_installed("openvino"):
        out = bench("--models", "pose_cnn")
    check(out, ("pose_cnn",), RUNTIMES)
    (gone,) = out["unavailable"]
    assert gone["runtime"] == "openvino" and "openvino" in gone["reason"], gone
    check(bench("--models", "segcnn", "--runtimes", "eager", "onnxruntime", "openvino"), ("segcnn",),
          ("eager", "onnxruntime", "openvino"))
