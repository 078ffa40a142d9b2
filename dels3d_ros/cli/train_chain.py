"""`dels3d train chain`: every network the graph runs, trained on a user's datasets into one weights folder, as
the `dels3d` commands a user could type one by one (the dry run prints them), then Table 1 and Table 2 on it.
A rerun skips the commands that finished with the same arguments and resumes the one that did not. Each
command runs in a process of its own, forked from this one."""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .options import add_device_argument

# (the weights it trains, its steps) at --steps-scale 1: what the shipped weights were trained with
BUDGET = {"pose_cnn": 12000, "pose_gru_no_odometry": 1500, "pose_gru": 2000, "segnet": 3000, "segnet_pose_rnn": 1500}
SIMULATIONS = {"gru": 12, "segnet": 2, "calibrate": 10, "eval": 10}
CHAIN_MODELS = ("pose_cnn", "pose_gru", "pose_gru_no_odometry", "segnet", "segnet_pose_rnn")
GRU_WINDOW = 100          # frames, the paper's
TABLE1_METHODS = ("noisy", "road-prior", "cnn_w_semantic_it2", "cnn_rnn_it2")
DONE_FILE = "chain.json"


@dataclass(frozen=True)
class Step:
    what: str                 # what it makes, for the plan
    argv: tuple[str, ...]     # the dels3d command
    trains: str | None = None  # the weights stem it trains (its time estimated from the shipped sidecar)


def add_parser(tsub) -> None:
    c = tsub.add_parser("chain", help="the whole chain (pose CNN, GRUs, segment CNN, calibration) on your datasets",
                        description="Train every network the graph runs on DATASETs' train rounds, into one weights "
                                    "folder that `dels3d stack --weights`, `eval` and `bench` take: the pose CNN, the "
                                    "pose GRUs with and without odometry, the segment CNN alone and with the label "
                                    "map at the refined poses; the GRU's variances calibrated on rounds held out "
                                    "from training; then Table 1 and Table 2 on the first dataset's test rounds. "
                                    "Each step is a `dels3d` command (--dry-run prints them with their estimated "
                                    "time); a rerun skips the finished ones and resumes the rest from checkpoints.")
    c.add_argument("--dataset", type=Path, action="append", required=True,
                   help="a dataset to train on (give it again for several: their train rounds are pooled; the "
                        "segment CNN trains on the first)")
    c.add_argument("--out", type=Path, required=True, help="the weights folder to write")
    c.add_argument("--work", type=Path, default=None,
                   help="checkpoints and caches (default: OUT beside itself, as OUT.work)")
    c.add_argument("--calibrate-on", type=Path, action="append", default=None,
                   help="datasets held out from training whose test rounds calibrate the GRU's variances (default: "
                        "the first dataset's test rounds, said in the plan: the tables then measure NEES on the "
                        "rounds it was fitted on)")
    c.add_argument("--steps-scale", type=float, default=1.0,
                   help="every step count and simulation count times this (e.g. 0.01 for a quick run; default 1: "
                        "the shipped weights' budget)")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--threads", type=int, default=0,
                   help="torch threads of every step (default: every core; fewer leave cores to a graph beside it)")
    add_device_argument(c)
    c.add_argument("--dry-run", action="store_true", help="print the commands and their estimated time, run none")
    c.add_argument("--no-tables", action="store_true", help="stop after the calibration")
    c.set_defaults(func=cmd_train_chain)


def plan(args: argparse.Namespace) -> list[Step]:
    """The chain's commands, in order."""
    data, out, work = [str(d) for d in args.dataset], str(args.out), str(_work(args))
    steps = {k: str(max(1, math.ceil(v * args.steps_scale))) for k, v in BUDGET.items()}
    sims = {k: str(max(1, round(v * args.steps_scale))) for k, v in SIMULATIONS.items()}
    every = {k: str(max(1, min(int(v), 500 if k == "pose_cnn" else 250))) for k, v in steps.items()}
    common = ("--seed", str(args.seed), "--device", args.device, "--threads", str(args.threads))
    pose_cnn = f"{work}/pose_cnn/pose_cnn.safetensors"
    gru = ("train", "pose-gru", *data, "--variant", "cnn", "--pose-cnn", pose_cnn, "--sequence-cache",
           f"{work}/sequences", "--simulations", sims["gru"], "--length", str(_window(args.dataset)))
    calibrate_on = [str(d) for d in args.calibrate_on] if args.calibrate_on else data[:1]
    chain = [
        Step("the pose CNN", ("train", "pose-cnn", *data, "--out", f"{work}/pose_cnn", "--steps", steps["pose_cnn"],
                              "--validate-every", every["pose_cnn"], *common), "pose_cnn"),
        Step("the pose GRU without odometry", (*gru, "--name", "pose_gru_no_odometry", "--out",
                                               f"{work}/pose_gru_no_odometry", "--steps",
                                               steps["pose_gru_no_odometry"], "--validate-every",
                                               every["pose_gru_no_odometry"], *common), "pose_gru_no_odometry"),
        Step("the pose GRU with odometry", (*gru, "--odometry", "--without-odometry",
                                            "pose_gru_no_odometry.safetensors", "--out", f"{work}/pose_gru",
                                            "--steps", steps["pose_gru"], "--validate-every", every["pose_gru"],
                                            *common), "pose_gru"),
        Step("the localization into OUT", ("train", "ship", "--from", work, "--to", out, "--models", "pose_cnn",
                                           "pose_gru", "pose_gru_no_odometry")),
        Step("the segment CNN, image alone", ("train", "segnet", data[0], "--prior", "none", "--out",
                                              f"{work}/segnet", "--steps", steps["segnet"], "--validate-every",
                                              every["segnet"], *common), "segnet"),
        Step("the segment CNN with the label map at OUT's refined poses",
             ("train", "segnet", data[0], "--prior", "pose-rnn", "--init", f"{work}/segnet/segnet.safetensors",
              "--weights", out, "--simulations", sims["segnet"], "--out", f"{work}/segnet_pose_rnn", "--steps",
              steps["segnet_pose_rnn"], "--validate-every", every["segnet_pose_rnn"], *common), "segnet_pose_rnn"),
        Step("the segmentation into OUT", ("train", "ship", "--from", work, "--to", out, "--models", "segnet",
                                           "segnet_pose_rnn")),
        Step("the GRU's variances, on " + ("the held-out datasets" if args.calibrate_on else
                                           f"{data[0]}'s test rounds (not held out: give --calibrate-on)"),
             ("train", "calibrate", *calibrate_on, "--weights", out, "--simulations", sims["calibrate"], "--seed",
              str(args.seed), "--threads", str(args.threads))),
    ]
    if not args.no_tables:
        chain += [Step("Table 1", ("eval", "pose", "--dataset", data[0], "--weights", out, "--method",
                                   *TABLE1_METHODS, "--simulations", sims["eval"], "--device", args.device,
                                   "--threads", str(args.threads))),
                  Step("Table 2", ("eval", "seg", "--dataset", data[0], "--weights", out, "--simulations",
                                   sims["eval"], "--device", args.device))]
    return chain


def estimated_s(step: Step) -> tuple[float, bool] | None:
    """Seconds, from the shipped weights' sidecars (their last run's steps and time on SynthTown small, 2 cores),
    and whether that is all of it: a sidecar without steps_this_run may come from a resumed run, whose time it
    spreads over every step."""
    from ..core.weights import SHIPPED_WEIGHTS

    if step.trains is None:
        return None
    try:
        side = json.loads((SHIPPED_WEIGHTS / f"{step.trains}.json").read_text())
        per_step = float(side["seconds_this_run"]) / float(side.get("steps_this_run", side["steps"]))
        return per_step * int(step.argv[step.argv.index("--steps") + 1]), "steps_this_run" in side
    except (OSError, KeyError, ValueError, ZeroDivisionError):
        return None


def cmd_train_chain(args: argparse.Namespace) -> int:
    from ..core.datasets.format import Dataset, DatasetError

    if not args.steps_scale > 0:
        print(f"error: --steps-scale must be > 0, got {args.steps_scale}", file=sys.stderr)
        return 2
    for option, paths in (("--dataset", args.dataset), ("--calibrate-on", args.calibrate_on or [])):
        for path in paths:
            try:
                Dataset.load(path)
            except DatasetError as e:           # before anything is written or trained
                print(f"error: {option}: {e}", file=sys.stderr)
                return 2
    chain, work = plan(args), _work(args)
    done_path = work / DONE_FILE
    done = set(json.loads(done_path.read_text())) if done_path.is_file() else set()
    key = lambda s: " ".join(s.argv)        # noqa: E731
    if args.dry_run:
        total, exact = 0.0, True
        for i, s in enumerate(chain, 1):
            t, whole = estimated_s(s) or (None, True)
            total, exact = total + (t or 0.0), exact and whole
            state = " (done)" if key(s) in done else (f" (~{t / 60:.0f} min)" if t else "")
            print(f"[{i}/{len(chain)}] {s.what}{state}\n  dels3d {key(s)}")
        print(f"{'about' if exact else 'at least'} {total / 60:.0f} min of training on 2 CPU cores, from the shipped "
              "weights' sidecars (SynthTown small)" + ("" if exact else ": some come from resumed runs and give only "
              "their last run's time") + "; the calibration and the tables come on top")
        return 0
    work.mkdir(parents=True, exist_ok=True)
    if any(key(s) not in done for s in chain):
        _preload()
    for i, s in enumerate(chain, 1):
        if key(s) in done:
            print(f"[chain {i}/{len(chain)}] {s.what}: done before", file=sys.stderr)
            continue
        print(f"[chain {i}/{len(chain)}] {s.what}: dels3d {key(s)}", file=sys.stderr, flush=True)
        t0 = time.monotonic()
        code = run_step(s.argv)
        if code:
            print(f"error: the chain stopped at step {i} ({s.what}), exit {code}; a rerun resumes it",
                  file=sys.stderr)
            return code
        done.add(key(s))
        done_path.write_text(json.dumps(sorted(done), indent=1))
        print(f"[chain {i}/{len(chain)}] {s.what}: {time.monotonic() - t0:.0f} s", file=sys.stderr)
    print(json.dumps({"chain": str(args.out), "models": list(CHAIN_MODELS), "work": str(work)}))
    return 0


def _preload() -> None:
    """What every step imports, once: a step forked after it starts in well under a second instead of a new
    interpreter's 5-6 s (torch, and the torch._dynamo its first optimizer imports). Nothing here starts a thread,
    a GL context or CUDA, which a fork could not carry."""
    import torch._dynamo  # noqa: F401

    from . import eval_cmd, train_cmd  # noqa: F401


def _run(argv: tuple[str, ...]) -> None:
    from .main import main

    sys.argv = [sys.argv[0], *argv]           # what its sidecars record as the command
    main(list(argv))


def run_step(argv: tuple[str, ...]) -> int:
    """The `dels3d` command in a process of its own (its GL context, torch threads and memory end with it); its
    exit status."""
    sys.stdout.flush()
    sys.stderr.flush()
    step = multiprocessing.get_context("fork").Process(target=_run, args=(argv,))
    step.start()
    step.join()
    return step.exitcode if step.exitcode is not None else 1


def _window(datasets: list[Path]) -> int:
    """The GRU's training window: the paper's 100 frames, or the shortest train drive where that is shorter."""
    from ..core.datasets.format import Dataset, DatasetError

    try:
        shortest = min(len(ds.rounds[n].poses) for ds in map(Dataset.load, datasets) for n in ds.split("train"))
    except (DatasetError, ValueError):        # no dataset or no train drive: the GRU's step says so
        return GRU_WINDOW
    return max(2, min(GRU_WINDOW, shortest))


def _work(args: argparse.Namespace) -> Path:
    return args.work or args.out.with_name(args.out.name + ".work")
