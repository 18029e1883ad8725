"""`litmap calib intrinsics`: OpenCV's published result on its own samples, the simulator's truth on its boards,
and a clear refusal when there is no board."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from litmap_cli import litmap

from calib.rig import load_rig

RMS_WEBCAM_PX = 0.35  # the paper's 0.35 px; measured 0.105 on webcam boards
OPENCV = {"fx": 535.916, "cx": 342.283, "cy": 235.571, "rms": 0.393}  # left_intrinsics.yml


def _summary(result) -> dict:
    return json.loads(result.stdout)


def test_opencv_samples_match_opencvs_published_calibration(shared_data, tmp_path):
    folder = shared_data / "checkerboard_opencv"
    published = (folder / "left_intrinsics.yml").read_text()
    assert "5.3591573396163199e+02" in published  # the file the figures above come from
    rig = tmp_path / "rig.yaml"
    out = _summary(litmap("calib", "intrinsics", "--camera", "left", folder, "--board", "10x7", "--square", "0.025",
                          "--fix-aspect", "-o", rig, "--json"))
    for key in ("fx", "cx", "cy"):
        assert abs(out[key] - OPENCV[key]) / OPENCV[key] < 0.01, (key, out[key])
    assert out["fx"] == out["fy"]
    assert abs(out["rms_px"] - OPENCV["rms"]) <= 0.05
    assert out["views_used"] == 13
    cam = load_rig(rig).camera("left")
    assert (cam.width, cam.height) == (640, 480) and np.isclose(cam.K[0, 0], out["fx"])
    report = tmp_path / "rig-report" / "intrinsics-left"
    assert {p.name for p in report.iterdir()} >= {"corner_coverage.png", "residuals.png", "left.camera_info.yaml",
                                                  "report.json"}
    info = yaml.safe_load((report / "left.camera_info.yaml").read_text())
    assert info["image_width"] == 640 and np.isclose(info["camera_matrix"]["data"][0], out["fx"])
    assert out["principal_point_std_deg"][0] > 0


def test_simulated_boards_recover_the_true_intrinsics(tmp_path):
    boards = tmp_path / "boards"
    litmap("sim", "boards", "--camera", "cam_left", "--count", "12", boards)
    truth = yaml.safe_load((boards / "boards.yaml").read_text())
    k = np.array(truth["K"])
    human = litmap("calib", "intrinsics", "--camera", "cam_left", boards, "--board", "10x7", "--square", "0.04",
                   "-o", tmp_path / "rig.yaml").stdout
    assert "RMS" in human and "principal point" in human
    out = json.loads((tmp_path / "rig-report" / "intrinsics-cam_left" / "report.json").read_text())
    assert out["rms_px"] <= 0.35
    for key, true in (("fx", k[0, 0]), ("fy", k[1, 1]), ("cx", k[0, 2]), ("cy", k[1, 2])):
        assert abs(out[key] - true) / true < 0.005, (key, out[key], true)


def test_webcam_boards_recover_the_true_intrinsics(tmp_path):
    """A field profile's webcam (its ISP's denoise and sharpening, JPEG) still gives the intrinsics: what the
    demo calibrates from."""
    boards = tmp_path / "boards"
    litmap("sim", "boards", "--camera", "cam_right", "--count", "10", "--profile", "field", boards)
    truth = yaml.safe_load((boards / "boards.yaml").read_text())
    ideal = tmp_path / "ideal"
    litmap("sim", "boards", "--camera", "cam_right", "--count", "1", ideal)
    assert (boards / "board_000.png").read_bytes() != (ideal / "board_000.png").read_bytes()
    k = np.array(truth["K"])
    out = json.loads(litmap("calib", "intrinsics", "--camera", "cam_right", boards, "--board", "10x7", "--square",
                            "0.04", "-o", tmp_path / "rig.yaml", "--json").stdout)
    print(f"webcam boards: RMS {out['rms_px']:.3f} px, fx {out['fx']:.2f} (true {k[0, 0]:.2f}), "
          f"cx {out['cx']:.2f} ({k[0, 2]:.2f}), cy {out['cy']:.2f} ({k[1, 2]:.2f})")
    assert out["rms_px"] <= RMS_WEBCAM_PX
    for key, true in (("fx", k[0, 0]), ("fy", k[1, 1]), ("cx", k[0, 2]), ("cy", k[1, 2])):
        assert abs(out[key] - true) / true < 0.005, (key, out[key], true)


def test_images_without_a_board_are_refused_with_the_cause(tmp_path, shared_data):
    street = shared_data / "lidar_camera_pjlab" / "ours_2" / "calib.jpg"  # a real photo with no board in it
    result = litmap("calib", "intrinsics", "--camera", "front", street, "--board", "10x7", "--square", "0.04",
                    "-o", tmp_path / "rig.yaml", ok=False)
    assert result.stderr.startswith("litmap: error: ") and result.stderr.count("\n") == 1, result.stderr
    assert "no 10×7-square board found in the image" in result.stderr and "--board" in result.stderr
    assert not (tmp_path / "rig.yaml").exists()


def test_too_few_views_are_refused_with_the_count(tmp_path, shared_data):
    folder = shared_data / "checkerboard_opencv"
    three = [folder / f"left0{k}.jpg" for k in (1, 2, 3)]
    result = litmap("calib", "intrinsics", "--camera", "left", *three, "--board", "10x7", "--square", "0.025",
                    "-o", tmp_path / "rig.yaml", ok=False)
    assert result.stderr.startswith("litmap: error: only 3 usable views") and result.stderr.count("\n") == 1


@pytest.mark.parametrize("board, why", [("9", "COLSxROWS"), ("10x7", "--square")])
def test_bad_board_options_are_one_line(tmp_path, shared_data, board, why):
    args = ["--square", "-1"] if why == "--square" else ["--square", "0.025"]
    result = litmap("calib", "intrinsics", "--camera", "left", shared_data / "checkerboard_opencv", "--board", board,
                    *args, "-o", tmp_path / "rig.yaml", ok=False)
    assert result.stderr.startswith("litmap: error: ") and result.stderr.count("\n") == 1, result.stderr


def test_a_recording_of_the_opencv_samples_gives_opencvs_calibration(shared_data, tmp_path):
    """The recording path on real photos: OpenCV's 13 samples as one camera's MJPEG frames in an MCAP with no
    LiDAR (an intrinsics capture), each board held for 6 frames, swept into view between holds (motion-blurred
    frames) and a few frames with no board. `calib intrinsics REC.mcap` picks sharp, diverse frames itself and
    gives OpenCV's published calibration."""
    import cv2

    from recorder.recording import RecordingWriter

    photos = sorted((shared_data / "checkerboard_opencv").glob("left*.jpg"))
    rec, t, dt = tmp_path / "boards.mcap", 1_700_000_000 * 10**9, 10**9 // 30
    held = set()
    with RecordingWriter(rec) as w:
        for photo in photos:
            swept = cv2.imencode(".jpg", cv2.blur(cv2.imread(str(photo)), (25, 1)))[1].tobytes()
            for _ in range(3):
                w.write_compressed_image("left", swept, t)
                t += dt
            for _ in range(6):
                w.write_compressed_image("left", photo.read_bytes(), t)
                held.add(f"{rec.name}@{t * 1e-9:.3f}")
                t += dt
        grey = cv2.imencode(".jpg", np.full((480, 640, 3), 128, np.uint8))[1].tobytes()
        for k in range(5):  # two of them damaged in transfer: skipped like any frame without a board
            w.write_compressed_image("left", grey[: len(grey) // 3] if k < 2 else grey, t)
            t += dt
    out = _summary(litmap("calib", "intrinsics", "--camera", "left", rec, "--board", "10x7", "--square", "0.025",
                          "--fix-aspect", "-o", tmp_path / "rig.yaml", "--json"))
    print(f"\nrecording of OpenCV's samples: fx {out['fx']:.2f} cx {out['cx']:.2f} cy {out['cy']:.2f} RMS "
          f"{out['rms_px']:.3f} px over {out['views_used']} views; frames not used {out['frames_skipped']}")
    for key in ("fx", "cx", "cy"):
        assert abs(out[key] - OPENCV[key]) / OPENCV[key] < 0.01, (key, out[key])
    assert out["views_used"] >= 10 and out["rms_px"] <= OPENCV["rms"]
    report = json.loads((tmp_path / "rig-report" / "intrinsics-left" / "report.json").read_text())
    assert all(v["name"] in held for v in report["views"] if v["used"])  # never a swept frame
    assert out["frames_skipped"]["without a board"] >= 5
    assert load_rig(tmp_path / "rig.yaml").camera("left").width == 640
