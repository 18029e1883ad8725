"""The committed enhancement model: its held-out figures reproduce, it lifts dark frames and leaves bright
ones, survives black and saturated frames, and runs with onnxruntime alone."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from calib.camera import brightness
from fusion.enhance import MODEL_PATH, Enhancer
from fusion.enhance.baselines import gamma_to
from fusion.enhance.quality import psnr, ssim
from fusion.enhance.runtime import frame_level
from fusion.enhance.smoothing import _cells  # the smoother's own cells
from fusion.enhance.stage import EnhanceStage, band_rows

PAPER_PSNR, PAPER_SSIM = 26.6, 0.79


@pytest.fixture(scope="module")
def enhancer() -> Enhancer:
    return Enhancer()


@pytest.fixture(scope="module")
def held_out():
    from recorder.sim.pairs import HELD_OUT, load_pairs

    return load_pairs(HELD_OUT)


@pytest.fixture(scope="module")
def figures(enhancer, held_out):
    out = [enhancer(d) for d in held_out.dark]
    return {"psnr": np.array([psnr(o, li) for o, li in zip(out, held_out.light)]),
            "ssim": np.array([ssim(o, li) for o, li in zip(out, held_out.light)]),
            "raw_psnr": np.array([psnr(d, li) for d, li in zip(held_out.dark, held_out.light)]),
            "gamma_psnr": np.array([psnr(gamma_to(d, brightness(li)), li) for d, li in zip(held_out.dark,
                                                                                        held_out.light)])}


def test_held_out_figures_match_the_file_and_beat_gamma(enhancer, figures):
    """The committed model's figures on the held-out field pairs: what its metadata (and the README) says,
    well above the raw frames and a gamma given the right brightness. Below the paper's 26.6 dB / 0.79
    (see the README): the floor asserted is what the committed model reaches."""
    p, s = figures["psnr"].mean(), figures["ssim"].mean()
    print(f"held out: PSNR {p:.2f} dB, SSIM {s:.3f} (raw dark {figures['raw_psnr'].mean():.2f} dB, "
          f"gamma {figures['gamma_psnr'].mean():.2f} dB; the paper {PAPER_PSNR} dB / {PAPER_SSIM})")
    assert p >= 25.5 and s >= 0.68
    assert p > figures["gamma_psnr"].mean() + 5.0
    reported = json.loads(enhancer.metadata["held_out_figures"])
    assert abs(reported["psnr_db"] - p) < 0.01 and abs(reported["ssim"] - s) < 0.001


def test_every_dark_frame_gains_brightness_and_psnr(enhancer, held_out, figures):
    assert np.all(figures["psnr"] > figures["raw_psnr"] + 10)
    out = enhancer(held_out.dark[0])
    assert brightness(out) > 2 * brightness(held_out.dark[0])
    assert abs(brightness(out) - brightness(held_out.light[0])) < 0.08


def test_bright_frames_are_left_alone_in_auto_mode(enhancer, held_out):
    from calib.types import CameraFrame

    stage = EnhanceStage(enhancer, "auto", 0.12)
    k = int(np.argmin([brightness(d) for d in held_out.dark]))  # some 0.5 lx frames read 0.13: gain at its limit
    frames = {"bright": CameraFrame("bright", 0.0, held_out.light[k]),
              "dark": CameraFrame("dark", 0.0, held_out.dark[k])}
    out, names = stage.enhance(frames)
    assert names == ("dark",)
    assert out["bright"].image is held_out.light[k]
    assert not np.array_equal(out["dark"].image, held_out.dark[k])


def test_a_band_of_rows_is_enhanced_as_in_the_whole_frame(enhancer, held_out):
    """The replay enhances only the rows its points land in: given the band's share of the whole frame's
    brightness (learnt from a whole frame), the band comes out as in the whole frame, up to the network's
    view of the rows beyond it; the rows outside are brightened by a plain gain to about the same level."""
    r0, r1 = 224, 608  # the rig's cameras see the LiDAR's points in rows 242–570 (`band_rows`)
    errors, levels = [], []
    for dark in held_out.dark:
        whole = enhancer(dark)
        share = frame_level(whole[r0:r1]) / frame_level(whole)  # as the replay's stage learns it
        band = enhancer([dark], [(r0, r1)], [share])[0]
        assert band.shape == dark.shape and band.dtype == np.uint8
        inner = slice(r0 + 16, r1 - 16)
        errors.append(np.abs(band[inner].astype(int) - whole[inner]).mean())
        levels.append(brightness(band) / brightness(whole))
    print(f"band against whole: mean |difference| {np.mean(errors):.2f} levels (worst frame {max(errors):.2f}); "
          f"brightness {min(levels):.2f}–{max(levels):.2f} of the whole frame's")
    assert np.mean(errors) < 2.5 and max(errors) < 5.0
    assert 0.85 < min(levels) and max(levels) < 1.15


def test_frames_at_half_size_enhance_about_as_well(enhancer, held_out):
    """The replay reads frames at half their size (`litmap replay --resolution half`, its default) and enhances
    them so: the held-out DARK frames reduced to half (the mean of each 2 × 2 pixels, as JPEG's scaled decode
    makes them), enhanced, score against the LIGHT frames reduced alike nearly what the full frames enhanced and
    then reduced score (measured: 26.77 dB / 0.684 against 27.28 / 0.736; held within 1 dB and 0.07, as the
    network run at half size inside the frame was before), and a band of rows comes out as in its whole frame."""
    import cv2

    def half(image: np.ndarray) -> np.ndarray:
        return cv2.resize(image, (image.shape[1] // 2, image.shape[0] // 2), interpolation=cv2.INTER_AREA)

    light = [half(li) for li in held_out.light]
    at_half = enhancer([half(d) for d in held_out.dark])
    reduced = [half(o) for o in enhancer(list(held_out.dark))]
    p_half, p_full = (np.array([psnr(o, li) for o, li in zip(out, light)]) for out in (at_half, reduced))
    s_half, s_full = (np.array([ssim(o, li) for o, li in zip(out, light)]) for out in (at_half, reduced))
    print(f"at half size: PSNR {p_half.mean():.2f} dB, SSIM {s_half.mean():.3f}; full frames enhanced, then "
          f"reduced: {p_full.mean():.2f} dB, {s_full.mean():.3f}")
    assert all(o.shape == li.shape and o.dtype == np.uint8 for o, li in zip(at_half, light))
    assert p_half.mean() > p_full.mean() - 1.0 and s_half.mean() > s_full.mean() - 0.07
    whole = at_half[0]
    r0, r1 = band_rows(np.array([121.0, 285.0]), 360)  # the rig's cameras' band at half size
    band = enhancer([half(held_out.dark[0])], [(r0, r1)], [frame_level(whole[r0:r1]) / frame_level(whole)])[0]
    assert np.abs(band[r0 + 32:r1 - 32].astype(int) - whole[r0 + 32:r1 - 32]).mean() < 2.5


@pytest.mark.parametrize("value", [0, 255])
def test_black_and_saturated_frames(enhancer, value):
    frame = np.full((720, 1280, 3), value, np.uint8)
    out = enhancer(frame)
    assert out.dtype == np.uint8 and out.shape == frame.shape
    if value == 255:
        assert out.mean() > 200


def test_any_size_comes_back_the_same_size(enhancer):
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 40, (479, 641, 3), dtype=np.uint8)
    assert enhancer(frame).shape == frame.shape
    batch = enhancer([frame, frame])
    assert len(batch) == 2 and np.array_equal(batch[0], batch[1])


def test_runs_with_onnxruntime_alone(tmp_path):
    """No PyTorch at run time: the model loads and runs with torch made unimportable."""
    code = ("import sys; sys.modules['torch'] = None\n"
            "import numpy as np\n"
            "from fusion.enhance import Enhancer\n"
            "out = Enhancer()(np.full((64, 96, 3), 10, np.uint8))\n"
            "print(out.shape, 'torch' in sys.modules and sys.modules['torch'] is not None)\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=MODEL_PATH.parents[2])
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip() == "(64, 96, 3) False"


@pytest.mark.parametrize("size", [(720, 1280), (480, 648)])
def test_compose_matches_its_numpy_reference(enhancer, held_out, size):
    """The full-resolution steps outside the graph: the numba pass and its numpy reference agree (fastmath
    may move a value by one level), on the model's own maps of a held-out dark frame."""
    from fusion.enhance.compose import compose, compose_numpy

    frame = np.ascontiguousarray(held_out.dark[3][: size[0], : size[1]])
    maps = [m[0] for m in enhancer.session.run(None, {enhancer.input: frame[None]})]
    assert maps[0].shape[1:] == (size[0] // 8, size[1] // 8) and maps[1].shape[1:] == (size[0] // 4, size[1] // 4)
    out = np.empty_like(frame)
    compose(frame, *maps, out)
    diff = np.abs(out.astype(int) - compose_numpy(frame, *maps))
    assert diff.max() <= 1 and (diff > 0).mean() < 1e-4
    assert brightness(out) > 2 * brightness(frame)


def test_an_older_model_is_refused_with_how_to_upgrade_it(tmp_path):
    import onnx

    from fusion.enhance.runtime import EnhancerError

    model = onnx.load(str(MODEL_PATH))
    next(p for p in model.metadata_props if p.key == "version").value = "1"
    old = tmp_path / "old.onnx"
    onnx.save(model, str(old))
    with pytest.raises(EnhancerError, match="version 1 model.*--reexport"):
        Enhancer(old)


def test_model_file_is_small_and_says_how_it_was_trained(enhancer):
    assert MODEL_PATH.stat().st_size < 5e6
    training = json.loads(enhancer.metadata["training"])
    assert {"steps", "seed", "training", "held_out", "loss"} <= set(training)


def test_smoothing_steadies_the_model_on_a_still_dark_field_recording(enhancer, field_dark):
    """The model's own flicker on a still 0.5 lx field recording (every camera's frames, in order): the
    frame-to-frame change of brightness, cell by cell, varies less with the smoothing, and its level stays
    (the frame's mean is already steady: the exposure step sets it)."""
    import cv2

    from fusion.enhance import TemporalSmoother
    from recorder.recording import RecordingReader

    with RecordingReader(field_dark.mcap) as reader:
        by_camera: dict[str, list[np.ndarray]] = {}
        for msg in reader.images():
            by_camera.setdefault(msg.camera, []).append(cv2.imdecode(np.frombuffer(msg.data, np.uint8),
                                                                     cv2.IMREAD_COLOR))
    plain_steps, smooth_steps, levels = [], [], []
    for frames in by_camera.values():
        smoother = TemporalSmoother()
        enhanced = [enhancer(f) for f in frames]
        plain = np.array([_cells(e) for e in enhanced])
        smooth = np.array([_cells(smoother(f, e)) for f, e in zip(frames, enhanced)])
        plain_steps.append(np.diff(plain, axis=0).ravel())
        smooth_steps.append(np.diff(smooth, axis=0).ravel())
        levels.append(abs(smooth.mean() - plain.mean()))
    var_plain, var_smooth = np.var(np.concatenate(plain_steps)), np.var(np.concatenate(smooth_steps))
    print(f"{sum(map(len, by_camera.values()))} frames: frame-to-frame variance of the 16×9 cells' brightness "
          f"{var_plain:.2f} plain, {var_smooth:.2f} smoothed (grey levels²)")
    assert sum(len(s) for s in plain_steps) >= 8 * 144
    assert var_smooth < 0.6 * var_plain
    assert max(levels) < 1.0



def test_enhance_command_on_a_folder_and_a_recording(enhancer, held_out, field_dark, tmp_path):
    """`litmap enhance` as a user runs it: a folder of dark photos comes back enhanced, each exactly as the
    model gives it one at a time (the command runs frames side by side) and well above the raw frame; a dark
    recording gives every camera's frames, brighter, with a one-line error for a file that is neither."""
    import cv2
    from litmap_cli import litmap

    from recorder.recording import RecordingReader

    photos = tmp_path / "night"
    photos.mkdir()
    for k in range(3):
        cv2.imwrite(str(photos / f"dark{k}.png"), held_out.dark[k])
    litmap("enhance", photos, "-o", tmp_path / "bright", "--mode", "on")
    for k in range(3):
        out = cv2.imread(str(tmp_path / "bright" / f"dark{k}.png"))
        assert np.array_equal(out, enhancer(held_out.dark[k]))
        assert psnr(out, held_out.light[k]) > psnr(held_out.dark[k], held_out.light[k]) + 10

    result = litmap("enhance", field_dark.mcap, "-o", tmp_path / "frames", "--frames")
    with RecordingReader(field_dark.mcap) as reader:
        raw = {(msg.camera, msg.stamp_ns): brightness(cv2.imdecode(np.frombuffer(msg.data, np.uint8),
                                                                   cv2.IMREAD_COLOR)) for msg in reader.images()}
    dark = [key for key, level in raw.items() if level < 0.12]  # auto mode: the rig's dark threshold
    assert len(dark) >= 10
    assert f"{len(dark)} of {len(raw)} frames enhanced" in result.stdout
    assert sorted(p.relative_to(tmp_path / "frames") for p in (tmp_path / "frames").glob("*/*.jpg")) == \
        sorted(Path(camera) / f"{stamp}.jpg" for camera, stamp in raw)
    for camera, stamp in dark:
        assert brightness(cv2.imread(str(tmp_path / "frames" / camera / f"{stamp}.jpg"))) > 2 * raw[camera, stamp]
    (tmp_path / "notes.txt").write_text("not an image")
    bad = litmap("enhance", tmp_path / "notes.txt", "-o", tmp_path / "x", ok=False)
    assert "neither an image" in bad.stderr and "Traceback" not in bad.stderr
