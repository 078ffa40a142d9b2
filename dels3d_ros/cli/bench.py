"""`dels3d bench ...`: one module per benchmark, each printing JSON on the last line of stdout, with the
machine, the versions and a calibration workload (bench_common)."""

from __future__ import annotations

from . import bench_import, bench_map, bench_memory, bench_pose, bench_render, bench_runtimes, bench_seg, bench_stack

BENCHMARKS = (bench_map, bench_render, bench_stack, bench_pose, bench_seg, bench_runtimes, bench_import, bench_memory)


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks (JSON on the last line of stdout)")
    bsub = p.add_subparsers(dest="bench", required=True, metavar="BENCH")
    for module in BENCHMARKS:
        module.add_parser(bsub)
