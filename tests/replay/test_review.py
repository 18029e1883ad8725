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
