"""The live-view process: `python -m recorder.liveview`, started by `litmap record --live-view`.

It runs Rerun's server (`rerun --serve-web`, the one way to bind Rerun's web viewer and gRPC stream to
a chosen address) as its own child, connects a recording stream to it and logs what the recorder
sends on stdin. It ends when stdin closes, when the recorder dies (the kernel tells it) or when the
server dies; the server dies with it. Nothing here can stop a recording: the recorder only ever
drops preview frames it cannot hand over.
"""

from __future__ import annotations

import argparse
import ctypes
import importlib.util
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from .protocol import READY, read_frame

SERVER_MEMORY = "128MiB"  # Rerun's buffer for viewers that connect late (about four minutes of view)
_PR_SET_PDEATHSIG = 1


def die_with_parent(sig: int = signal.SIGTERM) -> None:
    """Ask Linux to send `sig` when the process that started this one dies (no-op elsewhere)."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(sig))


def rerun_executable() -> Path:
    spec = importlib.util.find_spec("rerun_cli")
    exe = Path(spec.origin).parent / "rerun" if spec and spec.origin else None
    if exe is None or not exe.exists():
        raise RuntimeError("the rerun executable of rerun-sdk (rerun_cli/rerun) is not installed")
    return exe


def start_server(bind: str, web_port: int, grpc_port: int) -> subprocess.Popen:
    """Rerun's gRPC proxy and web viewer, bound to `bind`, dying with this process."""
    origin = f"http://{'*' if bind == '0.0.0.0' else bind}:{web_port}"  # localhost is allowed anyway
    cmd = [str(rerun_executable()), "--serve-web", "--bind", bind, "--port", str(grpc_port),
           "--web-viewer-port", str(web_port), "--server-memory-limit", SERVER_MEMORY,
           "--cors-allow-origin", origin, "--threads", "1"]
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            preexec_fn=lambda: die_with_parent(signal.SIGKILL))


def wait_listening(server: subprocess.Popen, host: str, ports: tuple[int, ...], timeout: float = 30.0) -> None:
    host = "127.0.0.1" if host == "0.0.0.0" else host
    end = time.monotonic() + timeout
    pending = list(ports)
    while pending:
        if server.poll() is not None:
            last = server.stderr.read().decode(errors="replace").strip().splitlines()[-1:] or [""]
            raise RuntimeError(f"the Rerun server exited with code {server.returncode}: {last[0][-300:]}")
        if time.monotonic() > end:
            raise RuntimeError(f"the Rerun server did not listen on {host}:{pending[0]} within {timeout:g} s")
        try:
            socket.create_connection((host, pending[0]), timeout=0.5).close()
            pending.pop(0)
        except OSError:
            time.sleep(0.1)


def _drain(stream) -> None:  # noqa: ANN001 - the server's stderr pipe, read so it never blocks the server
    for _ in stream:
        pass


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m recorder.liveview")
    ap.add_argument("--bind", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=9090)
    ap.add_argument("--grpc-port", type=int, default=9091)
    ap.add_argument("--model", default="Puck Hi-Res")
    ap.add_argument("--camera", action="append", default=[])
    ap.add_argument("--parent-pid", type=int, default=None)
    args = ap.parse_args(argv)
    die_with_parent()
    if args.parent_pid is not None and os.getppid() != args.parent_pid:
        return 0  # the recorder died before the request above took effect
    try:
        server = start_server(args.bind, args.port, args.grpc_port)
        wait_listening(server, args.bind, (args.grpc_port, args.port))
    except (OSError, RuntimeError) as err:
        print(f"litmap-live: error: {err}", flush=True)
        return 1
    threading.Thread(target=_drain, args=(server.stderr,), daemon=True).start()
    try:
        return _serve(args, server)
    finally:
        server.terminate()
        try:
            server.wait(timeout=5)
        except subprocess.TimeoutExpired:
            server.kill()


def _serve(args: argparse.Namespace, server: subprocess.Popen) -> int:
    import rerun as rr

    from .feed import grpc_url
    from .view import APP_ID, LiveView, warm_up

    host = "127.0.0.1" if args.bind == "0.0.0.0" else args.bind
    stream = rr.RecordingStream(APP_ID, recording_id=f"live-{time.strftime('%Y%m%d-%H%M%S')}")
    stream.connect_grpc(grpc_url(host, args.grpc_port))
    view = LiveView(stream, args.model, args.camera)
    warm_up()
    frames: queue.Queue = queue.Queue(4)  # the reader blocks when the view falls behind: the recorder drops

    def read() -> None:
        try:
            while (frame := read_frame(sys.stdin.buffer)) is not None:
                frames.put(frame)
        finally:
            frames.put(None)

    threading.Thread(target=read, name="live-view-reader", daemon=True).start()
    print(READY, flush=True)
    while True:
        if server.poll() is not None:
            print(f"litmap-live: error: the Rerun server exited with code {server.returncode}", flush=True)
            return 1
        try:
            frame = frames.get(timeout=0.5)
        except queue.Empty:
            continue
        if frame is None:
            break
        try:
            view.handle(*frame)
        except Exception as err:  # noqa: BLE001 - one odd frame must not end the view
            print(f"litmap-live: warning: {type(err).__name__}: {err}", flush=True)
    stream.flush()
    stream.disconnect()
    return 0


if __name__ == "__main__":
    sys.exit(main())
