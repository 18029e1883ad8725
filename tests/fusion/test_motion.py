"""A moving rig: with a pose function each point is projected from where the LiDAR was when it fired into
where the camera was at the frame's time; without it, points fired away from the frame land off target."""

from __future__ import annotations

import numpy as np

from fusion.colour import FrameColour
from fusion.colourise import ColouriseOptions, colourise
from recorder.sim import default_rig
from recorder.sim.scoring import ColourScorer, ciede2000
from replay.streams import RecordingStreams


def test_poses_keep_colours_on_target_while_moving(walk):
    scorer = ColourScorer(walk.mcap)
    rig = default_rig(scorer.doc["seed"]).rig
    streams = RecordingStreams(walk.mcap, rig=rig)
    options = ColouriseOptions.for_model(streams.model)
    plain = {c.name: FrameColour() for c in rig.cameras}

    def poses(t: np.ndarray) -> np.ndarray:
        return scorer.trajectory.poses(np.clip(np.asarray(t) - scorer.epoch_s, 0, scorer.trajectory.duration))

    rotations = [r for r in streams.rotations() if len(r.frames) == 4]
    late = rotations[len(rotations) // 2:]  # once the rig is moving
    results = {}
    for label, fn in (("with poses", poses), ("still", None)):
        errors = []
        for rot in late:
            cs, _ = colourise(rot.scan, rig.cameras, rot.frames, colour=plain, poses=fn, options=options)
            stamps = {n: f.stamp for n, f in rot.frames.items()}
            got = scorer.albedo_colour(cs.rgb, cs.camera, cs.cameras, stamps)
            errors.append(ciede2000(got[cs.coloured], scorer.truth(rot.scan)[cs.coloured]))
        results[label] = np.concatenate(errors)
    speed = np.linalg.norm(np.diff(scorer.trajectory.poses(np.array([0.9, 1.0]))[:, :3, 3], axis=0)) / 0.1
    print(f"rig at {speed:.2f} m/s: median ΔE00 with poses {np.median(results['with poses']):.2f}, "
          f"without {np.median(results['still']):.2f}")
    assert speed > 0.2
    assert np.median(results["with poses"]) < 0.9 * np.median(results["still"])
