"""Receive threads on a real loopback socket: kernel drop counting and sensor-address filtering."""

from __future__ import annotations

import socket
import sys
import threading
import time

import pytest

from recorder.record.udp import RecorderError, UdpReceiver, open_udp_socket


def _receiver(sock, sensor_ip=None):
    got: list[tuple[int, bytes]] = []
    stop = threading.Event()
    rx = UdpReceiver("t", sock, lambda s, d: got.append((s, d)), packet_size=1206, sensor_ip=sensor_ip, stop=stop)
    return rx, got, stop


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SO_RXQ_OVFL is Linux only")
def test_kernel_queue_overflow_is_counted():
    sock, granted = open_udp_socket("127.0.0.1", 0, rcvbuf=64 << 10)
    port = sock.getsockname()[1]
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    n = 2000  # far more than a 64 KiB queue holds while nobody reads
    for i in range(n):
        tx.sendto(i.to_bytes(4, "little") * 301 + b"xx", ("127.0.0.1", port))
    rx, got, stop = _receiver(sock)
    rx.start()
    time.sleep(0.3)
    tx.sendto(bytes(1206), ("127.0.0.1", port))  # the kernel reports drops with the next packet it queues
    time.sleep(0.3)
    stop.set()
    rx.join(2)
    n += 1
    assert granted < n * 1206
    assert rx.counters.kernel_drops > 0
    assert rx.counters.kernel_drops + len(got) == n  # every packet is either received or counted as dropped
    stamps = [s for s, _ in got]
    assert stamps == sorted(stamps) and abs(stamps[0] / 1e9 - time.time()) < 5  # kernel receive stamps


def test_packets_from_other_addresses_are_ignored_and_counted():
    sock, _ = open_udp_socket("127.0.0.1", 0)
    port = sock.getsockname()[1]
    rx, got, stop = _receiver(sock, sensor_ip="192.0.2.1")
    rx.start()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for _ in range(10):
        tx.sendto(bytes(1206), ("127.0.0.1", port))
    tx.sendto(bytes(100), ("127.0.0.1", port))
    time.sleep(0.3)
    stop.set()
    rx.join(2)
    assert got == [] and rx.counters.foreign == 11


def test_port_in_use_is_one_clear_error():
    sock, _ = open_udp_socket("127.0.0.1", 0)
    port = sock.getsockname()[1]
    with pytest.raises(RecorderError, match=f"UDP port {port} on 127.0.0.1 is already in use"):
        open_udp_socket("127.0.0.1", port)
    sock.close()


def test_packets_queued_when_the_recording_stops_are_kept():
    """Ctrl-C while the receiver is behind (a busy machine): what the kernel already holds is the
    recording's end, and it is kept, in order (the thread used to leave it in the socket)."""
    sock, _ = open_udp_socket("127.0.0.1", 0)
    port = sock.getsockname()[1]
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = [i.to_bytes(4, "little") * 301 + b"xx" for i in range(40)]  # well within any receive buffer
    for payload in sent:
        tx.sendto(payload, ("127.0.0.1", port))
    rx, got, stop = _receiver(sock)
    stop.set()  # stopped before it read a packet
    rx.start()
    rx.join(2)
    assert not rx.is_alive()
    assert [d for _, d in got] == sent and rx.counters.received == len(sent)
    assert sock.fileno() == -1


def test_a_sender_that_goes_on_does_not_hold_the_stop_up():
    sock, _ = open_udp_socket("127.0.0.1", 0)
    port = sock.getsockname()[1]
    flooding = threading.Event()
    flooding.set()

    def flood() -> None:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        while flooding.is_set():
            tx.sendto(bytes(1206), ("127.0.0.1", port))

    sender = threading.Thread(target=flood, daemon=True)
    sender.start()
    rx, got, stop = _receiver(sock)
    rx.start()
    time.sleep(0.2)
    stop.set()
    rx.join(5)
    stopped = not rx.is_alive()
    flooding.clear()
    sender.join(2)
    assert stopped and got
