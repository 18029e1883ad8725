"""The README's enhancement figures: the quality table on the held-out pairs and the before/after pictures.

    python -m tools.enhancer.figures [--model fusion/enhance/litnet.onnx] [--docs docs/enhance] [--ssim-by-scale]

Every method is measured the same way: PSNR and SSIM (Gaussian 11 × 11, `fusion.enhance.quality`) of
its output against the LIGHT frame, averaged over the 16 held-out field-profile pairs (seeds and scenes the
training never saw). The baselines that need a target brightness are given the LIGHT frame's own (an
advantage our model does not get). Real photos: no real 0.5 lx frames with a lit twin exist here, so real
photos (the PJLab street images and OpenCV's checkerboard in ../shared/data) are darkened through a simple
camera model (60 e⁻ for white, shot and 3 e⁻ read noise, amplified to a dim frame, JPEG 75) and
enhanced; PSNR is against the original photo, and the pictures are for a look by eye.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from calib.camera import brightness, srgb_decode, srgb_encode
from fusion.enhance import MODEL_PATH, Enhancer
from fusion.enhance.baselines import clahe, gamma_denoised, gamma_to
from fusion.enhance.quality import psnr, ssim
from recorder.sim.pairs import HELD_OUT, load_pairs

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / "shared" / "data"
REAL_PHOTOS = ("lidar_camera_pjlab/ours_2/calib.jpg", "lidar_camera_pjlab/ours_3/calib.png",
               "checkerboard_opencv/left01.jpg")
PAPER = ("the paper's U-Net with attention (GPU; its own data)", 26.6, 0.79)


def darkened(photo: np.ndarray, seed: int, electrons_white: float = 60.0, level: float = 0.03) -> np.ndarray:
    """A real photo as a noisy low-light camera would give it: white collects `electrons_white` e⁻ (shot
    noise), 3 e⁻ read noise, amplified so that white reads `level` of full scale (linear), sRGB, JPEG 75."""
    rng = np.random.default_rng(seed)
    electrons = srgb_decode(photo.astype(np.float32) / 255.0) * electrons_white
    noisy = rng.poisson(np.maximum(electrons, 0)).astype(np.float32) + rng.normal(0, 3.0, electrons.shape)
    out = srgb_encode(np.clip(noisy / electrons_white * level, 0, 1))
    bgr = np.clip(out * 255.0 + 0.5, 0, 255).astype(np.uint8)
    _, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 75])
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


def quality_table(enhancer: Enhancer) -> tuple[list[tuple[str, float, float]], dict[str, list[np.ndarray]]]:
    pairs = load_pairs(HELD_OUT)
    methods = {
        "raw DARK frame": lambda d, li: d,
        "gamma to the LIGHT frame's brightness": lambda d, li: gamma_to(d, brightness(li)),
        "CLAHE (lightness)": lambda d, li: clahe(d),
        "gamma + cv2.fastNlMeansDenoisingColored": lambda d, li: gamma_denoised(d, brightness(li)),
        "LitNet (ours, onnxruntime)": lambda d, li: enhancer(d),
    }
    rows, outputs = [], {}
    for name, fn in methods.items():
        outs = [fn(d, li) for d, li in zip(pairs.dark, pairs.light)]
        outputs[name] = outs
        rows.append((name, float(np.mean([psnr(o, li) for o, li in zip(outs, pairs.light)])),
                     float(np.mean([ssim(o, li) for o, li in zip(outs, pairs.light)]))))
        print(f"{name:45s} {rows[-1][1]:6.2f} dB  {rows[-1][2]:.3f}", flush=True)
    outputs["LIGHT"] = pairs.light
    return rows, outputs


def _coarse(image: np.ndarray, factor: int) -> np.ndarray:
    """What of `image` (float) lies at scales coarser than `factor` pixels: reduced by area, enlarged back."""
    h, w = image.shape[:2]
    small = cv2.resize(image, (w // factor, h // factor), interpolation=cv2.INTER_AREA)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


# column of the scale table → the image scored, from LitNet's output o, the LIGHT frame li and the scale f
SWAPS = {
    "ours coarser than f, LIGHT's detail finer": lambda o, li, f: _coarse(o, f) + li - _coarse(li, f),
    "LIGHT coarser than f, ours finer": lambda o, li, f: _coarse(li, f) + o - _coarse(o, f),
    "LIGHT coarser than f alone": lambda o, li, f: _coarse(li, f),
}


def ssim_by_scale(enhancer: Enhancer, factors: tuple[int, ...] = (2, 4, 8, 16)) -> None:
    """Where the model's SSIM is lost: per held-out pair, its SSIM beside the dark frame's level; then, over
    all pairs, the model's output with the LIGHT frame's detail finer than `factor` px put in (what the
    model gets wrong at coarser scales costs the rest), and the LIGHT frame's coarse part with the model's
    finer detail (what its detail at finer scales costs)."""
    pairs = load_pairs(HELD_OUT)
    u8 = lambda x: np.clip(x + 0.5, 0, 255).astype(np.uint8)  # noqa: E731
    swaps: dict[tuple[int, str], list[float]] = {}
    print("| pair | DARK mean level | PSNR (dB) | SSIM |\n|---|---|---|---|")
    for i, (dark, light) in enumerate(zip(pairs.dark, pairs.light)):
        ours = enhancer(dark)
        print(f"| {i} | {dark.mean():.1f} | {psnr(ours, light):.2f} | {ssim(ours, light):.3f} |")
        o, li = ours.astype(np.float32), light.astype(np.float32)
        for f in factors:
            for kind, swap in SWAPS.items():
                swaps.setdefault((f, kind), []).append(ssim(u8(swap(o, li, f)), light))
    print("\n| scale f (px) | " + " | ".join(SWAPS) + " |\n|---|" + "---|" * len(SWAPS))
    for f in factors:
        print(f"| {f} | " + " | ".join(f"{np.mean(swaps[f, k]):.3f}" for k in SWAPS) + " |")


def _labelled(image: np.ndarray, text: str, width: int = 640) -> np.ndarray:
    small = cv2.resize(image, (width, round(image.shape[0] * width / image.shape[1])), interpolation=cv2.INTER_AREA)
    cv2.putText(small, text, (10, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (0, 0, 0), 4, cv2.LINE_AA)
    cv2.putText(small, text, (10, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2, cv2.LINE_AA)
    return small


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=MODEL_PATH)
    parser.add_argument("--docs", type=Path, default=ROOT / "docs" / "enhance")
    parser.add_argument("--ssim-by-scale", action="store_true", help="where the SSIM is lost, by scale, and stop")
    args = parser.parse_args()
    enhancer = Enhancer(args.model)
    if args.ssim_by_scale:
        ssim_by_scale(enhancer)
        return
    args.docs.mkdir(parents=True, exist_ok=True)
    rows, outputs = quality_table(enhancer)
    print("\n| method | PSNR (dB) | SSIM |\n|---|---|---|")
    for name, p, s in rows:
        print(f"| {name} | {p:.2f} | {s:.3f} |")
    print(f"| {PAPER[0]} | {PAPER[1]} | {PAPER[2]} |")

    picks = (0, 5, 10)  # held-out walk and eval frames of both seeds
    grid = [np.hstack([_labelled(outputs[k][i], label) for k, label in
                       (("raw DARK frame", "DARK 0.5 lx"), ("gamma + cv2.fastNlMeansDenoisingColored", "gamma + NLM"),
                        ("LitNet (ours, onnxruntime)", "LitNet"), ("LIGHT", "LIGHT 480 lx"))]) for i in picks]
    cv2.imwrite(str(args.docs / "held_out.jpg"), np.vstack(grid), [cv2.IMWRITE_JPEG_QUALITY, 85])

    print("\nreal photos, darkened (PSNR against the original):")
    real_rows = []
    for k, rel in enumerate(REAL_PHOTOS):
        path = SHARED / rel
        if not path.exists():
            print(f"  {rel}: not here, skipped")
            continue
        photo = cv2.imread(str(path))
        photo = cv2.resize(photo, (1280, round(photo.shape[0] * 1280 / photo.shape[1])), interpolation=cv2.INTER_AREA)
        dark = darkened(photo, k)
        ours, gamma = enhancer(dark), gamma_to(dark, brightness(photo))
        print(f"  {rel}: dark {psnr(dark, photo):.2f} dB, gamma {psnr(gamma, photo):.2f} dB, "
              f"ours {psnr(ours, photo):.2f} dB (SSIM {ssim(ours, photo):.3f})")
        real_rows.append(np.hstack([_labelled(dark, "darkened photo"), _labelled(gamma, "gamma"),
                                    _labelled(ours, "LitNet"), _labelled(photo, "original")]))
    if real_rows:
        cv2.imwrite(str(args.docs / "real_photos.jpg"), np.vstack(real_rows), [cv2.IMWRITE_JPEG_QUALITY, 85])
    print(f"pictures in {args.docs}")


if __name__ == "__main__":
    main()
