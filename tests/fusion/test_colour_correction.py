"""Colour correction and exposure normalisation: the rig's calibration and each frame's exposure make one
surface one colour whichever camera sees it, and that colour the surface's own."""

from __future__ import annotations

import numpy as np
import pytest

from fusion.colour import FrameColour, frame_colour
from fusion.colourise import ColouriseOptions, colourise
from recorder.sim import default_rig
from recorder.sim.scoring import ColourScorer, ciede2000
from replay.streams import RecordingStreams


@pytest.fixture(scope="module")
def light_rotations(light):
    scorer = ColourScorer(light.mcap)
    rig = default_rig(scorer.doc["seed"]).rig
    streams = RecordingStreams(light.mcap, rig=rig)
    rotations = [r for r in streams.rotations() if len(r.frames) == 4][:4]
    return scorer, rig, ColouriseOptions.for_model(streams.model), rotations


def _errors(light_rotations, exposure: bool) -> np.ndarray:
    scorer, rig, options, rotations = light_rotations
    out = []
    for rot in rotations:
        colours = {n: frame_colour(rig.camera(n), f, None) if exposure else FrameColour.for_camera(rig.camera(n))
                   for n, f in rot.frames.items()}
        cs, _ = colourise(rot.scan, rig.cameras, rot.frames, colour=colours, options=options)
        out.append(ciede2000(cs.rgb[cs.coloured] / 255.0, scorer.truth(rot.scan)[cs.coloured]))
    return np.concatenate(out)


def test_the_pipelines_own_colours_match_the_surfaces(light_rotations):
    with_step, without = _errors(light_rotations, True), _errors(light_rotations, False)
    print(f"median ΔE00 to the true colour: with the exposure step {np.median(with_step):.2f}, "
          f"without {np.median(without):.2f}")
    assert np.median(with_step) < 6.5
    assert np.median(without) > 2.0 * np.median(with_step)


def test_a_change_of_exposure_leaves_the_colours(light_rotations):
    """The same view exposed at the auto-exposure's choice and at 2.5× that (as when auto-exposure reacts to
    a lamp leaving the view): with the exposure step the colours stay, without it they jump."""
    from dataclasses import replace

    import cv2

    from calib.types import CameraFrame
    from recorder.sim import CameraSim, build_scene, make_trajectory

    scorer, rig, options, rotations = light_rotations
    rot = rotations[0]
    truth = default_rig(scorer.doc["seed"]).camera("cam_left")
    sim = CameraSim(truth, build_scene(scorer.doc["scene"]["seed"]))
    render = sim.render(make_trajectory("eval", 1.0).poses(0.0), ids=False)
    auto = sim.auto_exposure(render.linear, scorer.lux)
    frames = []
    for factor in (1.0, 2.5):
        exposure = replace(auto, exposure_s=auto.exposure_s * factor, signal_per_albedo=auto.signal_per_albedo * factor)
        image = sim.expose(*sim.sensor_model(render.linear, exposure), np.random.default_rng(1))
        image = cv2.imdecode(np.frombuffer(sim.encode(image), np.uint8), cv2.IMREAD_COLOR)
        frames.append(CameraFrame("cam_left", rot.scan.stamp, image, exposure.exposure_s, exposure.gain))
    cam = rig.camera("cam_left")
    results = {}
    for step in (True, False):
        got = []
        for frame in frames:
            fc = frame_colour(cam, frame, None) if step else FrameColour.for_camera(cam)
            cs, _ = colourise(rot.scan, (cam,), {"cam_left": frame}, colour={"cam_left": fc}, options=options)
            got.append(cs)
        both = got[0].coloured & got[1].coloured
        unclipped = (got[1].rgb[both] < 250).all(1) if step else slice(None)
        results[step] = ciede2000(got[0].rgb[both][unclipped] / 255.0, got[1].rgb[both][unclipped] / 255.0)
    print(f"same view at 1× and 2.5× exposure: median ΔE00 between them {np.median(results[True]):.2f} with the "
          f"exposure step, {np.median(results[False]):.2f} without")
    assert np.median(results[True]) < 3.0  # noise, JPEG and 8-bit steps differ between the two frames
    assert np.median(results[False]) > 5 * np.median(results[True])
