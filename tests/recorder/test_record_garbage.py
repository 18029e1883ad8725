"""The recorder fed what a hostile or careless site gives it, over real loopback sockets: valid-size
garbage, floods, packets from the wrong address, wrong option values and repeated Ctrl-C. Real packets
are never lost or miscounted because of the rest, and every refusal is said, not only logged."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from click.testing import CliRunner
from litmap_cli import ROOT, litmap
from record_harness import PacedSender, RecorderProcess, free_udp_ports, read_packets, recorded_files, rig_file

from recorder.recording import INVALID_TOPIC, RecordingReader
from recorder.velodyne import synthetic_puck
from replay.cli import main

GAPS = {300: 5, 900: 17, 1500: 40}  # packets left out of the stream at these indices: 62 lost


def _stream_with_garbage(raw: np.ndarray, rng: np.random.Generator) -> tuple[list[bytes], np.ndarray, int, int]:
    """The real packets minus GAPS, with a random 1206-byte packet after every 10th and a short one after
    every 50th; returns (datagrams, the real packets sent, garbage sent, wrong-size sent)."""
    keep = np.ones(len(raw), bool)
    for at, n in GAPS.items():
        keep[at:at + n] = False
    out, garbage, short = [], 0, 0
    for i in np.flatnonzero(keep):
        out.append(raw[i].tobytes())
        if i % 10 == 0:
            junk = rng.integers(0, 256, 1206, dtype=np.uint8)
            if i % 20 == 0:  # garbage that even has the right block flags: only the header bytes are wrong
                junk[0:1200].reshape(12, 100)[:, 0:2] = (0xFF, 0xEE)
                junk[0:1200].reshape(12, 100)[:, 3] = 0
            out.append(junk.tobytes())
            garbage += 1
        if i % 50 == 0:
            out.append(b"\x00" * 100)
            short += 1
    return out, raw[keep], garbage, short


def _send(sock_port: int, datagrams: list[bytes], rate_hz: float) -> None:
    sender = PacedSender(sock_port)
    t0 = time.perf_counter()
    for i, d in enumerate(datagrams):
        delay = t0 + i / rate_hz - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        sender.sock.sendto(d, ("127.0.0.1", sock_port))
    sender.close()


def test_garbage_is_kept_apart_and_loss_counted_from_real_packets_only(tmp_path):
    raw, _ = synthetic_puck(2.6)
    datagrams, real, garbage, short = _stream_with_garbage(raw, np.random.default_rng(8))
    port, pos_port = free_udp_ports(2)
    rec = RecorderProcess(rig_file(tmp_path / "rig.yaml", port, pos_port), tmp_path / "out")
    rec.wait_ready()
    _send(port, datagrams, 2500.0)
    status = f"ignored 0 foreign, {short} wrong size, {garbage} invalid"
    # a status line comes every second; the one with every packet counted, on a loaded machine, later
    # than the 1.2 s this waited before (it failed once so in a clean clone's suite)
    end = time.monotonic() + 15.0
    while time.monotonic() < end and status not in rec.stderr:
        time.sleep(0.2)
    assert rec.stop() == 0, rec.stderr
    files = recorded_files(tmp_path / "out")
    packets, _ = read_packets(files)
    assert packets.tobytes() == real.tobytes()  # every real packet, in order, and nothing else
    with RecordingReader(files[0]) as r:
        invalid = sum(len(s) for _p, s, _t in r.velodyne_messages(INVALID_TOPIC))
    assert invalid == garbage
    lost = sum(GAPS.values())
    assert f"lost: 0 in the kernel, {lost} by sequence gaps" in rec.stdout, rec.stdout
    assert f"ignored: 0 from other addresses, {short} of the wrong size, {garbage} invalid ({garbage} kept on " \
           f"{INVALID_TOPIC})" in rec.stdout, rec.stdout
    assert status in rec.stderr, rec.stderr[-2000:]  # the status line
    assert rec.stderr.count("kept apart on /velodyne_packets_invalid") == 1  # said once, when it began
    info = json.loads(litmap("info", files[0], "--json").stdout)["lidar"]
    assert info["packets"] == len(real) and info["invalid_packets"] == 0
    assert info["estimated_lost_packets"] == lost and info["invalid_stored_apart"] == garbage
    assert 9.9 < info["rotation_hz"] < 10.1  # from the sensor clock: garbage no longer drags it to 0.002 Hz


def test_a_flood_gives_one_loss_figure_in_recorder_and_info(tmp_path):
    """Real packets at the sensor's rate while garbage floods the port as fast as this machine sends:
    the kernel drops what it must, and the recorder's gap count, `info`'s and the truth agree."""
    raw, _ = synthetic_puck(3.0)
    port, pos_port = free_udp_ports(2)
    rec = RecorderProcess(rig_file(tmp_path / "rig.yaml", port, pos_port), tmp_path / "out")
    rec.wait_ready()
    stop = threading.Event()
    flooded = [0]

    def flood() -> None:
        sender = PacedSender(port)
        junk = np.random.default_rng(3).integers(0, 256, (64, 1206), dtype=np.uint8)
        while not stop.is_set():
            for row in junk:
                try:
                    sender.sock.sendto(row.tobytes(), ("127.0.0.1", port))
                    flooded[0] += 1
                except OSError:
                    pass
        sender.close()

    flooder = threading.Thread(target=flood)
    real = PacedSender(port)
    flooder.start()
    try:
        real.send(raw, 754.0)
    finally:
        stop.set()
        flooder.join()
    time.sleep(0.5)
    assert rec.stop() == 0, rec.stderr
    files = recorded_files(tmp_path / "out")
    packets, _ = read_packets(files)
    index = {p.tobytes(): i for i, p in enumerate(raw)}
    got = [index[p.tobytes()] for p in packets]  # only real packets were recorded, in order
    assert got == sorted(got) and len(got) > 50  # how many get through depends on the machine's load
    lost_by_recorder = int(rec.stdout.split(" by sequence gaps")[0].rsplit(" ", 1)[1])
    info = json.loads(litmap("info", files[0], "--json").stdout)["lidar"]
    assert info["estimated_lost_packets"] == lost_by_recorder
    assert len(got) + lost_by_recorder == got[-1] - got[0] + 1  # every real packet missing is counted
    assert flooded[0] > 10 * len(raw)


def test_packets_from_another_address_are_said_not_only_logged(tmp_path):
    raw, _ = synthetic_puck(0.5)
    port, pos_port = free_udp_ports(2)
    rec = RecorderProcess(rig_file(tmp_path / "rig.yaml", port, pos_port), tmp_path / "out",
                          "--sensor-ip", "192.0.2.7", "--duration", 3)
    rec.wait_ready()
    PacedSender(port).send(raw, 2000.0)
    assert rec.finish() == 0, rec.stderr
    n = len(raw)
    assert f"litmap: warning: {n} packets from 127.0.0.1 ignored: not the sensor IP 192.0.2.7" in rec.stderr
    assert rec.stderr.count("not the sensor IP") == 2  # when it began (with the count so far) and at the end
    assert f"ignored: {n} from other addresses, 0 of the wrong size, 0 invalid" in rec.stdout
    assert f"ignored {n} foreign" in rec.stderr  # the status line


@pytest.mark.parametrize(("option", "value"), [
    ("--duration", "nan"), ("--duration", "inf"), ("--duration", "-1"), ("--min-free", "nan"),
    ("--min-free", "-inf"), ("--split-duration", "nan"), ("--split-size", "nan"), ("--split-size", "1e400"),
    ("--status-every", "0"), ("--sensor-ip", "banana"), ("--bind", "256.1.1.1"), ("--data-port", "70000"),
])
def test_bad_option_values_are_one_line(tmp_path, option, value):
    port, pos_port = free_udp_ports(2)
    rig = rig_file(tmp_path / "rig.yaml", port, pos_port)
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    result = CliRunner().invoke(main, ["record", "--rig", str(rig), "--out", str(tmp_path / "out"), option, value])
    for s, h in handlers.items():
        signal.signal(s, h)
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("litmap: error: record: ") and option in lines[0], lines
    assert not (tmp_path / "out").exists()


def test_usage_errors_are_one_line_too():
    for args in (["record"], ["info"], ["nosuchcommand"], ["export", "--format", "xyz", "x"], ["--bogus"]):
        result = litmap(*args, ok=False)
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 2 and len(lines) == 1 and lines[0].startswith("litmap: error: "), result.stderr


def test_low_disk_is_said_once(tmp_path):
    port, pos_port = free_udp_ports(2)
    rig = rig_file(tmp_path / "rig.yaml", port, pos_port)
    result = litmap("record", "--rig", rig, "--out", tmp_path / "out", "--min-free", 1e12, "--duration", 10, ok=False)
    assert result.returncode == 2
    assert result.stderr.count("disk nearly full") == 1, result.stderr


def test_a_ctrl_c_while_the_stop_event_is_busy_does_not_deadlock():
    """The recorder's SIGINT handler runs between any two bytecodes of the main thread: while that thread holds
    the stop event's lock (inside `Event.wait`, or inside the previous Ctrl-C's handler). Called there, it must
    return at once and the stop still arrive (in a subprocess, so a deadlock fails instead of hanging)."""
    code = (
        "import signal\n"
        "from recorder.record.status import StopSignal\n"
        "before = signal.getsignal(signal.SIGINT)\n"
        "with StopSignal() as stop:\n"
        "    with stop.event._cond:\n"  # the lock Event.wait and Event.set take
        "        signal.raise_signal(signal.SIGINT)\n"
        "        signal.raise_signal(signal.SIGINT)\n"
        "    ok = stop.event.wait(5.0)\n"
        "print(ok, stop.reason, signal.getsignal(signal.SIGINT) is before)\n"  # and the old handler is back
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30, cwd=ROOT)
    assert result.stdout.splitlines() == ["True stopped by SIGINT True"], (result.stdout, result.stderr)


def test_repeated_ctrl_c_still_exits_cleanly(tmp_path):
    port, pos_port = free_udp_ports(2)
    rig = rig_file(tmp_path / "rig.yaml", port, pos_port)
    for attempt in range(4):
        rec = RecorderProcess(rig, tmp_path / f"out{attempt}")
        rec.wait_ready()
        for _ in range(3):
            rec.proc.send_signal(signal.SIGINT)
            time.sleep(0.02 * attempt)
        assert rec.finish() == 0, (attempt, rec.proc.returncode, rec.stderr)
        with RecordingReader(recorded_files(tmp_path / f"out{attempt}")[0]) as r:
            assert not r.truncated
