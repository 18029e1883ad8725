"""The shared VLP-16 capture, sent with `litmap replay-udp` and recorded: every packet back, byte-identical."""

from __future__ import annotations

import numpy as np
import pytest
from litmap_cli import litmap
from record_harness import RecorderProcess, free_udp_ports, read_packets, recorded_files, rig_file

from recorder.imports.pcap import iter_udp
from recorder.recording import RecordingReader

PCAP = "velodyne/vlp-16-test-90deg-1-50-frames.pcap"


def _capture(path):
    data, positions = [], []
    for pkt in iter_udp(path):
        if len(pkt.payload) == 1206:
            data.append(bytes(pkt.payload))
        elif len(pkt.payload) == 512:
            positions.append(bytes(pkt.payload))
    return data, positions


@pytest.mark.parametrize("rate", ["8", "1.0"])
def test_pcap_replayed_and_recorded_without_loss(shared_data, tmp_path, rate):
    pcap = shared_data / PCAP
    data, positions = _capture(pcap)
    port, pos_port = free_udp_ports(2)
    rig = rig_file(tmp_path / "rig.yaml", port, pos_port, model="VLP-16")
    rec = RecorderProcess(rig, tmp_path / "out")
    rec.wait_ready()
    sent = litmap("replay-udp", pcap, "--port", port, "--position-port", pos_port, "--rate", rate)
    assert sent.returncode == 0, sent.stderr
    assert f"sent {len(data)} data packets" in sent.stdout
    assert rec.stop() == 0, rec.stderr
    files = recorded_files(tmp_path / "out")
    assert [f.name for f in files] == ["rec_0000.mcap"]
    packets, stamps = read_packets(files)
    assert len(packets) == len(data)  # none lost
    assert packets.tobytes() == b"".join(data)  # byte-identical and in order
    assert np.all(np.diff(stamps) >= 0)
    with RecordingReader(files[0]) as r:
        assert not r.truncated
        assert [p for p, _ in r.position_packets()] == positions
        meta = r.metadata()["litmap"]
    assert meta["lidar_model"] == "VLP-16" and "recorder_version" in meta and "data_port" in meta["rig"]
    assert "0 in the kernel, 0 by sequence gaps" in rec.stdout
