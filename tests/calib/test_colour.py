"""`litmap calib colour`: the paper's per-channel fit on simulated charts (R², CIEDE2000), the four cameras
agreeing after correction, and a clear refusal when there is no chart."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from litmap_cli import litmap

from calib.chart import ciede2000
from calib.rig import load_rig
from recorder.sim import default_rig, simulate_chart

CAMERAS = ("cam_front", "cam_left", "cam_back", "cam_right")
WEBCAM_R2, WEBCAM_DELTA_E = 0.975, 2.5  # a webcam chart: measured R² ≥ 0.984, CIEDE2000 5.35 → 1.22


@pytest.fixture(scope="module")
def charts(tmp_path_factory):
    """One chart image per camera under the same 480 lx light, each camera's fit written to one rig."""
    root = tmp_path_factory.mktemp("charts")
    rig = root / "rig.yaml"
    fits, truth = {}, default_rig(0)
    for k, cam in enumerate(CAMERAS):
        simulate_chart(truth.camera(cam), root / cam, count=1)  # what `litmap sim chart` writes, in-process
        args = ["--rig", rig] if k else ["-o", rig]
        out = litmap("calib", "colour", "--camera", cam, root / cam, *args, "--report", root / f"report_{cam}",
                     "--json")
        fits[cam] = json.loads(out.stdout)
    return root, rig, fits


def test_fit_per_channel_reaches_r2_099(charts):
    _root, rig, fits = charts
    for cam, fit in fits.items():
        assert fit["patches_used"] >= 20, cam
        assert min(fit["r2"]) >= 0.99, (cam, fit["r2"])
        assert fit["delta_e_after_median"] < fit["delta_e_before_median"], cam
        written = load_rig(rig).camera(cam)
        assert np.allclose(written.colour_gains, fit["gains"], atol=1e-5)
        assert np.allclose(written.colour_offsets, fit["offsets"], atol=1e-5)


def test_cameras_agree_with_each_other_after_correction(charts):
    """Median CIEDE2000 between every two cameras' views of the same patches, before and after."""
    _root, _rig, fits = charts
    measured = {c: np.array([p["measured"] for p in f["patches"]]) for c, f in fits.items()}
    corrected = {c: np.clip(m * np.array(fits[c]["gains"]) + np.array(fits[c]["offsets"]), 0, 1)
                 for c, m in measured.items()}
    before = np.median([ciede2000(measured[a], measured[b]) for a, b in itertools.combinations(CAMERAS, 2)])
    after = np.median([ciede2000(corrected[a], corrected[b]) for a, b in itertools.combinations(CAMERAS, 2)])
    assert after < before
    print(f"median CIEDE2000 between cameras: {before:.2f} before, {after:.2f} after")
    assert after < 1.0 < before, (before, after)


def test_a_webcam_chart_fits_through_its_whole_chain(tmp_path):
    """A field profile's webcam: its chart frame comes through crosstalk, white balance, ISP and JPEG (`litmap sim
    chart --profile field`), and the per-channel fit still brings the patches near the reference."""
    chart = tmp_path / "chart"
    litmap("sim", "chart", "--camera", "cam_left", "--count", "1", "--profile", "field", chart)
    fit = json.loads(litmap("calib", "colour", "--camera", "cam_left", chart, "-o", tmp_path / "rig.yaml",
                            "--json").stdout)
    print(f"webcam chart: R² {fit['r2']}, CIEDE2000 {fit['delta_e_before_median']:.2f} before, "
          f"{fit['delta_e_after_median']:.2f} after")
    assert fit["patches_used"] >= 20
    assert min(fit["r2"]) >= WEBCAM_R2
    assert fit["delta_e_after_median"] < WEBCAM_DELTA_E < fit["delta_e_before_median"]


def test_report_has_the_regression_figure(charts):
    root, _rig, _fits = charts
    assert {p.name for p in (root / "report_cam_front").iterdir()} >= {
        "regression.png", "patches.png", "chart_found.png", "report.json"}


def test_images_without_a_chart_are_refused_with_the_cause(tmp_path, shared_data):
    """A street photo (nothing like a chart) and a checkerboard (grey squares the detector may take for one)."""
    for photo in (shared_data / "lidar_camera_pjlab" / "ours_3" / "calib.png",
                  shared_data / "checkerboard_opencv" / "left01.jpg"):
        result = litmap("calib", "colour", "--camera", "left", photo, "-o", tmp_path / "rig.yaml", ok=False)
        assert result.stderr.startswith("litmap: error: no 24-patch chart found"), result.stderr
        assert result.stderr.count("\n") == 1 and "--corners" in result.stderr
        assert not (tmp_path / "rig.yaml").exists()


def test_corners_that_are_not_a_chart_are_refused_not_written(charts, tmp_path):
    """--corners on the wall beside the chart: 24 samples of one grey fit the reference with R² near 0, which
    once went into the rig as the camera's colour correction."""
    root, _rig, _fits = charts
    result = litmap("calib", "colour", "--camera", "cam_front", root / "cam_front", "--corners",
                    "20,20,120,20,20,90,120,90", "-o", tmp_path / "rig.yaml", ok=False)
    assert result.stderr.startswith("litmap: error: no 24-patch chart found") and "R²" in result.stderr
    assert result.stderr.count("\n") == 1 and not (tmp_path / "rig.yaml").exists()


def test_a_recording_of_a_webcam_chart_fits_as_its_photos_do(tmp_path):
    """The recording path: a field webcam's chart frames as its MJPEG stream in an MCAP with no LiDAR, each
    with the exposure message the recorder writes, between frames of no chart. `calib colour REC.mcap` finds
    the chart itself and fits what the same JPEG frames given as photos fit, exposure included."""
    import cv2
    import yaml

    from recorder.recording import RecordingWriter

    chart = tmp_path / "chart"
    litmap("sim", "chart", "--camera", "cam_left", "--count", "2", "--profile", "field", chart)
    views = yaml.safe_load((chart / "chart.yaml").read_text())["views"]
    photos, rec, t, dt = tmp_path / "photos", tmp_path / "chart.mcap", 1_700_000_000 * 10**9, 10**9 // 30
    photos.mkdir()
    with RecordingWriter(rec) as w:
        blank = cv2.imencode(".jpg", np.full((720, 1280, 3), 90, np.uint8))[1].tobytes()
        for k, view in enumerate(views):
            jpeg = cv2.imencode(".jpg", cv2.imread(str(chart / view["image"])), [cv2.IMWRITE_JPEG_QUALITY, 92])[1]
            (photos / f"chart_{k}.jpg").write_bytes(jpeg.tobytes())
            for i in range(15):  # every 5th frame is looked at: 3 a hold, after 5 without a chart
                data = b"\xff\xd8 cut short" if i == 0 and k == 0 else blank if i < 5 else jpeg.tobytes()  # damaged
                w.write_compressed_image("cam_left", data, t)
                w.write_camera_exposure("cam_left", t, view["exposure_s"], view.get("gain", 1.0))
                t += dt
    (photos / "chart.yaml").write_text(yaml.safe_dump(
        {"views": [{"image": f"chart_{k}.jpg", "exposure_s": v["exposure_s"], "gain": v.get("gain", 1.0)}
                   for k, v in enumerate(views)]}))
    from_rec = json.loads(litmap("calib", "colour", "--camera", "cam_left", rec, "-o", tmp_path / "a.yaml",
                                 "--json").stdout)
    from_photos = json.loads(litmap("calib", "colour", "--camera", "cam_left", photos, "-o", tmp_path / "b.yaml",
                                    "--json").stdout)
    print(f"\nwebcam chart from a recording: R² {from_rec['r2']}, CIEDE2000 {from_rec['delta_e_before_median']:.2f} "
          f"-> {from_rec['delta_e_after_median']:.2f}; from its photos {from_photos['delta_e_after_median']:.2f}")
    assert from_rec["patches_used"] >= 20 and min(from_rec["r2"]) >= WEBCAM_R2
    assert from_rec["delta_e_after_median"] < WEBCAM_DELTA_E < from_rec["delta_e_before_median"]
    assert np.allclose(from_rec["gains"], from_photos["gains"], rtol=1e-6)
    assert np.allclose(from_rec["offsets"], from_photos["offsets"], atol=1e-6)
    a, b = (load_rig(tmp_path / n).camera("cam_left") for n in ("a.yaml", "b.yaml"))
    assert a.colour_exposure_s is not None and np.isclose(a.colour_exposure_s, b.colour_exposure_s)


def _views(rgb: np.ndarray):
    from calib.colour import ChartView

    return [ChartView("synthetic", np.zeros((24, 4, 2)), rgb, np.zeros((24, 3)), np.zeros(24, bool))]


def test_the_fit_gate_takes_the_matrix_when_asked_and_names_a_grey_camera():
    """A camera whose channels are mixed fits its chart only through a 3×3 matrix (per channel R² 0.30, 0.44,
    0.95): --matrix is written, the per-channel fit alone is refused; a camera that gives R = G = B is told
    that this may be why."""
    from calib.chart import reference_srgb
    from calib.colour import ColourError, fit_colour

    ref = reference_srgb("xrite2014")
    crosstalk = np.array([[0.1, 0.8, 0.1], [0.45, 0.1, 0.45], [0.1, 0.1, 0.8]])  # red reads mostly green, ...
    measured = ref @ crosstalk.T
    fit = fit_colour(_views(measured), "cam", matrix=True)
    assert min(fit.r2_matrix) > 0.999 and min(fit.r2) < 0.5
    with pytest.raises(ColourError, match="no 24-patch chart found"):
        fit_colour(_views(measured), "cam")
    grey = np.repeat(ref @ np.array([0.299, 0.587, 0.114]), 3).reshape(24, 3)
    with pytest.raises(ColourError, match="is grey .R = G = B.: a greyscale camera"):
        fit_colour(_views(grey), "cam", matrix=True)
