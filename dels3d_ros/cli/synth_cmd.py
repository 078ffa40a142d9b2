"""`dels3d synth`: generate a SynthTown dataset."""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

DEFAULT_OUT = "data/synthtown-{preset}"


def add_parser(sub) -> None:
    from ..core.synth.synthtown import PRESETS

    p = sub.add_parser(
        "synth", help="generate a SynthTown dataset (map, drives, images, labels)",
        description="Generate SynthTown, the embedded default world: LiDAR rounds fused into a semantic map "
                    "(paper Eq. 1) and camera drives with exact poses, RGB images and ground-truth labels. "
                    "Deterministic for a seed. Presets: tiny (unit tests), small (CI, demo, shipped weights), "
                    "zpark (paper-sized), city (2.1 x 2.0 km, 1.4 x 10^8 points, its map surveyed once and made "
                    "tile-parallel on Dask; a test drive across it; about 10 minutes and 2 GB of disk on 2 cores).")
    p.add_argument("--preset", choices=[*sorted(PRESETS), "city"], default="small")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, help=f"dataset folder (default {DEFAULT_OUT})")
    p.add_argument("--preview", action="store_true", help="also write OUT/preview.png, a contact sheet")
    p.add_argument("--force", action="store_true", help="regenerate even if OUT already holds a dataset")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--scheduler", default="local",
                   help="city: the Dask cluster its map's chunks run on: 'local' (--workers processes here), a "
                        "scheduler's tcp://HOST:PORT (its workers must see OUT's folder), or 'none' (this process)")
    p.add_argument("--workers", type=int, default=2, help="city, with --scheduler local: worker processes")
    p.add_argument("--blocks", type=int, nargs=2, metavar=("NX", "NY"),
                   help="city: blocks east and north (default 14 16: 2.1 x 2.0 km; blocks are 150 x 125 m)")
    p.set_defaults(func=cmd_synth)


def ensure_dataset(preset: str = "small", seed: int = 0, out: Path | None = None, quiet: bool = False,
                   scheduler: str = "local", workers: int = 2, blocks: tuple[int, int] | None = None) -> Path:
    """The dataset folder, generated first unless a complete one is already there."""
    from ..core.synth.synthtown import PRESETS, generate

    out = Path(out or DEFAULT_OUT.format(preset=preset))
    if (out / "dataset.yaml").is_file():
        return out
    if out.exists():
        shutil.rmtree(out)   # a half-written folder from an interrupted run
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    t0 = time.perf_counter()
    if preset == "city":
        return _city(seed, out, tmp, quiet, scheduler, workers, blocks, t0)
    summary = generate(PRESETS[preset], seed, tmp, show_progress=not quiet)
    tmp.rename(out)
    fusion = summary["map"]["fusion"]
    print(f"wrote {out} in {time.perf_counter() - t0:.1f} s: map {summary['map']['points']} points; Eq. 1 removed "
          f"{fusion['mover_points_removed']}/{fusion['mover_points_in']} mover points, lost "
          f"{fusion['static_points_lost']}/{fusion['static_points_in']} static points", file=sys.stderr)
    return out


def _city(seed: int, out: Path, tmp: Path, quiet: bool, scheduler: str, workers: int,
          blocks: tuple[int, int] | None, t0: float) -> Path:
    from ..core.dask_run import check_scheduler, dask_map
    from ..core.synth.city import CityConfig, generate_city
    from ..core.synth.world import TownLayout

    if scheduler != "none":
        check_scheduler(scheduler)
    run = (lambda fn, items: map(fn, items)) if scheduler == "none" else dask_map(scheduler, workers, "city-chunk")
    config = CityConfig()
    if blocks is not None:
        if min(blocks) < 1:
            raise ValueError(f"--blocks {blocks[0]} {blocks[1]}: at least one block each way")
        config = CityConfig(TownLayout(tuple(blocks), config.layout.block_size))
    summary = generate_city(config, seed, tmp, run, show_progress=not quiet)
    tmp.rename(out)
    m = summary["map"]
    print(f"wrote {out} in {time.perf_counter() - t0:.1f} s: map {m['points']} points in {m['tiles']} tiles "
          f"({m['chunks']} chunks, {m['rays']} rays), a test drive of {summary['world']['route_length_m']} m",
          file=sys.stderr)
    return out


def cmd_synth(args: argparse.Namespace) -> int:
    out = Path(args.out or DEFAULT_OUT.format(preset=args.preset))
    if args.force and out.exists():
        shutil.rmtree(out)
    elif (out / "dataset.yaml").is_file():
        print(f"{out} already holds a dataset (use --force to regenerate)", file=sys.stderr)
    try:
        if args.blocks and args.preset != "city":
            raise ValueError("--blocks is the city's (--preset city)")
        ensure_dataset(args.preset, args.seed, out, args.quiet, args.scheduler, args.workers,
                       None if args.blocks is None else tuple(args.blocks))
    except (ValueError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.preview:
        import cv2

        from ..core.datasets.format import Dataset
        from ..core.synth.preview import contact_sheet

        sheet = contact_sheet(Dataset.load(out))
        cv2.imwrite(str(out / "preview.png"), sheet[..., ::-1])
        print(f"wrote {out / 'preview.png'}", file=sys.stderr)
    print(out)
    return 0
