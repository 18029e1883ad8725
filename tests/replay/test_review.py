"""`litmap review` writes a Rerun file holding every scan; read back with rerun's own chunk reader."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from recorder.velodyne import assemble_scans, get_model
from replay.review import intensity_colours, write_review
from replay.source import open_lidar


def test_review_file_holds_every_scan(shared_data: Path, tmp_path: Path) -> None:
    import rerun.chunk as rc

    pcap = shared_data / "velodyne" / "vlp-16-test-90deg-1-50-frames.pcap"
    out = tmp_path / "vlp16.rrd"
    report = write_review(pcap, out, model="VLP-16")
    raw, stamps = next(open_lidar(pcap).batches())
    scans = list(assemble_scans(raw, stamps, get_model("VLP-16")))
    assert report.scans == len(scans) == 51 and report.points == sum(len(s) for s in scans)
    rows, sizes = 0, []
    for chunk in rc.RrdReader(out).stream():
        if chunk.entity_path == "/world/lidar/scan":
            batch = chunk.to_record_batch()
            rows += chunk.num_rows
            sizes += [len(p) for p in batch.column("Points3D:positions").to_pylist()]
    assert rows == 51
    assert sorted(sizes) == sorted(len(s) for s in scans)


def test_intensity_colours_span_the_map() -> None:
    colours = intensity_colours(np.array([0, 50, 100], dtype=np.uint8))
    assert colours.shape == (3, 3) and colours.dtype == np.uint8
    assert len({tuple(c) for c in colours}) == 3


def test_damaged_frames_are_counted_not_logged(tmp_path: Path) -> None:
    """A cut JPEG (no end marker) and random bytes are left out with one warning per camera; whole frames,
    padded or not, are logged."""
    import cv2
    import rerun.chunk as rc

    from recorder.recording import RecordingWriter
    from replay.review import whole_image

    jpeg = cv2.imencode(".jpg", np.full((48, 64, 3), 90, np.uint8))[1].tobytes()
    png = cv2.imencode(".png", np.full((48, 64, 3), 90, np.uint8))[1].tobytes()
    assert whole_image(jpeg, "image/jpeg") and whole_image(jpeg + b"\0" * 100, "image/jpeg")
    assert whole_image(png, "image/png") and not whole_image(png[:-20], "image/png")
    from recorder.recording import RecordingReader
    from recorder.sim import simulate

    lidar, rec = tmp_path / "lidar.mcap", tmp_path / "cams.mcap"
    simulate(lidar, "eval", duration=0.3, seed=1, cameras=())
    frames = [jpeg, jpeg[: len(jpeg) // 2], bytes(np.random.default_rng(1).integers(0, 256, 500, np.uint8)),
              jpeg + b"\0" * 64]
    with RecordingReader(lidar) as r, RecordingWriter(rec) as w:
        t0 = None
        for msg in r.messages():
            t0 = msg.log_time_ns if t0 is None else t0
            w.write_raw(msg.topic, msg.schema_name, bytes(msg.data), msg.log_time_ns, msg.publish_time_ns)
        for k, data in enumerate(frames):
            w.write_compressed_image("cam", data, t0 + k * 33_000_000)
    report = write_review(rec, tmp_path / "cams.rrd")
    assert report.images == {"cam": 2}
    assert [p for p in report.problems if "not a whole image" in p] == [f"{rec}: 2 cam frames not a whole image "
                                                                         "(cut or damaged): not logged"]
    from recorder.liveview.layout import camera_entity

    logged = sum(chunk.num_rows for chunk in rc.RrdReader(tmp_path / "cams.rrd").stream()
                 if chunk.entity_path == "/" + camera_entity("cam").strip("/"))
    assert logged == 2
