"""KISS-ICP's steps for one rotation, split where the cameras step in, in this process or in one of its own.

`LidarRegistration.begin` deskews, voxelises and registers the scan against KISS-ICP's local map and reads
what the scan constrains (`degeneracy`); the odometry then fuses the cameras' motion; `refine` carries
the registration on with KISS-ICP's whole iteration budget where the cameras did not step in; `commit`
puts the final pose into KISS-ICP's map, its constant-velocity model and its adaptive threshold.

KISS-ICP holds the interpreter lock while it registers (10–40 ms a rotation here), so in a thread it would
stall everything else in the replay. `RegistrationProcess` runs the same steps in a process of its own:
the replay colours, maps and logs the last rotation, and finds the corners of its frames, while the next
one registers (the ideal crossing's replay 0.72× → 1.11× real time on two cores). Both give the same poses:
the same calls in the same order on the same arrays (to 1e-12 m: KISS-ICP's sums over its threads vary
that much from run to run in one process too).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import traceback
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from .degeneracy import Constraints, scan_constraints

SOCKET_BUFFER_BYTES = 4 << 20  # a dual-return Puck Hi-Res rotation's points and times are ~1.4 MB


class RegistrationError(RuntimeError):
    """The registration process stopped or failed (its own error in the message)."""


@dataclass(frozen=True)
class Aligned:
    """A scan registered against the map: the LiDAR's pose at its last point, and what the scan constrains."""

    pose: np.ndarray
    constraints: Constraints | None  # None where not asked for (a check of a held pose needs the pose alone)


class LidarRegistration:
    """KISS-ICP's `register_frame`, in the steps the odometry needs between them. `quick_iterations`
    caps the first registration (the cameras settle the open directions); `refine` goes on with KISS-ICP's
    own budget."""

    def __init__(self, kiss_config: Any, quick_iterations: int) -> None:
        from kiss_icp.kiss_icp import KissICP
        from kiss_icp.registration import Registration

        self.icp = KissICP(kiss_config)
        reg = kiss_config.registration
        self._quick = Registration(quick_iterations, reg.convergence_criterion, reg.max_num_threads)
        self._state: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None = None
        self._result: Aligned | None = None

    def begin(self, xyz: np.ndarray, times: np.ndarray, quick: bool, constraints: bool = True) -> None:
        icp = self.icp
        # KISS-ICP copies a C-ordered float64 array in one go, anything else point by point (10 ms a rotation)
        deskewed = icp.preprocessor.preprocess(np.ascontiguousarray(xyz, np.float64),
                                               np.ascontiguousarray(times, np.float64), icp.last_delta)
        source, downsampled = icp.voxelize(deskewed)
        sigma = icp.adaptive_threshold.get_threshold()
        guess = icp.last_pose @ icp.last_delta
        pose = self._align(self._quick if quick else icp.registration, source, guess, sigma)
        self._state = (source, downsampled, guess, sigma)
        self._result = Aligned(pose, scan_constraints(source) if constraints else None)

    def result(self) -> Aligned:
        return self._result

    def ready(self) -> bool:
        """Whether `result` would return at once."""
        return True

    def constraints(self) -> Constraints:
        """What the begun scan constrains, where `begin` was not asked for it."""
        return scan_constraints(self._state[0])

    def refine(self, pose: np.ndarray) -> np.ndarray:
        source, _, _, sigma = self._state
        return self._align(self.icp.registration, source, pose, sigma)

    def commit(self, pose: np.ndarray) -> None:
        icp = self.icp
        _, downsampled, guess, _ = self._state
        icp.adaptive_threshold.update_model_deviation(np.linalg.inv(guess) @ pose)
        icp.local_map.update(downsampled, pose)
        icp.last_delta = np.linalg.inv(icp.last_pose) @ pose
        icp.last_pose = pose
        self._state = self._result = None

    def close(self) -> None:
        pass

    def _align(self, registration, source: np.ndarray, guess: np.ndarray, sigma: float) -> np.ndarray:
        return registration.align_points_to_map(points=source, voxel_map=self.icp.local_map, initial_guess=guess,
                                                max_correspondance_distance=3 * sigma, kernel=sigma)


class RegistrationProcess:
    """`LidarRegistration` in a process of its own, behind the same calls: `begin` returns at once,
    `result` waits for it; `commit` returns at once too. The process is a fresh interpreter that imports
    this module alone (not the caller's main script, as multiprocessing's spawn would) and talks over a
    socket pair; it ignores Ctrl-C (the caller stops it) and ends when the caller's end of the socket closes.
    `close` does not wait for it to end (it skips its interpreter's teardown: `leave`): a thread reaps it,
    killing it after 5 s; a caller that exits first leaves it to end on its own, which it does on the closed
    socket."""

    def __init__(self, kiss_config: Any, quick_iterations: int) -> None:
        ours, theirs = socket.socketpair()
        for end in (ours, theirs):  # a scan fits in the buffers whole: `begin` returns without waiting for a reader
            end.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SOCKET_BUFFER_BYTES)
            end.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SOCKET_BUFFER_BYTES)
        root = str(Path(__file__).resolve().parents[1])
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)}
        self._process = subprocess.Popen(
            [sys.executable, "-c",
             "import sys; from mapping.registration import serve, leave; serve(int(sys.argv[1])); leave()",
             str(theirs.fileno())], pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL, env=env)
        theirs.close()
        self._conn = Connection(ours.detach())
        self._send((kiss_config, quick_iterations))

    def begin(self, xyz: np.ndarray, times: np.ndarray, quick: bool, constraints: bool = True) -> None:
        # as they are (a scan's float32 points are half the bytes; the registration widens them itself)
        self._send(("begin", np.ascontiguousarray(xyz), np.ascontiguousarray(times, np.float64), quick,
                    constraints))

    def result(self) -> Aligned:
        return self._receive()

    def ready(self) -> bool:
        try:
            return self._conn.poll()
        except OSError:
            return True  # (`result` says what went wrong)

    def constraints(self) -> Constraints:
        self._send(("constraints",))
        return self._receive()

    def refine(self, pose: np.ndarray) -> np.ndarray:
        self._send(("refine", pose))
        return self._receive()

    def commit(self, pose: np.ndarray) -> None:
        self._send(("commit", pose))

    def close(self) -> None:
        if self._conn.closed:
            return
        try:
            self._conn.send(("close",))
        except OSError:
            pass
        self._conn.close()
        threading.Thread(target=_reap, args=(self._process,), daemon=True, name="registration-reaper").start()

    def _send(self, message: tuple) -> None:
        try:
            self._conn.send(message)
        except OSError as err:
            raise RegistrationError(f"the LiDAR registration process stopped ({err.strerror or err})") from None

    def _receive(self):
        try:
            kind, value = self._conn.recv()
        except (EOFError, OSError):
            code = self._process.poll()
            raise RegistrationError("the LiDAR registration process stopped"
                                    + (f" (exit code {code})" if code is not None else "")) from None
        if kind == "error":
            raise RegistrationError(f"the LiDAR registration failed: {value}")
        return value


def _reap(process: subprocess.Popen, timeout_s: float = 5.0) -> None:
    try:
        process.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def leave() -> None:
    """The registration process's end once it has served: at once, without the interpreter's teardown of
    numba, scipy and KISS-ICP (0.1 s of a core, at the end of every replay); it holds nothing to flush or
    write but its standard streams."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def serve(fd: int) -> None:
    """The registration process: one `LidarRegistration`, its calls as messages, until "close" or EOF."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    conn = Connection(fd)
    try:
        kiss_config, quick_iterations = conn.recv()
    except (EOFError, OSError):
        return
    registration = LidarRegistration(kiss_config, quick_iterations)
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        kind = message[0]
        try:
            if kind == "close":
                return
            if kind == "begin":
                registration.begin(*message[1:])
                conn.send(("ok", registration.result()))
            elif kind == "refine":
                conn.send(("ok", registration.refine(message[1])))
            elif kind == "constraints":
                conn.send(("ok", registration.constraints()))
            elif kind == "commit":
                registration.commit(message[1])
        except Exception as err:  # the caller raises it as one line
            where = traceback.extract_tb(err.__traceback__)[-1]
            try:
                conn.send(("error", f"{type(err).__name__}: {err} ({Path(where.filename).name}:{where.lineno})"))
            except OSError:
                return
