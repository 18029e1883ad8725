"""`litmap calib latency`: each camera's stamp latency from a recording of the rig moving, against the
simulator's truth; a still recording is refused with the reason."""

from __future__ import annotations

import json

import numpy as np
from litmap_cli import litmap

from calib.rig import load_rig, save_rig
from recorder.sim import default_rig, load_truth
from recorder.sim.profile import profile_of
from replay.streams import RecordingStreams


def _true_rig(recording, path):
    truth, arrays = load_truth(recording)
    rig = default_rig(truth["seed"], profile=profile_of(truth)).rig.with_cameras([c["name"] for c in truth["cameras"]])
    save_rig(rig, path)
    return truth, arrays, rig


def test_latency_of_the_field_webcams_within_5_ms(field_walk, tmp_path):
    truth, arrays, rig = _true_rig(field_walk.mcap, tmp_path / "rig.yaml")
    result = litmap("calib", "latency", field_walk.mcap, "--rig", tmp_path / "rig.yaml", "-o", tmp_path / "timed.yaml",
                    "--json")
    summary = json.loads(result.stdout)
    timed = load_rig(tmp_path / "timed.yaml")
    for cam in truth["cameras"]:
        want = cam["field"]["latency_s"]
        got = summary["cameras"][cam["name"]]["latency_ms"] * 1e-3
        print(f"{cam['name']}: latency {1e3 * got:.1f} ms (true {1e3 * want:.1f} ms), "
              f"{summary['cameras'][cam['name']]['frames']} frames")
        assert abs(got - want) < 5e-3
        assert abs(timed.camera(cam["name"]).latency_s - got) < 1e-9
        scores = np.array(summary["cameras"][cam["name"]]["scores"])
        assert scores.max() > 1.2 * scores[0]  # a clear peak, not noise
    assert (tmp_path / "timed-report" / "latency" / "latency.png").stat().st_size > 10_000
    # with what it found, the frames the replay uses are timed at their capture, not at their arrival
    epoch = truth["epoch_ns"] * 1e-9
    off = {}
    for label, r in (("stamps", rig), ("found", timed)):
        errors = []
        for rot in RecordingStreams(field_walk.mcap, rig=r).rotations():
            for n, f in rot.frames.items():  # the truth row of the frame as recorded, and the capture it shows
                k = int(np.nanargmin(np.abs(arrays[f"{n}/stamp_t"] - (f.stamp + r.camera(n).latency_s - epoch))))
                capture = arrays[f"{n}/capture_t"][int(arrays[f"{n}/content_of"][k])]
                errors.append(abs(f.stamp - epoch - capture))
        off[label] = np.median(errors)
    print(f"frame time − capture, median: {1e3 * off['stamps']:.1f} ms by the stamps, {1e3 * off['found']:.1f} ms "
          "with the latencies found")
    assert off["stamps"] > 0.015 and off["found"] < 0.005


def test_a_still_rig_tells_no_latency(field_light, tmp_path):
    _true_rig(field_light.mcap, tmp_path / "rig.yaml")
    before = (tmp_path / "rig.yaml").read_text()
    result = litmap("calib", "latency", field_light.mcap, "--rig", tmp_path / "rig.yaml")
    assert "not found: 0 frames while the rig moved" in result.stdout
    assert "rig: unchanged" in result.stdout
    assert (tmp_path / "rig.yaml").read_text() == before


def test_a_latency_beyond_the_search_is_refused_not_clipped(field_walk, tmp_path):
    """cam_right stamps 54 ms late: searched up to 30 ms only, its best lag is the last one tried, which is no
    latency; cam_left's 21 ms is found as before."""
    _true_rig(field_walk.mcap, tmp_path / "rig.yaml")
    result = litmap("calib", "latency", field_walk.mcap, "--rig", tmp_path / "rig.yaml", "-o", tmp_path / "out.yaml",
                    "--max-lag", "30")
    assert "cam_right: not found: the best lag is the longest searched (30 ms): search further (--max-lag)" \
        in result.stdout
    timed = load_rig(tmp_path / "out.yaml")
    assert timed.camera("cam_right").latency_s == 0.0 and 0.015 < timed.camera("cam_left").latency_s < 0.026
