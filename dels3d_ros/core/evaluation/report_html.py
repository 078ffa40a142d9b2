"""The demo's HTML report: the figures with units beside the paper's and our targets, the errors on turns
apart from the straight frames, each class's IoU with and without the prior, the trajectory over the map seen
from above, the errors over time with the refined pose's 2-sigma bound (the frames beyond it marked), and a
strip of frames (image | label map at the noisy pose | at the refined pose | segmentation), each captioned.
Figures are PNG files beside report.html, so the README can show one."""

from __future__ import annotations

import html
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..geometry import rotation_error, translation_error
from ..labels import DEFAULT_TABLE
from .drive_report import DriveRecording, outside_two_sigma, refined_errors

# key, what it is, unit, the paper's Zpark figure (DeLS-3D Tables 1 and 2), our target (the localization issue's)
FIGURE_ROWS = (
    ("frames", "frames in the drive", "", "", ""),
    ("replay", "how the drive was played (lockstep: each frame once the graph answered the one before)", "", "", ""),
    ("frames_with_cnn", "frames with a pose CNN pose", "", "", "every frame"),
    ("frames_with_refined", "frames with a refined pose", "", "", "every frame"),
    ("frames_with_segmentation", "frames with a segmentation", "", "", "every frame"),
    ("noisy_translation_m", "GPS/IMU pose: translation error, median", "m", "3.45", ""),
    ("noisy_rotation_deg", "GPS/IMU pose: rotation error, median", "deg", "7.87", ""),
    ("cnn_translation_m", "pose CNN: translation error, median", "m", "1.331", "<= 0.60"),
    ("cnn_rotation_deg", "pose CNN: rotation error, median", "deg", "0.727", "<= 0.50"),
    ("refined_translation_m", "refined (CNN + GRU): translation error, median", "m", "1.005", "<= 0.30"),
    ("refined_rotation_deg", "refined (CNN + GRU): rotation error, median", "deg", "0.719", "<= 0.40"),
    ("refined_nees_translation", "refined: NEES of translation (3 is ideal)", "", "", "1.5 - 6"),
    ("refined_nees_rotation", "refined: NEES of rotation (3 is ideal)", "", "", "1.5 - 6"),
    ("refined_outside_2sigma_translation", "frames whose translation error leaves its 2-sigma bound", "frames", "",
     "under 1 %"),
    ("refined_outside_2sigma_rotation", "frames whose rotation error leaves its 2-sigma bound", "frames", "",
     "under 1 %"),
    ("render_coarse_pixel_accuracy", "label map at the GPS/IMU pose: pixel accuracy", "", "0.54", ""),
    ("render_refined_pixel_accuracy", "label map at the refined pose: pixel accuracy", "", "0.73", ""),
    ("segmentation_miou", "segmentation with the label prior: mIoU", "%", "69.93", ">= 59.5 (small)"),
    ("segmentation_miou_without_prior", "segmentation of the image alone: mIoU", "%", "68.35", ""),
    ("fps", "refined poses per second", "1/s", "", ">= 10"),
    ("latency_pose_median_ms", "latency, GPS/IMU pose to refined pose: median", "ms", "", ""),
    ("latency_pose_p95_ms", "latency, GPS/IMU pose to refined pose: p95", "ms", "", ""),
    ("latency_segmentation_median_ms", "latency, GPS/IMU pose to segmentation: median", "ms", "", ""),
    ("latency_segmentation_p95_ms", "latency, GPS/IMU pose to segmentation: p95", "ms", "", ""),
)
TURN_TARGETS = {("rotation", "median"): "<= 1.0", ("rotation", "p95"): "<= 2.0"}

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
    err_t, err_r = refined_errors(rec, common, truth)
    beyond_t, beyond_r = outside_two_sigma(rec, common, err_t, err_r)
    marks = ((ax_t, beyond_t, err_t, "translation"), (ax_r, beyond_r, np.rad2deg(err_r), "rotation"))
    for ax, beyond, err, what in marks:
        ax.scatter(t_s[beyond], err[beyond], marker="x", color="crimson", s=30, zorder=3,
                   label=f"refined {what} outside its 2-sigma bound ({int(beyond.sum())} frames)")
    # a covariance spike (a GRU restart) must not flatten the errors: the axes end above the noisy input's
    for ax, (label, _, _) in ((ax_t, STYLES["noisy"]), (ax_r, STYLES["noisy"])):
        ax.set_ylim(0, 1.2 * max(line.get_ydata().max() for line in ax.get_lines() if line.get_label() == label))
    ax_t.set(ylabel="translation error (m)", title="pose errors against the ground truth")
    ax_r.set(ylabel="rotation error (deg)", xlabel="time into the drive (s)")
    ax_t.legend(fontsize=8, ncol=2)
    ax_r.legend(fontsize=8, ncol=2)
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
            ax.set_title(f"{title}, t = {(s - stamps[0]) / 1e9:.1f} s", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def _table(header: tuple[str, ...], rows: list[tuple]) -> str:
    cells = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><tr>{cells}</tr>{body}</table>"


def _shown(value) -> str:
    return "-" if value is None else str(value)


def figures_table(figures: dict) -> str:
    """The figures with what each is, its unit, the paper's Zpark figure and our target; any other scalar figure
    after them by its key."""
    rows = [(label, _shown(figures[key]), unit, paper or "-", target or "-")
            for key, label, unit, paper, target in FIGURE_ROWS if key in figures]
    known = {row[0] for row in FIGURE_ROWS} | {"turning_frames", "straight_frames"}
    rows += [(key, _shown(v), "", "-", "-") for key, v in figures.items()
             if key not in known and not isinstance(v, dict) and "_turning_" not in key and "_straight_" not in key]
    return _table(("figure", "value", "unit", "paper (Zpark)", "target"), rows)


def turns_table(figures: dict) -> str:
    """The refined errors on turning frames apart from the straight ones: median, p95, max."""
    rows = []
    for what, unit in (("rotation", "deg"), ("translation", "m")):
        for name in ("turning", "straight"):
            values = [figures.get(f"refined_{what}_{unit}_{name}_{k}") for k in ("median", "p95", "max")]
            if values[0] is None:
                continue
            count = figures[f"{name}_frames"]
            target = ", ".join(f"{k} {t}" for (w, k), t in TURN_TARGETS.items() if w == what and name == "turning")
            rows.append((f"{what} ({unit}), {name} ({count} frames)", *map(_shown, values), target or "-"))
    return _table(("refined error", "median", "p95", "max", "target"), rows)


def classes_table(figures: dict) -> str:
    """Each class's IoU with the label prior and from the image alone."""
    with_prior = figures.get("segmentation_per_class_iou", {})
    alone = figures.get("segmentation_per_class_iou_without_prior", {})
    rows = []
    for name in [n for n in with_prior] + [n for n in alone if n not in with_prior]:
        a, b = with_prior.get(name), alone.get(name)
        gain = f"{a - b:+.2f}" if a is not None and b is not None else "-"
        rows.append((name, _shown(a), _shown(b), gain))
    return _table(("class", "IoU with the prior (%)", "IoU, image alone (%)", "gain"), rows)


def write_report(folder: Path, figures: dict, rec: DriveRecording, stamps: list[int], map_points,
                 image_of: Callable[[int], np.ndarray], title: str) -> Path:
    """report.html + its figures in `folder`; returns the HTML file."""
    folder.mkdir(parents=True, exist_ok=True)
    plot_trajectory(rec, stamps, *map_points, folder / "trajectory.png")
    plot_errors(rec, stamps, folder / "errors.png")
    plot_strip(rec, stamps, image_of, folder / "frames.png")
    outside = (figures.get("refined_outside_2sigma_translation"), figures.get("refined_outside_2sigma_rotation"))
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:auto}} td,th{{padding:2px 12px;text-align:left}}
th{{border-bottom:1px solid #888}} img{{max-width:100%}} figcaption{{font-size:90%;color:#444}}</style></head>
<body><h1>{html.escape(title)}</h1>
<h2>Figures</h2><p>Read back from the recording against the ground truth. The paper's figures are DeLS-3D's on
Zpark (Tables 1 and 2), a real drive with its own noise; ours are a SynthTown drive.</p>
{figures_table(figures)}
<h2>Turns</h2><p>Frames where the true yaw rate is over 10 deg/s, apart from the rest.</p>{turns_table(figures)}
<h2>Segmentation by class</h2>{classes_table(figures)}
<h2>Trajectory</h2><figure><img src="trajectory.png" alt="trajectory over the map"><figcaption>The map's points
from above in their class colours; the ground truth, the GPS/IMU, pose CNN and refined trajectories over them.
</figcaption></figure>
<h2>Errors over time</h2><figure><img src="errors.png" alt="pose errors"><figcaption>Translation and rotation
error of each pose per frame; the shaded band is the refined pose's 2-sigma bound, and a cross marks a frame whose
refined error leaves it ({_shown(outside[0])} frames in translation, {_shown(outside[1])} in rotation).
</figcaption></figure>
<h2>Frames</h2><figure><img src="frames.png" alt="image, label maps, segmentation"><figcaption>Each row one
frame: the camera image; the label map rendered at the GPS/IMU pose; the label map at the refined pose (the
segment CNN's prior); the segmentation over the image.</figcaption></figure></body></html>"""
    out = folder / "report.html"
    out.write_text(page)
    return out
