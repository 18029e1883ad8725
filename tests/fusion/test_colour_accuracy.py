"""Colour accuracy against the simulator's truth, beside the paper's Algorithm 1 on the same points.

Both methods' colours have each camera's true response and the frame's exposure undone before scoring
(`recorder.sim.scoring`; on the field profile also the lamps' light at each point, the webcam's white
balance, flicker, vignetting and channel mixing), so what is compared is where a colour came from: the
right pixel of the right camera, and not an occluder's.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from calib.coverage import blind_radius
from fusion.algorithm1 import algorithm1
from fusion.colour import FrameColour
from fusion.colourise import ColouriseOptions, camera_views, colourise
from recorder.sim import default_rig, load_truth
from recorder.sim.profile import profile_of
from recorder.sim.scoring import ColourScorer, ciede2000
from replay.streams import RecordingStreams


def colour_errors(recording, options_change=None, every_camera: bool = True, frame_scale: float = 1.0
                  ) -> dict[str, np.ndarray | float]:
    """Per-point CIEDE2000 of ours and of Algorithm 1 on points both coloured, and our coverage beyond the
    blind radius, over every full rotation of a recording made with the true rig. With `every_camera`
    False (the field profile's webcams, whose frames a rotation often lacks), every rotation with a frame
    counts, and the coverage is of the points a camera with a frame has in view; `missing` is then the
    share of rotations × cameras without a frame. `frame_scale`: the share of their size frames decode at
    (Algorithm 1 is given the same frames)."""
    scorer = ColourScorer(recording)
    rig = default_rig(scorer.doc["seed"], profile=profile_of(scorer.doc)).rig
    streams = RecordingStreams(recording, rig=rig, frame_scale=frame_scale)
    options = ColouriseOptions.for_model(streams.model)
    if options_change:
        options = replace(options, **options_change)
    plain = {c.name: FrameColour() for c in rig.cameras}
    names = tuple(c.name for c in rig.cameras)
    radius = blind_radius(rig)
    ours, anchor, far_coloured, far_total, slots, missing = [], [], 0, 0, 0, 0
    for rotation in streams.rotations():
        if not rotation.frames or (every_camera and len(rotation.frames) < len(rig.cameras)):
            continue  # (the last, partial rotation after the cameras stopped)
        scan = rotation.scan
        coloured, _ = colourise(scan, rig.cameras, rotation.frames, colour=plain, options=options)
        rgb1, col1, cam1 = algorithm1(scan, rig.cameras, rotation.frames)
        truth = scorer.truth(scan)
        light = scorer.light(scan)
        stamps = {n: f.stamp for n, f in rotation.frames.items()}
        both = coloured.coloured & col1
        ours.append(ciede2000(scorer.albedo_colour(coloured.rgb, coloured.camera, coloured.cameras, stamps, scan,
                                                   light)[both], truth[both]))
        anchor.append(ciede2000(scorer.albedo_colour(rgb1, cam1, names, stamps, scan, light)[both], truth[both]))
        far = np.hypot(scan.xyz[:, 0], scan.xyz[:, 1]) > radius
        if not every_camera:  # only what a camera with a frame has in view can be coloured
            cams = [c for c in rig.cameras if c.name in rotation.frames]
            views = camera_views(scan, cams, options, [rotation.frames[c.name].stamp for c in cams])
            far &= np.any([v.in_view for v in views], axis=0)
        slots += len(rig.cameras)
        missing += len(rig.cameras) - len(rotation.frames)
        far_coloured += int(coloured.coloured[far].sum())
        far_total += int(far.sum())
    return {"ours": np.concatenate(ours), "anchor": np.concatenate(anchor), "coverage": far_coloured / far_total,
            "missing": missing / slots}


@pytest.fixture(scope="module")
def light_errors(light):
    return colour_errors(light.mcap)


def test_light_colours_beat_algorithm1_and_cover_the_scan(light_errors):
    ours, anchor = light_errors["ours"], light_errors["anchor"]
    print(f"LIGHT median ΔE00 ours {np.median(ours):.2f} (p90 {np.percentile(ours, 90):.2f}), Algorithm 1 "
          f"{np.median(anchor):.2f} (p90 {np.percentile(anchor, 90):.2f}); coverage {light_errors['coverage']:.5f}")
    assert len(ours) > 100_000
    assert 4.0 < np.median(anchor) < 7.5  # the anchor is what the issue measured (5.7): the scoring holds
    assert np.median(ours) <= 0.75 * np.median(anchor)  # the target
    assert np.percentile(ours, 90) <= np.percentile(anchor, 90)
    assert light_errors["coverage"] >= 0.999


def test_the_limited_wide_chroma_is_what_beats_algorithm1(light, light_errors):
    """The plain 3×3 mean with our projection, snapping, occlusion and best view gives 0.91× of Algorithm 1's
    error; chroma from the wider grid (limited to 3 levels, so that a real photo's colours stay) is the rest."""
    plain = colour_errors(light.mcap, {"chroma_taps": ()})
    unlimited = colour_errors(light.mcap, {"chroma_limit": np.inf})
    ours, anchor = (np.median(light_errors[k]) for k in ("ours", "anchor"))
    print(f"LIGHT median ΔE00: plain 3×3 {np.median(plain['ours']):.2f}, wide chroma unlimited "
          f"{np.median(unlimited['ours']):.2f}, limited (default) {ours:.2f}; Algorithm 1 {anchor:.2f}")
    assert 0.85 * anchor <= np.median(plain["ours"]) <= 0.93 * anchor
    assert np.median(unlimited["ours"]) <= ours < np.median(plain["ours"]) - 0.5


def test_frames_read_at_half_size_colour_about_as_well(light, light_errors, field_light):
    """The replay decodes frames at half their size by default (JPEG's scaled decode: a quarter of the pixels to
    make): fusion projects into the camera as calibrated and reads each frame where the points land in it, so
    the same points are coloured. Their colour error against the truth (median ΔE00, measured): the ideal
    cameras' sharp frames 4.48 against 4.19 as recorded (the 3 × 3 box then spans 6 × 6 of the camera's
    pixels); the field webcams', which their ISP and JPEG have already smoothed, 3.57 against 3.62."""
    half = colour_errors(light.mcap, frame_scale=0.5)
    full = np.median(light_errors["ours"])
    field = {s: colour_errors(field_light.mcap, every_camera=False, frame_scale=s) for s in (1.0, 0.5)}
    print(f"LIGHT median ΔE00, frames at half size {np.median(half['ours']):.2f}, as recorded {full:.2f}; "
          f"coverage {half['coverage']:.5f} against {light_errors['coverage']:.5f}; field webcams "
          f"{np.median(field[0.5]['ours']):.2f} against {np.median(field[1.0]['ours']):.2f}")
    assert len(half["ours"]) == len(light_errors["ours"])  # (Algorithm 1 too colours the same points)
    assert half["coverage"] == light_errors["coverage"] and field[0.5]["coverage"] == field[1.0]["coverage"]
    assert np.median(half["ours"]) < full + 0.35
    assert np.median(field[0.5]["ours"]) < np.median(field[1.0]["ours"]) + 0.1


def test_field_colours_beat_algorithm1_too(field_light):
    """The same figures on the field profile (lamps with falloff and shadows, webcams with ISP, latency and
    drops, LiDAR dropouts and biases), beside the ideal ones above. The webcams' ISP already blurs chroma,
    so the wider chroma gains less here; the frames a rotation lacks (the stamps' latency puts many beyond
    the 16 ms window) leave their points uncoloured, and are counted apart."""
    field = colour_errors(field_light.mcap, every_camera=False)
    ours, anchor = field["ours"], field["anchor"]
    print(f"field LIGHT median ΔE00 ours {np.median(ours):.2f} (p90 {np.percentile(ours, 90):.2f}), Algorithm 1 "
          f"{np.median(anchor):.2f} (p90 {np.percentile(anchor, 90):.2f}), {np.median(ours) / np.median(anchor):.3f}×; "
          f"coverage of what cameras with a frame see {field['coverage']:.5f}; "
          f"rotations × cameras without a frame {field['missing']:.2f}")
    assert len(ours) > 50_000
    assert 2.0 < np.median(anchor) < 7.5  # the lamps, white balance and mixing undone: the scoring holds
    assert np.median(ours) <= 0.97 * np.median(anchor)
    assert np.percentile(ours, 90) <= np.percentile(anchor, 90)
    assert field["coverage"] >= 0.995


def test_points_the_lens_folds_back_into_the_image_are_not_painted(light):
    """Through a strong lens's polynomial (OpenCV's `projectPoints` with the camera's D) points far outside
    the field of view land back inside the image; litmap culls them at the radius where the polynomial
    stops growing, so no camera colours a point from where its lens cannot see."""
    import cv2

    from calib.camera import max_valid_radius

    rig = default_rig(load_truth(light.mcap)[0]["seed"]).rig
    streams = RecordingStreams(light.mcap, rig=rig)
    rotation = next(r for r in streams.rotations() if len(r.frames) == len(rig.cameras))
    scan = rotation.scan
    coloured, _ = colourise(scan, rig.cameras, rotation.frames, options=ColouriseOptions.for_model(streams.model))
    folded_total = 0
    for i, cam in enumerate(rig.cameras):
        t = cam.T_cam_lidar
        pc = scan.xyz.astype(np.float64) @ t[:3, :3].T + t[:3, 3]
        front = pc[:, 2] > 0.05
        uv = cv2.projectPoints(pc[front], np.zeros(3), np.zeros(3), cam.K, cam.D)[0].reshape(-1, 2)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        radius = np.hypot(pc[front, 0], pc[front, 1]) / pc[front, 2]
        folded = np.flatnonzero(front)[inside & (radius > max_valid_radius(cam.D, cam.model))]
        print(f"{cam.name}: {len(folded)} points beyond the lens's valid radius that its polynomial puts in the "
              f"image; litmap colours {int((coloured.camera[folded] == i).sum())} of them from it")
        assert not (coloured.camera[folded] == i).any()
        folded_total += len(folded)
    assert folded_total > 50  # the rig's lenses do fold points back (the issue counted 405 for cam_front)
