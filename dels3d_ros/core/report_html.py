"""The demo's HTML report: the trajectory over the map seen from above, the errors over time with the
refined pose's 2-sigma bound, and a strip of frames (image | label map at the noisy pose | at the refined
pose | segmentation). Figures are PNG files beside report.html, so the README can show one."""

from __future__ import annotations

import html
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .drive_report import DriveRecording
from .geometry import rotation_error, translation_error
from .labels import DEFAULT_TABLE

STYLES = {"truth": ("ground truth", "k", 2.0), "noisy": ("GPS/IMU (noisy)", "tab:red", 0.8),
          "cnn": ("pose CNN", "tab:orange", 0.8), "refined": ("refined (CNN + GRU)", "tab:blue", 1.4)}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_trajectory(rec: DriveRecording, stamps: list[int], map_xyz: np.ndarray, map_labels: np.ndarray,
                    out: Path, max_points: int = 200_000) -> None:
    """The map's points from above in their class colours, the trajectories over them."""
    plt = _pyplot()
    xy = np.array([rec.poses["truth"][s].t[:2] for s in stamps if s in rec.poses["truth"]])
    lo, hi = xy.min(0) - 25.0, xy.max(0) + 25.0
    near = np.all((map_xyz[:, :2] >= lo) & (map_xyz[:, :2] <= hi), axis=1)
    pick = np.flatnonzero(near)
    pick = pick[np.random.default_rng(0).permutation(len(pick))[:max_points]]
    fig, ax = plt.subplots(figsize=(8, 8 * (hi[1] - lo[1]) / max(hi[0] - lo[0], 1.0) + 0.5))
    ax.scatter(map_xyz[pick, 0], map_xyz[pick, 1], s=0.2, c=DEFAULT_TABLE.colorize(map_labels[pick]) / 255.0,
               linewidths=0, rasterized=True)
    poses = rec.poses_at(stamps)
    for key in ("truth", "noisy", "cnn", "refined"):
        t = np.array([poses[key][s].t[:2] for s in stamps if s in poses[key]])
        if len(t):
            label, color, width = STYLES[key]
            ax.plot(t[:, 0], t[:, 1], color=color, lw=width, label=label)
    ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), xlabel="x (m)", ylabel="y (m)", aspect="equal",
           title="the drive over the semantic map, from above")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def plot_errors(rec: DriveRecording, stamps: list[int], out: Path) -> None:
    """Translation and rotation error per frame, the refined pose's 2-sigma bound shaded."""
    plt = _pyplot()
    poses = rec.poses_at(stamps)
    common = [s for s in stamps if all(s in poses[k] for k in STYLES)]
    t_s = (np.array(common) - common[0]) / 1e9
    truth = [poses["truth"][s] for s in common]
    fig, (ax_t, ax_r) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for key in ("noisy", "cnn", "refined"):
        label, color, width = STYLES[key]
        est = [poses[key][s] for s in common]
        ax_t.plot(t_s, [translation_error(e, g) for e, g in zip(est, truth, strict=True)], color=color, lw=width,
                  label=label)
        ax_r.plot(t_s, [np.rad2deg(rotation_error(e, g)) for e, g in zip(est, truth, strict=True)], color=color,
                  lw=width, label=label)
    cov = [rec.covariance[s] for s in common]
    ax_t.fill_between(t_s, 0, [2 * np.sqrt(np.trace(c[:3, :3])) for c in cov], color="tab:blue", alpha=0.15,
                      label="refined 2-sigma bound")
    ax_r.fill_between(t_s, 0, [np.rad2deg(2 * np.sqrt(np.trace(c[3:, 3:]))) for c in cov], color="tab:blue",
                      alpha=0.15, label="refined 2-sigma bound")
    # a covariance spike (a GRU restart) must not flatten the errors: the axes end above the noisy input's
    for ax, (label, _, _) in ((ax_t, STYLES["noisy"]), (ax_r, STYLES["noisy"])):
        ax.set_ylim(0, 1.2 * max(line.get_ydata().max() for line in ax.get_lines() if line.get_label() == label))
    ax_t.set(ylabel="translation error (m)", title="pose errors against the ground truth")
    ax_r.set(ylabel="rotation error (deg)", xlabel="time into the drive (s)")
    ax_t.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def plot_strip(rec: DriveRecording, stamps: list[int], image_of: Callable[[int], np.ndarray], out: Path,
               frames: int = 4) -> None:
    """Rows of: camera image | label map at the noisy pose | at the refined pose | segmentation overlay."""
    import cv2

    plt = _pyplot()
    have = [s for s in stamps if s in rec.maps["coarse"] and s in rec.maps["refined"] and s in rec.segmentation]
    pick = [have[i] for i in np.linspace(0, len(have) - 1, min(frames, len(have))).astype(int)]
    fig, axes = plt.subplots(len(pick), 4, figsize=(12, 2.4 * len(pick)), squeeze=False)
    titles = ("camera image", "label map at the GPS/IMU pose", "label map at the refined pose", "segmentation")
    for row, s in zip(axes, pick, strict=True):
        seg = rec.segmentation[s]
        image = cv2.resize(image_of(s), (seg.shape[1], seg.shape[0]), interpolation=cv2.INTER_AREA)
        overlay = (0.5 * DEFAULT_TABLE.colorize(seg) + 0.5 * image).astype(np.uint8)
        panels = (image, DEFAULT_TABLE.colorize(rec.maps["coarse"][s]), DEFAULT_TABLE.colorize(rec.maps["refined"][s]),
                  overlay)
        for ax, panel, title in zip(row, panels, titles, strict=True):
            ax.imshow(panel)
            ax.set_axis_off()
            if row is axes[0]:
                ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def write_report(folder: Path, figures: dict, rec: DriveRecording, stamps: list[int], map_points,
                 image_of: Callable[[int], np.ndarray], title: str) -> Path:
    """report.html + its figures in `folder`; returns the HTML file."""
    folder.mkdir(parents=True, exist_ok=True)
    plot_trajectory(rec, stamps, *map_points, folder / "trajectory.png")
    plot_errors(rec, stamps, folder / "errors.png")
    plot_strip(rec, stamps, image_of, folder / "frames.png")
    rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(str(v))}</td></tr>" for k, v in figures.items())
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:auto}} td{{padding:2px 12px}}
img{{max-width:100%}}</style></head><body><h1>{html.escape(title)}</h1>
<h2>Figures (read back from the recording)</h2><table>{rows}</table>
<h2>Trajectory</h2><img src="trajectory.png" alt="trajectory over the map">
<h2>Errors over time</h2><img src="errors.png" alt="pose errors">
<h2>Frames</h2><img src="frames.png" alt="image, label maps, segmentation"></body></html>"""
    out = folder / "report.html"
    out.write_text(page)
    return out
