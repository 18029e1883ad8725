"""Colour correction and exposure normalisation: the rig's calibration and each frame's exposure make one
surface one colour whichever camera sees it, and that colour the surface's own."""

from __future__ import annotations

import numpy as np
import pytest

from fusion.colour import FrameColour, frame_colour
from fusion.colourise import ColouriseOptions, colourise
from recorder.sim import default_rig, load_truth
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


def _between_cameras(rig, options, rotation, colours) -> np.ndarray:
    """ΔE00 between the colours two cameras give the same points (every pair, the points both see)."""
    from fusion.overlap import shared_colours

    cams = [c for c in rig.cameras if c.name in rotation.frames]
    views, rgb = shared_colours(rotation.scan, cams, rotation.frames, colours, options)
    found = [ciede2000(rgb[a][both] / 255.0, rgb[b][both] / 255.0)
             for a in range(len(cams)) for b in range(a + 1, len(cams))
             if (both := views[a].visible & views[b].visible).sum() >= 50]
    return np.concatenate(found) if found else np.zeros(0)


@pytest.mark.parametrize("which", ["light", "field_light"])
def test_cameras_without_exposure_are_balanced_by_what_they_share(request, which):
    """Frames with their exposure taken away: the gains found from the points two cameras share are the
    ratios their exposures give (ideal profile: within 3 %; the field's webcams, whose white balance and
    vignetting differ, within 25 %), and the cameras' colours of the same points agree about as well as
    with the exposures themselves, far better than with nothing where auto-exposure sets the cameras
    apart (the field's webcams; the ideal cameras' exposures differ by a few per cent)."""
    from dataclasses import replace

    from fusion.overlap import overlap_gains

    recording = request.getfixturevalue(which)
    rig = default_rig(load_truth(recording.mcap)[0]["seed"]).rig
    streams = RecordingStreams(recording.mcap, rig=rig)
    options = ColouriseOptions.for_model(streams.model)
    rotations = [r for r in streams.rotations() if len(r.frames) >= 2][:4]
    worst, spread = 0.0, {"exposure": [], "overlap": [], "nothing": []}
    for rot in rotations:
        exposed = {n: frame_colour(rig.camera(n), f, None) for n, f in rot.frames.items()}
        bare = {n: replace(f, exposure_s=None, gain=None) for n, f in rot.frames.items()}
        nothing = {n: FrameColour.for_camera(rig.camera(n)) for n in bare}
        gains = overlap_gains(rot.scan, rig.cameras, bare, nothing, options)
        assert len(gains) >= 2
        names = sorted(gains)
        for a in names:
            for b in names:  # the ratio of two gains is what the exposures say it is
                found = np.log(gains[a] / gains[b])
                truth = np.log(exposed[a].exposure_scale / exposed[b].exposure_scale)
                worst = max(worst, abs(found - truth))
        balanced = {n: FrameColour.for_camera(rig.camera(n), gains.get(n, 1.0)) for n in bare}
        bare_rotation = replace(rot, frames=bare)
        for key, colours in (("exposure", exposed), ("overlap", balanced), ("nothing", nothing)):
            spread[key].append(_between_cameras(rig, options, bare_rotation, colours))
    med = {k: float(np.median(np.concatenate(v))) for k, v in spread.items()}
    print(f"{which}: gains from shared points within {100 * (np.exp(worst) - 1):.1f} % of the exposures' ratios; "
          f"median ΔE00 between cameras on shared points: exposures {med['exposure']:.2f}, shared points "
          f"{med['overlap']:.2f}, nothing {med['nothing']:.2f}")
    assert worst < (np.log(1.03) if which == "light" else np.log(1.25))
    assert med["overlap"] <= 1.1 * med["exposure"] + 0.2
    assert med["overlap"] <= med["nothing"]
    if which == "field_light":  # webcams' auto-exposure: the same wall 1.5× brighter in one camera
        assert med["overlap"] < 0.7 * med["nothing"]


def test_a_recording_without_exposures_is_balanced_in_the_replay(field_light, tmp_path):
    """The pipeline on a copy of a recording without its exposure messages (as a bag from another recorder
    comes): each camera's balancing gain settles at the ratio the exposures would have given, it says so
    once per camera, and colours as many points."""
    from recorder.recording import RecordingReader, RecordingWriter
    from recorder.recording.schemas import EXPOSURE_TOPIC_SUFFIX
    from replay.pipeline import Pipeline

    bare = tmp_path / "no_exposure.mcap"
    with RecordingReader(field_light.mcap) as reader, RecordingWriter(bare) as writer:
        for name, data in reader.metadata().items():
            writer.add_metadata(name, data)
        for m in reader.messages():
            if not m.topic.endswith(EXPOSURE_TOPIC_SUFFIX):
                writer.write_raw(m.topic, m.schema_name, bytes(m.data), m.log_time_ns, m.publish_time_ns)
    rig = default_rig(load_truth(field_light.mcap)[0]["seed"]).rig
    runs = {}
    for label, path in (("exposures", field_light.mcap), ("none", bare)):
        pipeline = Pipeline.open(path, rig, mapping=False)
        steps = list(pipeline.run())
        runs[label] = (pipeline, steps)
    pipeline, steps = runs["none"]
    assert all(f.exposure_s is None for s in steps for f in s.rotation.frames.values())
    assert len(pipeline.balance) >= 3
    told = [p for p in pipeline.streams.problems if "reports no exposure" in p]
    assert len(told) == len(pipeline.balance)
    # the exposures' own ratios, over the recording (geometric mean per camera)
    scales: dict[str, list[float]] = {}
    for step in runs["exposures"][1]:
        for n, f in step.rotation.frames.items():
            scales.setdefault(n, []).append(np.log(frame_colour(rig.camera(n), f, None).exposure_scale))
    names = sorted(pipeline.balance)
    found = np.array([pipeline.balance[n] for n in names])
    truth = np.array([np.mean(scales[n]) for n in names])
    found, truth = found - found.mean(), truth - truth.mean()
    print("balancing gains " + ", ".join(f"{n} {np.exp(a):.3f} (exposures {np.exp(b):.3f})"
                                         for n, a, b in zip(names, found, truth)))
    assert np.abs(found - truth).max() < np.log(1.25)
    coloured = [sum(s.stats.coloured for s in runs[k][1]) for k in ("exposures", "none")]
    assert coloured[1] == coloured[0]


def test_an_exposure_that_cannot_be_is_no_exposure():
    """A NaN, infinite or sub-microsecond exposure from a faulty driver or file is taken as none reported
    (the camera is then balanced from what it shares), never turned into a NaN colour scale."""
    from calib.types import CameraFrame
    from fusion.colour import exposure_product

    image = np.zeros((4, 4, 3), np.uint8)
    for bad in (float("nan"), float("inf"), 1e-9, 0.0, -0.01):
        assert exposure_product(CameraFrame("c", 0.0, image, bad, 2.0)) is None
    assert exposure_product(CameraFrame("c", 0.0, image, 0.01, float("nan"))) == 0.01  # gain unknown: 1×
    assert exposure_product(CameraFrame("c", 0.0, image, 0.01, 4.0)) == 0.04
