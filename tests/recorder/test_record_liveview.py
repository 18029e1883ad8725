"""`litmap record --live-view`: a real Rerun client and a real browser see the recording, and nothing
the view does (a client connected, the view frozen, the view killed) costs the recording a packet.

Speed (the recorder's CPU with and without the view, 30 s at 3016 packets/s) is measured by
`tests/bench/bench_recorder.py --live-view`, not here.
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np
from litmap_cli import litmap
from live_harness import (
    LoopSender,
    RerunClient,
    alive,
    blobs,
    children,
    column,
    free_tcp_ports,
    listening,
    mapped_libraries,
    read_rrd,
    wait_for,
)
from record_harness import RecorderProcess, free_udp_ports, read_packets, recorded_files, rig_file, topic_counts

from recorder.liveview.layout import DIAGNOSTICS, SCAN, camera_entity
from recorder.liveview.protocol import (
    MAX_SCAN_POINTS,
    PLOT_DISK_FREE,
    PLOT_DROPPED,
    PLOT_FPS,
    PLOT_LOST,
    PLOT_PACKETS,
    PLOT_WRITE,
)
from recorder.recording import RecordingReader
from recorder.velodyne import synthetic_puck
from recorder.velodyne.health import stream_stats
from tests.browser import screenshot

HD = {"width": 1280, "height": 720, "fps": 30}
SMALL = {"width": 320, "height": 240, "fps": 30}


def _cameras(n: int, size: dict) -> list[dict]:
    return [dict(size, name=f"cam{i}", source=f"testpattern:cam{i}") for i in range(n)]


def _start(tmp_path, cams: list[dict], *extra: object, bind: str = "127.0.0.1"):
    port, pos_port = free_udp_ports(2)
    web = free_tcp_ports(bind)
    rig = rig_file(tmp_path / "rig.yaml", port, pos_port, cams)
    rec = RecorderProcess(rig, tmp_path / "out", "--live-view", "--live-port", web, "--live-bind", bind, *extra)
    rec.wait_ready()
    wait_for(lambda: "litmap: note: live view on" in rec.stderr, 60, f"the live view to start: {rec.stderr}")
    return rec, port, web


def _plot(plot: str, camera: str | None = None) -> str:
    return f"/plots/{plot}" + (f"/{camera}" if camera else "")


def test_client_gets_scan_thumbnails_and_plots_and_nothing_is_lost(tmp_path):
    """3016 packets/s with four 1280×720 test-pattern cameras, a Rerun client on the view's stream."""
    rate, seconds = 3016.0, 4.0
    raw, _ = synthetic_puck(rate * seconds / 754 + 0.01)
    raw = raw[: int(rate * seconds)]
    rec, port, web = _start(tmp_path, _cameras(4, HD))
    assert listening(web) == ["127.0.0.1"] and listening(web + 1) == ["127.0.0.1"]  # loopback unless asked
    view = children(rec.proc.pid)
    assert len(view) == 1
    client = RerunClient("127.0.0.1", web + 1, tmp_path / "client.rrd")
    try:
        with LoopSender(port, raw, rate) as sender:
            sender.wait()
        time.sleep(2.0)  # the last second's plots and thumbnails reach the client
        maps = mapped_libraries(rec.proc.pid)
    finally:
        client.close()
    assert rec.stop() == 0, rec.stderr
    packets, _ = read_packets(recorded_files(tmp_path / "out"))
    assert sender.sent == len(raw)
    assert packets.tobytes() == raw.tobytes()  # 0 lost, in order, with the view on and a client connected
    assert "lost: 0 in the kernel, 0 by sequence gaps" in rec.stdout, rec.stdout
    assert "rerun" not in maps and "numba" not in maps and "llvmlite" not in maps  # the recorder stays lean

    got = read_rrd(tmp_path / "client.rrd")
    positions = column(got["/" + SCAN], "Points3D:positions")
    assert len(positions) >= 3  # one rotation a second
    assert all(MAX_SCAN_POINTS // 2 <= len(p) <= MAX_SCAN_POINTS for p in positions), [len(p) for p in positions]
    with RecordingReader(recorded_files(tmp_path / "out")[0]) as reader:
        recorded = {f"cam{i}": {bytes(im.data) for im in reader.images(f"cam{i}")} for i in range(4)}
    for cam, jpegs in recorded.items():
        shown = blobs(got["/" + camera_entity(cam)])
        assert len(shown) >= 3 and all(b in jpegs for b in shown)  # the JPEG as recorded, about one a second
        fps = [v[0] for v in column(got[_plot(PLOT_FPS, cam)], "Scalars:scalars")]
        assert max(fps) > 25, fps
        assert column(got[_plot(PLOT_DROPPED, cam)], "Scalars:scalars")[-1] == [0.0]
    rates = [v[0] for v in column(got[_plot(PLOT_PACKETS)], "Scalars:scalars")]
    assert max(rates) > 0.9 * rate, rates
    assert {v[0] for v in column(got[_plot(PLOT_LOST)], "Scalars:scalars")} == {0.0}
    assert all(v[0] > 0 for v in column(got[_plot(PLOT_DISK_FREE)], "Scalars:scalars"))
    assert max(v[0] for v in column(got[_plot(PLOT_WRITE)], "Scalars:scalars")) > 1.0  # MB/s
    log = [t[0] for t in column(got["/" + DIAGNOSTICS], "TextLog:text")]
    assert "litmap record: lidar: ok" in log and "litmap record: camera cam3: recording" in log, log
    assert "/viewport" in got["blueprint"]  # the default layout came with the data


def test_view_frozen_then_killed_costs_the_recording_nothing(tmp_path):
    raw, _ = synthetic_puck(9.0)
    rec, port, web = _start(tmp_path, _cameras(2, SMALL))
    (view,) = children(rec.proc.pid)
    (server,) = children(view)  # Rerun's server, which dies with the view
    with LoopSender(port, raw, 754.0) as sender:
        time.sleep(0.5)
        os.kill(view, signal.SIGSTOP)  # a view that stops reading: the recorder drops preview frames
        wait_for(lambda: "dropped" in rec.stderr.splitlines()[-1], 15, "preview frames to be dropped")
        os.kill(view, signal.SIGCONT)
        time.sleep(1.0)
        os.kill(view, signal.SIGKILL)
        wait_for(lambda: "view STOPPED" in rec.stderr, 10, "the status line to say the view stopped")
        sender.wait()
    time.sleep(0.5)
    assert rec.stop() == 0, rec.stderr
    wait_for(lambda: not alive(server), 5, "Rerun's server to die with the view")
    assert listening(web) == [] and listening(web + 1) == []
    assert "litmap: warning: live view stopped: killed by SIGKILL; recording goes on without it" in rec.stderr
    assert "live view: stopped during the recording: killed by SIGKILL" in rec.stdout
    files = recorded_files(tmp_path / "out")
    packets, _ = read_packets(files)
    assert packets.tobytes() == raw.tobytes()  # the recording went on complete
    assert "lost: 0 in the kernel, 0 by sequence gaps" in rec.stdout, rec.stdout
    with RecordingReader(files[0]) as reader:
        for cam in ("cam0", "cam1"):
            stamps = np.array([im.stamp_ns for im in reader.images(cam)]) * 1e-9
            assert stream_stats(stamps)["estimated_dropped"] == 0
        diag = b"".join(bytes(m.data) for m in reader.messages(["/diagnostics"]))
    assert b"litmap record: live view" in diag and b"stopped: killed by SIGKILL" in diag
    assert topic_counts(files)["/cam0/image_raw/compressed"] >= 30 * 8


def _coloured_share(image: np.ndarray) -> float:
    """Share of coloured pixels (the turbo-coloured scan, the test patterns): Rerun's welcome page and
    an empty layout are grey and white (under 1 % either side)."""
    rgb = image[..., :3].astype(np.int16)
    return float(np.mean(rgb.max(axis=-1) - rgb.min(axis=-1) > 30))


def test_web_page_shows_the_recording_in_chromium(tmp_path, chromium):
    """On another address than loopback's default (127.0.0.2), as a rig's Wi-Fi address would be."""
    raw, _ = synthetic_puck(90.0)
    rec, port, web = _start(tmp_path, _cameras(2, SMALL), bind="127.0.0.2")
    assert listening(web) == ["127.0.0.2"]
    url = next(w for line in rec.stderr.splitlines() if "live view on" in line for w in line.split()
               if w.startswith("http://"))
    assert url.startswith(f"http://127.0.0.2:{web}/?url=")
    shot = tmp_path / "live-view.png"
    with LoopSender(port, raw, 754.0):
        page = chromium.new_page(viewport={"width": 1280, "height": 800})
        page.goto(url)
        # the viewer's wasm compiles in chromium's software renderer: 20-40 s alone, and once over 90 s
        # with the rest of the suite's load on the 2 cores (its loading spinner still up), so 180 s
        end, left, right = time.monotonic() + 180, 0.0, 0.0
        while time.monotonic() < end:
            page.wait_for_timeout(2000)
            image = screenshot(page, shot, end)
            if image is None:
                continue
            left, right = _coloured_share(image[:, :640]), _coloured_share(image[:, 640:])
            if left > 0.05 and right > 0.05:
                break
        page.close()
    assert rec.stop() == 0, rec.stderr
    assert left > 0.05 and right > 0.05, (left, right, shot)  # the scan on the left, thumbnails on the right


def test_live_view_options_are_checked_before_recording(tmp_path):
    port, pos_port = free_udp_ports(2)
    rig = rig_file(tmp_path / "rig.yaml", port, pos_port)
    out = tmp_path / "out"
    for args, needle in (
        (("--live-port", "9090"), "--live-port needs --live-view"),
        (("--live-view", "--live-port", "65535"), "Invalid value for '--live-port'"),
        (("--live-view", "--live-bind", "wifi"), "expected an IPv4 address"),
    ):
        result = litmap("record", "--rig", rig, "--out", out, *args, ok=False)
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 2 and len(lines) == 1 and lines[0].startswith("litmap: error: "), result.stderr
        assert needle in lines[0], lines[0]
    web = free_tcp_ports()
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", web + 1))
        busy.listen(1)
        result = litmap("record", "--rig", rig, "--out", out, "--live-view", "--live-port", web, ok=False)
    assert result.returncode == 2
    assert result.stderr.strip() == f"litmap: error: live view: TCP port {web + 1} on 127.0.0.1 is already in use"
    assert not recorded_files(out)


def test_view_and_its_server_die_with_a_killed_recorder(tmp_path):
    rec, _port, web = _start(tmp_path, [])
    (view,) = children(rec.proc.pid)
    (server,) = children(view)
    rec.kill9()
    wait_for(lambda: not alive(view) and not alive(server), 10, "the view and its server to follow the recorder")
    # a process whose main thread is a zombie may still have threads holding its sockets for a moment
    wait_for(lambda: listening(web) == [] and listening(web + 1) == [], 5, "the view's ports to close")
