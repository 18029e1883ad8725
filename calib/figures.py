"""The PNGs of calibration reports: what a person looks at to believe (or not) a calibration.

Matplotlib with the Agg backend (no display needed), imported only when a figure is drawn.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    path = Path(path)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    _plt().close(fig)
    return path


# -------------------------------------------------------------------------------------------- intrinsics


def intrinsics_coverage(result, path: Path) -> Path:
    """Every used view's corners over the image frame (one colour per view), left-out views in grey, and the
    8×6 cells the corners reached: distortion is only known where corners were."""
    from .intrinsics import COVERAGE_GRID

    plt = _plt()
    w, h = result.width, result.height
    fig, ax = plt.subplots(figsize=(9, 9 * h / w + 0.6))
    gx, gy = COVERAGE_GRID
    cells = np.zeros((gy, gx))
    used = [v for v in result.views if v.used and v.corners is not None]
    for v in used:
        ix = np.clip((v.corners[:, 0] / w * gx).astype(int), 0, gx - 1)
        iy = np.clip((v.corners[:, 1] / h * gy).astype(int), 0, gy - 1)
        cells[iy, ix] = 1
    ax.imshow(cells, extent=(0, w, h, 0), cmap="Greens", vmin=0, vmax=3, alpha=0.5)
    colours = plt.cm.turbo(np.linspace(0, 1, max(len(used), 1)))
    for v, c in zip(used, colours):
        ax.plot(v.corners[:, 0], v.corners[:, 1], ".", ms=3, color=c)
    for v in result.views:
        if not v.used and v.corners is not None:
            ax.plot(v.corners[:, 0], v.corners[:, 1], "x", ms=3, color="0.5")
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_aspect("equal")
    ax.set_title(f"{result.camera or 'camera'}: corners of {len(used)} views, {100 * result.coverage:.0f} % of the "
                 f"image cells (grey ×: views left out)")
    return _save(fig, path)


def intrinsics_residuals(result, path: Path) -> Path:
    """Residual vectors (×100) over the image, each view's error (left-out views in red) and the spread."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(17, 4.8), gridspec_kw={"width_ratios": [1.6, 1, 0.8]})
    ax = axes[0]
    for v in result.views:
        if v.used and v.residuals is not None:
            ax.quiver(v.corners[:, 0], v.corners[:, 1], v.residuals[:, 0], -v.residuals[:, 1], angles="xy",
                      scale_units="xy", scale=0.01, width=0.002, color="tab:blue")
    ax.set_xlim(0, result.width)
    ax.set_ylim(result.height, 0)
    ax.set_aspect("equal")
    ax.set_title("reprojection residuals ×100 (pixels)")
    names = [v.name for v in result.views if v.rms_px is not None]
    errs = [v.rms_px for v in result.views if v.rms_px is not None]
    colours = ["tab:blue" if v.used else "tab:red" for v in result.views if v.rms_px is not None]
    axes[1].bar(range(len(errs)), errs, color=colours)
    axes[1].axhline(result.rms_px, color="k", lw=1, ls="--", label=f"RMS {result.rms_px:.3f} px")
    axes[1].set_xticks(range(len(errs)), names, rotation=90, fontsize=6)
    axes[1].set_ylabel("view RMS (px)")
    axes[1].legend()
    axes[1].set_title("per view (red: left out)")
    allres = np.concatenate([v.residuals for v in result.views if v.used and v.residuals is not None])
    axes[2].hist(np.linalg.norm(allres, axis=1), bins=40, color="tab:blue")
    axes[2].set_xlabel("|residual| (px)")
    sx, sy = result.principal_point_deg
    axes[2].set_title(f"cx {result.K[0, 2]:.1f}±{result.std['cx']:.2f}, cy {result.K[1, 2]:.1f}"
                      f"±{result.std['cy']:.2f} px\n(±{sx:.3f}° / ±{sy:.3f}° of camera angle)", fontsize=9)
    return _save(fig, path)


# ------------------------------------------------------------------------------------------------ colour


def colour_regressions(fit, path: Path) -> Path:
    """The paper's Figure 5b: per channel, measured against reference values with the fitted line and R²;
    and CIEDE2000 per patch before and after correction."""
    plt = _plt()
    fig, axes = plt.subplots(1, 4, figsize=(19, 4.6), gridspec_kw={"width_ratios": [1, 1, 1, 1.6]})
    meas, ref, used = fit.measured, fit.reference_rgb, fit.used
    for c, (ax, name, col) in enumerate(zip(axes[:3], "RGB", ("tab:red", "tab:green", "tab:blue"))):
        ax.scatter(255 * meas[used, c], 255 * ref[used, c], color=col, s=18, label="patches")
        ax.scatter(255 * meas[~used, c], 255 * ref[~used, c], color="0.6", marker="x", s=18, label="clipped")
        x = np.linspace(0, 255, 2)
        ax.plot(x, fit.gains[c] * x + 255 * fit.offsets[c], "k-", lw=1,
                label=f"ref = {fit.gains[c]:.3f}·m {'+' if fit.offsets[c] >= 0 else '−'} "
                      f"{255 * abs(fit.offsets[c]):.1f}\nR² = {fit.r2[c]:.4f}")
        ax.plot(x, x, ":", color="0.6", lw=1)
        ax.set_xlim(0, 255)
        ax.set_ylim(0, 255)
        ax.set_aspect("equal")
        ax.set_xlabel(f"measured {name}")
        ax.set_ylabel(f"reference {name}")
        ax.legend(fontsize=8, loc="upper left")
    ax = axes[3]
    idx = np.arange(24)
    ax.bar(idx - 0.2, fit.delta_e_before, 0.4, label=f"before (median {np.median(fit.delta_e_before):.1f})",
           color="0.6")
    ax.bar(idx + 0.2, fit.delta_e_after, 0.4, label=f"after (median {np.median(fit.delta_e_after):.1f})",
           color="tab:blue")
    ax.set_xticks(idx, [str(i + 1) for i in idx], fontsize=7)
    ax.set_xlabel("patch")
    ax.set_ylabel("CIEDE2000 to the reference")
    ax.legend()
    fig.suptitle(f"{fit.camera or 'camera'}: colour correction against {fit.reference}")
    return _save(fig, path)


def colour_swatches(fit, path: Path) -> Path:
    """Each patch as measured, corrected and in the reference, side by side."""
    cell = 40
    img = np.zeros((4 * cell * 3 + 20, 6 * cell, 3), np.uint8)
    for k, rgb in enumerate((fit.measured, fit.corrected(fit.measured), fit.reference_rgb)):
        for i in range(24):
            r, c = divmod(i, 6)
            y0 = k * (4 * cell + 10) + r * cell
            img[y0 + 2:y0 + cell - 2, c * cell + 2:(c + 1) * cell - 2] = np.clip(rgb[i] * 255, 0, 255)[::-1]
    cv2.imwrite(str(path), cv2.resize(img, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST))
    return Path(path)


def chart_overlay(image: np.ndarray, quads: np.ndarray, path: Path) -> Path:
    """The photo with each patch's outline and its sampled centre."""
    canvas = image.copy() if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    for i, q in enumerate(quads):
        cv2.polylines(canvas, [np.round(q).astype(np.int32)], True, (0, 255, 255), 1, cv2.LINE_AA)
        c = q.mean(0)
        inner = c + 0.5 * (q - c)
        cv2.polylines(canvas, [np.round(inner).astype(np.int32)], True, (255, 0, 255), 1, cv2.LINE_AA)
        cv2.putText(canvas, str(i + 1), tuple(int(v) for v in q[0] + 3), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                    (255, 255, 255), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), canvas)
    return Path(path)


# ---------------------------------------------------------------------------------------------- coverage


def coverage_top_view(rig, pairs, path: Path, reach_m: float = 3.0, paper_m: float | None = 1.31) -> Path:
    """Figure 2 of the paper: the cameras' horizontal fields of view seen from above, the blind wedges
    between neighbours, and the circle beyond which every azimuth is seen."""
    from .coverage import camera_geometry, sideways_cameras

    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 7.5))
    colours = plt.cm.tab10(np.arange(10))
    radius = max((p.radius_m for p in pairs), default=math.inf)
    for i, cam in enumerate(sideways_cameras(rig)):
        (x, y), yaw, half = camera_geometry(cam)
        a = np.linspace(yaw - half, yaw + half, 60)
        poly = np.vstack([[x, y], np.column_stack([x + reach_m * np.cos(a), y + reach_m * np.sin(a)])])
        ax.fill(poly[:, 0], poly[:, 1], color=colours[i % 10], alpha=0.18, lw=0)
        ax.plot(poly[[1, 0, -1], 0], poly[[1, 0, -1], 1], color=colours[i % 10], lw=1)
        ax.plot(x, y, "o", color=colours[i % 10])
        ax.annotate(f"{cam.name}\n{math.degrees(2 * half):.1f}°", (x + 0.9 * math.cos(yaw), y + 0.9 * math.sin(yaw)),
                    ha="center", fontsize=8)
    for p in pairs:
        if math.isfinite(p.radius_m):
            ax.annotate(f"{-p.gap_deg:.1f}° overlap\nR = {p.radius_m:.3f} m", (0, 0), fontsize=7, alpha=0)
    if math.isfinite(radius):
        t = np.linspace(0, 2 * np.pi, 200)
        ax.plot(radius * np.cos(t), radius * np.sin(t), "k--", lw=1, label=f"full 360° beyond {radius:.3f} m")
    if paper_m is not None:
        t = np.linspace(0, 2 * np.pi, 200)
        ax.plot(paper_m * np.cos(t), paper_m * np.sin(t), ":", color="tab:red", lw=1,
                label=f"the paper's rig: {paper_m:.2f} m")
    ax.plot(0, 0, "k+", ms=12, label="LiDAR axis")
    lim = reach_m * 1.05
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, forward)")
    ax.set_ylabel("y (m, left)")
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("camera coverage seen from above (blind wedges: white)")
    return _save(fig, path)


# ------------------------------------------------------------------------------------------- extrinsics


def depth_overlay(image: np.ndarray, uv: np.ndarray, depth: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The photo with each point in `mask` as a dot coloured by depth (turbo: near blue, far red)."""
    canvas = image.copy() if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return canvas
    r = depth[idx]
    lo, hi = np.percentile(r, [2, 98])
    level = np.clip((r - lo) / max(hi - lo, 1e-6) * 255, 0, 255).astype(np.uint8)
    colours = cv2.applyColorMap(level.reshape(-1, 1), cv2.COLORMAP_TURBO).reshape(-1, 3)
    radius = max(1, round(image.shape[1] / 900))
    for (x, y), c in zip(np.column_stack([uv[idx, 0], uv[idx, 1]]).astype(int), colours):
        cv2.circle(canvas, (int(x), int(y)), radius, (int(c[0]), int(c[1]), int(c[2])), -1, cv2.LINE_AA)
    return canvas


def side_by_side(left: np.ndarray, right: np.ndarray, labels: tuple[str, str]) -> np.ndarray:
    """Two images of one size next to each other, each with a label."""
    out = np.hstack([left, np.full((left.shape[0], 8, 3), 255, np.uint8), right])
    for x, text in ((10, labels[0]), (left.shape[1] + 18, labels[1])):
        cv2.putText(out, text, (x, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 0), 4, cv2.LINE_AA)
        cv2.putText(out, text, (x, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def extrinsic_top_view(points_world: np.ndarray, lidar_points: np.ndarray, cameras: dict, path: Path,
                       reach_m: float = 8.0) -> Path:
    """From above: the first hold's LiDAR points (grey), the adjusted SfM points (blue), each camera's
    position and viewing direction: the reconstruction must sit on the LiDAR's walls."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 8))
    lp = lidar_points[np.linalg.norm(lidar_points[:, :2], axis=1) < reach_m]
    sp = points_world[np.linalg.norm(points_world[:, :2], axis=1) < reach_m]
    ax.plot(lp[:, 0], lp[:, 1], ",", color="0.5")
    ax.plot(sp[:, 0], sp[:, 1], ".", ms=1, color="tab:blue", alpha=0.5)
    for name, t in cameras.items():
        pose = np.linalg.inv(t)
        c, f = pose[:3, 3], pose[:3, 2]
        ax.arrow(c[0], c[1], 0.5 * f[0], 0.5 * f[1], width=0.02, color="tab:red")
        ax.annotate(name, (c[0] + 0.6 * f[0], c[1] + 0.6 * f[1]), fontsize=8)
    ax.set_xlim(-reach_m, reach_m)
    ax.set_ylim(-reach_m, reach_m)
    ax.set_aspect("equal")
    ax.set_title("first hold from above: LiDAR (grey), SfM points in the LiDAR frame (blue), cameras (red)")
    return _save(fig, path)


def reprojection_histogram(per_camera: dict[str, np.ndarray], path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, err in per_camera.items():
        ax.hist(np.clip(err, 0, 3), bins=60, histtype="step", label=f"{name} RMS {np.sqrt(np.mean(err ** 2)):.2f} px")
    ax.set_xlabel("reprojection error (px, clipped at 3)")
    ax.legend()
    return _save(fig, path)


def latency_scores(results: dict, path: Path) -> Path:
    """Per camera, the score of the LiDAR against its frames at each trial lag, and the latency found."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, res in results.items():
        (line,) = ax.plot(res.lags_s * 1e3, res.scores, ".-", label=name)
        if res.latency_s is not None:
            ax.axvline(res.latency_s * 1e3, color=line.get_color(), ls=":", lw=1)
    ax.set_xlabel("lag before the frame's stamp (ms)")
    ax.set_ylabel("LiDAR–image agreement (1 at lag 0)")
    ax.set_title("camera latency: the lag where the LiDAR, posed then, agrees best with each frame")
    ax.legend()
    ax.grid(alpha=0.3)
    return _save(fig, path)
