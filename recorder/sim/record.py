"""`simulate`: a whole simulated recording (MCAP) plus its ground truth and a nominal rig file.

Work is done in 0.1 s windows: every camera frame captured in the window is handed to the camera workers
(processes, each owning some cameras and their renderer state for the whole recording; each frame's noise has
its own seed and each camera's frames are made in order by one worker, so the split never changes the bytes),
a few windows ahead, so a worker whose cameras were quick goes on while another finishes; the LiDAR packets of
the window are made meanwhile, and messages leave a small heap in log-time order. A
camera whose rig pose has not changed reuses its render and sensor model, so a stationary recording costs
one render per camera plus fresh noise per frame; a moving one goes through the warping renderer.

Under the field profile each camera is a webcam with its own clock (`uvc.UvcCamera`): it is asked for every
frame before a window's end and decides itself when they are (its frame rate follows its exposure), what
they are stamped, and which it drops or repeats.
"""

from __future__ import annotations

import heapq
import multiprocessing as mp
import os
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from calib.camera import brightness
from calib.rig import dump_rig, rig_to_dict, save_rig
from recorder.recording import (
    META_LIDAR_MODEL,
    META_RECORDER_VERSION,
    META_RIG,
    META_SOURCE,
    RECORDER_VERSION,
    RecordingWriter,
)
from recorder.velodyne import get_model

from . import scene as scene_module
from .camera import CameraSim
from .lidar import LidarPackets, LidarSim
from .person import Person
from .profile import IDEAL, Profile, get_profile
from .rig import CameraTruth, SimRig, default_rig, dump_yaml, nominal_error, nominal_rig, sim_camera_dict
from .scene import Scene, build_scene
from .trajectory import Trajectory, make_trajectory
from .uvc import FIELD_COLUMNS, FieldFrame, UvcCamera

EPOCH_US = 1_714_558_354_250_000  # 2024-05-01 10:12:34.25 UTC: the simulated clock at t = 0
WINDOW_S = 0.1
STAMP_JITTER_S = 0.0004
READOUT_S = 0.012
CAMERA_INFO_PERIOD_S = 1.0
LOOKAHEAD_WINDOWS = 3  # windows of camera work queued ahead of the one being written


@dataclass
class SimResult:
    mcap: Path
    truth_yaml: Path
    truth_npz: Path
    rig_yaml: Path
    rotations: int
    packets: int
    frames: dict[str, int]
    mean_brightness: dict[str, float]
    seconds: float


@dataclass
class _CameraState:
    sim: CameraSim
    index: int
    pose_key: bytes | None = None
    model: tuple[np.ndarray, np.ndarray] | None = None
    exposure: Any = None
    rendered: Any = None


@dataclass
class _CameraTrack:
    """What the recording keeps of a camera: its truth and one truth row per frame (capture t, stamp t,
    exposure s, gain, blur copies, blur px, brightness)."""

    truth: CameraTruth
    index: int
    frames: list[tuple[float, float, float, float, int, float, float]] = field(default_factory=list)


def sidecar_paths(out_mcap: str | Path) -> tuple[Path, Path, Path]:
    """(truth yaml, truth npz, nominal rig yaml) next to a recording."""
    p = Path(out_mcap)
    stem = p.with_suffix("")
    return Path(f"{stem}.truth.yaml"), Path(f"{stem}.truth.npz"), Path(f"{stem}.rig.yaml")


def frame_times(fps: float, phase_s: float, duration: float) -> np.ndarray:
    n = int(np.floor((duration - phase_s) * fps - 1e-9)) + 1
    return phase_s + np.arange(max(n, 0)) / fps


def _render_frames(state: _CameraState, traj: Trajectory, lux: float, seed: int,
                   jobs: list[tuple[int, float]]) -> list[tuple[int, float, bytes, tuple]]:
    """Frames (index, capture time) of one camera → (index, capture time, JPEG, truth row of the frame).

    A still rig renders exactly, once per pose (later frames reuse the render and sensor model, with fresh
    noise); a moving rig renders every frame through the warping renderer at the exposure's middle, then
    blurs it along the image motion of that exposure."""
    out = []
    sim = state.sim
    for k, t in jobs:
        exp_guess = state.exposure.exposure_s if state.exposure is not None else sim.truth.sensor.max_exposure_s
        t0, t1 = t - exp_guess / 2, t + exp_guess / 2
        static = traj.is_static(t0 - 0.02, t1 + 0.02)
        key = traj.poses(t).tobytes() if static else None
        if key is None or key != state.pose_key or state.model is None:
            mid = sim.render(traj.poses(t), ids=False) if static else sim.render_moving(traj.poses(t))
            state.exposure = sim.auto_exposure(mid.linear, lux)
            state.rendered = sim.render_exposure(traj, t, state.exposure.exposure_s, mid)
            state.model = sim.sensor_model(state.rendered.linear, state.exposure)
            state.pose_key = key
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0xCA3E, state.index, k]))
        img = sim.expose(*state.model, rng)
        jpeg = sim.encode(img)
        r = state.rendered
        row = (t, 0.0, state.exposure.exposure_s, state.exposure.gain, r.subframes, r.blur_px, brightness(img))
        out.append((k, t, jpeg, row))
    return out


Job = list[tuple[int, float]] | float  # ideal: (index, capture time) of each frame; field: the window's end


def make_person(profile: Profile, scenario: str) -> Person | None:
    """The walking person of the field profile's walk (nobody elsewhere)."""
    return Person() if profile.scene.person and scenario == "walk" else None


def _camera_states(truths: dict[int, CameraTruth], scene: Scene, person: Person | None, lux: float, seed: int
                   ) -> dict[int, _CameraState | UvcCamera]:
    return {i: UvcCamera(CameraSim(c, scene, person), i, seed, lux, EPOCH_US * 1000) if c.field is not None
            else _CameraState(CameraSim(c, scene, person), i) for i, c in truths.items()}


def _camera_work(states: dict[int, _CameraState | UvcCamera], traj: Trajectory, lux: float, seed: int,
                 jobs: dict[int, Job]) -> dict[int, list]:
    out: dict[int, list] = {}
    for i, job in sorted(jobs.items()):
        st = states[i]
        if isinstance(st, UvcCamera):
            out[i] = st.frames_until(traj, float(job))  # type: ignore[arg-type]
        else:
            out[i] = _render_frames(st, traj, lux, seed, job)  # type: ignore[arg-type]
    return out


class _InProcessCameras:
    """Camera frames rendered here, one camera after another (workers ≤ 1)."""

    def __init__(self, truths: tuple[CameraTruth, ...], scene: Scene, traj: Trajectory, lux: float, seed: int,
                 person: Person | None = None):
        self.states = _camera_states(dict(enumerate(truths)), scene, person, lux, seed)
        self.args = (traj, lux, seed)
        self.jobs: deque[dict[int, Job]] = deque()

    def submit(self, jobs: dict[int, Job]) -> None:
        self.jobs.append(jobs)

    def collect(self) -> dict[int, list]:
        return _camera_work(self.states, *self.args, self.jobs.popleft())

    def close(self) -> None:
        self.states = {}


_ONE_THREAD = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


def _camera_worker(conn: Any, seed: int, scenario: str, duration: float, lux: float,
                   truths: dict[int, CameraTruth], profile: Profile = IDEAL) -> None:
    """A worker process owning some cameras: it keeps their renderer state between windows."""
    import cv2

    cv2.setNumThreads(1)  # one core per worker process
    scene_module.CAST_THREADS = 1
    # results leave through a thread, so the worker goes on with the windows queued behind while the parent
    # is still busy with an earlier one
    results: queue.Queue = queue.Queue()

    def send() -> None:
        while (item := results.get()) is not None:
            conn.send(item)

    sender = threading.Thread(target=send, name="sim-results", daemon=True)
    sender.start()
    try:
        scene = build_scene(seed, profile)
        traj = make_trajectory(scenario, duration)
        states = _camera_states(truths, scene, make_person(profile, scenario), lux, seed)
        while (jobs := conn.recv()) is not None:
            results.put(_camera_work(states, traj, lux, seed, jobs))
    except BaseException as err:  # reported to the parent, which raises it
        results.put(err)
    finally:
        results.put(None)
        sender.join()
        conn.close()


class _ProcessCameras:
    """Camera frames rendered by `n` worker processes, neighbouring cameras on one worker (so a camera
    facing along the motion, whose frames cost most, shares a worker with one facing sideways). Threads would
    share one interpreter lock, and much of a frame's work is short numpy calls that hold it."""

    def __init__(self, truths: tuple[CameraTruth, ...], n: int, scenario: str, duration: float, lux: float,
                 seed: int, profile: Profile = IDEAL):
        ctx = mp.get_context("spawn")
        self.owner = {i: i * n // len(truths) for i in range(len(truths))}
        self.conns, self.procs = [], []
        saved = {k: os.environ.get(k) for k in _ONE_THREAD}
        os.environ.update({k: "1" for k in _ONE_THREAD})  # workers inherit it: one core each, no spinning pools
        try:
            for w in range(n):
                mine = {i: truth for i, truth in enumerate(truths) if self.owner[i] == w}
                parent, child = ctx.Pipe()
                proc = ctx.Process(target=_camera_worker, args=(child, seed, scenario, duration, lux, mine, profile),
                                   name=f"sim-cameras-{w}", daemon=True)
                proc.start()
                child.close()
                self.conns.append(parent)
                self.procs.append(proc)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        self.waiting: deque[list[int]] = deque()  # per submitted window, the workers that owe a reply

    def submit(self, jobs: dict[int, Job]) -> None:
        waiting = []
        for w, conn in enumerate(self.conns):
            mine = {i: j for i, j in jobs.items() if self.owner[i] == w}
            if mine:
                conn.send(mine)
                waiting.append(w)
        self.waiting.append(waiting)

    def collect(self) -> dict[int, list]:
        out: dict[int, list] = {}
        for w in self.waiting.popleft():
            reply = self.conns[w].recv()
            if isinstance(reply, BaseException):
                raise reply
            out.update(reply)
        return dict(sorted(out.items()))

    def close(self) -> None:
        for conn in self.conns:
            try:
                conn.send(None)
            except (BrokenPipeError, OSError):
                pass
        for proc in self.procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
        for conn in self.conns:
            conn.close()


def lidar_setup(scenario: str, duration: float | None, seed: int, lidar: str, dual: bool,
                clock: LidarClock | None = None, profile: str | Profile = IDEAL
                ) -> tuple[Trajectory, Scene, SimRig, LidarSim]:
    """The trajectory, scene, true rig and simulated LiDAR of a recording (shared by `simulate` and live mode,
    so both produce the same packets for the same arguments)."""
    prof = get_profile(profile)
    traj = make_trajectory(scenario, duration)
    scene = build_scene(seed, prof)
    truth = default_rig(seed, lidar=get_model(lidar).name, dual=dual, profile=prof)
    if clock is not None:
        truth = replace(truth, lidar=replace(truth.lidar, clock_offset_s=clock.offset_s,
                                             clock_drift_ppm=clock.drift_ppm, receive_jitter_s=clock.jitter_s))
    lidar_sim = LidarSim(scene, truth.rig.lidar, truth.lidar, seed, EPOCH_US, make_person(prof, scenario))
    return traj, scene, truth, lidar_sim


@dataclass(frozen=True)
class LidarClock:
    """The sensor clock against the host's (see `LidarTruth`): offset s, drift ppm, receive jitter s."""

    offset_s: float = 0.0
    drift_ppm: float = 0.0
    jitter_s: float = 25e-6


def window_bounds(traj: Trajectory) -> list[tuple[float, float]]:
    """The recording's 0.1 s work windows (start s, end s)."""
    n_windows = int(np.ceil(traj.duration / WINDOW_S - 1e-9))
    return [(win * WINDOW_S, min((win + 1) * WINDOW_S, traj.duration)) for win in range(n_windows)]


def lidar_window(lidar_sim: LidarSim, traj: Trajectory, win: int, w0: float, w1: float) -> LidarPackets:
    """The packets of one window (the window index seeds the range noise)."""
    lp = lidar_sim.simulate(traj, w0, w1, win)
    return _select(lp, lp.time_s + lidar_sim.offsets[-1, 0] < traj.duration)  # the sensor stops at the end


def lidar_windows(lidar_sim: LidarSim, traj: Trajectory) -> Iterator[tuple[int, float, float, LidarPackets]]:
    """(window index, start s, end s, packets) for every window of the recording, in time order."""
    for win, (w0, w1) in enumerate(window_bounds(traj)):
        yield win, w0, w1, lidar_window(lidar_sim, traj, win, w0, w1)


def simulate(out_mcap: str | Path, scenario: str = "eval", lux: float = 480.0, duration: float | None = None,
             seed: int = 0, lidar: str = "puck-hires", dual: bool = False,
             progress: Callable[[float, float], None] | None = None, workers: int = 2,
             cameras: tuple[str, ...] | None = None, clock: LidarClock | None = None,
             profile: str | Profile = IDEAL) -> SimResult:
    """Write a simulated recording to `out_mcap` and its truth and nominal rig beside it; `cameras=()` makes a
    LiDAR-only one; `profile` is `ideal` (the default), `field` or a `Profile`."""
    start_clock = time.perf_counter()
    out_mcap = Path(out_mcap)
    prof = get_profile(profile)
    traj, scene, truth, lidar_sim = lidar_setup(scenario, duration, seed, lidar, dual, clock, prof)
    if cameras is not None:
        truth = truth.with_cameras(cameras)
    nominal = nominal_rig(truth, seed)
    tracks = [_CameraTrack(c, i) for i, c in enumerate(truth.cameras)]
    epoch_ns = EPOCH_US * 1000
    stamp_rng = np.random.default_rng(np.random.SeedSequence([seed, 0x57A3]))

    truth_yaml, truth_npz, rig_yaml = sidecar_paths(out_mcap)
    save_rig(nominal, rig_yaml)
    metadata = {META_SOURCE: "litmap sim", META_RECORDER_VERSION: RECORDER_VERSION, "scenario": scenario,
                "lux": repr(float(lux)), "seed": str(seed), "duration_s": repr(traj.duration),
                META_LIDAR_MODEL: truth.rig.lidar.model, "return_mode": truth.rig.lidar.return_mode,
                META_RIG: dump_rig(nominal)}
    if not prof.ideal:
        metadata["profile"] = prof.name

    heap: list[tuple[int, int, Callable[[RecordingWriter], None]]] = []
    seq = 0
    pending: list[LidarPackets] = []
    rot_packets: list[int] = []
    rot_returns: list[int] = []
    rot_index: list[int] = []
    total_packets = 0
    schedules = [frame_times(s.truth.camera.fps, s.truth.phase_s, traj.duration) if s.truth.field is None
                 else np.zeros(0) for s in tracks]
    cursors = [0] * len(tracks)

    def push(log_ns: int, fn: Callable[[RecordingWriter], None]) -> None:
        nonlocal seq
        heapq.heappush(heap, (log_ns, seq, fn))
        seq += 1

    def flush_rotation(parts: list[LidarPackets]) -> None:
        pk = np.concatenate([p.packets for p in parts])
        st = np.concatenate([p.stamps_ns for p in parts])
        rot_index.append(int(parts[0].rotation[0]))
        rot_packets.append(len(pk))
        rot_returns.append(int(sum(int(p.returns.sum()) for p in parts)))
        push(int(st[-1]), lambda w, pk=pk, st=st: w.write_velodyne_scan(pk, st))

    if not tracks:
        cams: _InProcessCameras | _ProcessCameras = _InProcessCameras((), scene, traj, lux, seed)
    elif workers <= 1:
        cams = _InProcessCameras(truth.cameras, scene, traj, lux, seed, lidar_sim.person)
    else:
        cams = _ProcessCameras(truth.cameras, min(workers, len(tracks)), scenario, traj.duration, lux, seed, prof)
    try:
        with RecordingWriter(out_mcap, metadata=metadata) as writer:
            for s in tracks:
                c = nominal.camera(s.truth.name)
                for k in range(int(np.ceil(traj.duration / CAMERA_INFO_PERIOD_S))):
                    ns = epoch_ns + int(round(k * CAMERA_INFO_PERIOD_S * 1e9))
                    push(ns, lambda w, c=c, ns=ns: w.write_camera_info(c.name, c.width, c.height, c.K, c.D,
                                                                          "plumb_bob", ns))
            windows = window_bounds(traj)

            def jobs_for(w1: float) -> dict[int, Job]:
                jobs: dict[int, Job] = {}
                for i, times in enumerate(schedules):
                    if tracks[i].truth.field is not None:
                        jobs[i] = w1  # a webcam keeps its own clock
                        continue
                    while cursors[i] < len(times) and times[cursors[i]] < w1:
                        jobs.setdefault(i, []).append((cursors[i], float(times[cursors[i]])))  # type: ignore[union-attr]
                        cursors[i] += 1
                return jobs

            # cameras render a few windows ahead while this process makes the packets and writes
            for ahead in range(min(LOOKAHEAD_WINDOWS, len(windows))):
                cams.submit(jobs_for(windows[ahead][1]))
            for win, (w0, w1) in enumerate(windows):
                if win + LOOKAHEAD_WINDOWS < len(windows):
                    cams.submit(jobs_for(windows[win + LOOKAHEAD_WINDOWS][1]))
                lp = lidar_window(lidar_sim, traj, win, w0, w1)
                total_packets += len(lp.packets)
                for r in np.unique(lp.rotation):
                    part = _select(lp, lp.rotation == r)
                    if pending and pending[0].rotation[0] != r:
                        flush_rotation(pending)
                        pending = []
                    pending.append(part)
                for i, frames in cams.collect().items():
                    s = tracks[i]
                    if s.truth.field is not None:
                        _push_field_frames(s, frames, push)
                        continue
                    for _k, t, jpeg, row in frames:
                        exp = row[2]
                        stamp = epoch_ns + int(round((t + stamp_rng.normal(0, STAMP_JITTER_S)) * 1e9))
                        log = epoch_ns + int(round((t + exp / 2 + READOUT_S + stamp_rng.uniform(0.001, 0.003)) * 1e9))
                        s.frames.append((row[0], (stamp - epoch_ns) * 1e-9, *row[2:]))
                        name = s.truth.name
                        push(log, lambda w, name=name, jpeg=jpeg, stamp=stamp, log=log:
                             w.write_compressed_image(name, jpeg, stamp, log_time_ns=log))
                        push(log, lambda w, name=name, stamp=stamp, log=log, e=row[2], g=row[3]:
                             w.write_camera_exposure(name, stamp, e, g, log_time_ns=log))
                horizon = epoch_ns + int(round((w0 - 0.2) * 1e9))
                while heap and heap[0][0] < horizon:
                    heapq.heappop(heap)[2](writer)
                if progress is not None:
                    progress(w1, traj.duration)
            if pending:
                flush_rotation(pending)
            while heap:
                heapq.heappop(heap)[2](writer)
    finally:
        cams.close()

    _write_truth(truth_yaml, truth_npz, scene, truth, traj, lux, seed, tracks, rot_index, rot_packets, rot_returns,
                 nominal, lidar_sim.person)
    return SimResult(out_mcap, truth_yaml, truth_npz, rig_yaml, len(rot_packets), total_packets,
                     {s.truth.name: sum(1 for f in s.frames if len(f) <= 7 or f[13] != 0) for s in tracks},
                     {s.truth.name: float(np.mean([f[6] for f in s.frames])) if s.frames else 0.0
                      for s in tracks},
                     time.perf_counter() - start_clock)


def _push_field_frames(track: _CameraTrack, frames: list[FieldFrame], push) -> None:
    """A webcam's frames into the heap: delivered ones (and repeats) as images and exposures."""
    name = track.truth.name
    for fr in frames:
        track.frames.append(fr.row)
        if fr.jpeg is None:
            continue
        push(fr.log_ns, lambda w, jpeg=fr.jpeg, stamp=fr.stamp_ns, log=fr.log_ns:
             w.write_compressed_image(name, jpeg, stamp, log_time_ns=log))
        push(fr.log_ns, lambda w, stamp=fr.stamp_ns, log=fr.log_ns, e=fr.exposure_s, g=fr.gain:
             w.write_camera_exposure(name, stamp, e, g, log_time_ns=log))


def _select(lp: LidarPackets, mask: np.ndarray) -> LidarPackets:
    return LidarPackets(lp.packets[mask], lp.stamps_ns[mask], lp.time_s[mask], lp.rotation[mask], lp.returns[mask])


def _write_truth(yaml_path: Path, npz_path: Path, scene: Scene, truth: SimRig, traj: Trajectory, lux: float, seed: int,
                 tracks: list[_CameraTrack], rot_index: list[int], rot_packets: list[int],
                 rot_returns: list[int], nominal: Any = None, person: Person | None = None) -> None:
    doc: dict[str, Any] = {
        "scenario": traj.name, "duration_s": traj.duration, "lux": float(lux), "seed": seed,
        "epoch_ns": EPOCH_US * 1000,
        "time": "truth times are seconds since epoch_ns; recording stamps are epoch_ns + t",
        "scene": {"seed": scene.seed, "objects": [
            {"id": o.id, "kind": o.kind, "material": o.material, "centre": list(o.centre), "size": list(o.size),
             "yaw_deg": o.yaw_deg} for o in scene.objects]},
        "true_colour": "recorder.sim.scene.build_scene(scene.seed).true_colour(points_world): sRGB 0..1",
        "lidar": {"model": truth.rig.lidar.model, "rpm": truth.rig.lidar.rpm,
                  "return_mode": truth.rig.lidar.return_mode, "range_noise_m": truth.lidar.range_noise_m,
                  "max_range_m": truth.lidar.max_range_m, "clock_offset_s": truth.lidar.clock_offset_s,
                  "clock_drift_ppm": truth.lidar.clock_drift_ppm, "receive_jitter_s": truth.lidar.receive_jitter_s,
                  "clock": "sensor clock = t * (1 + drift_ppm 1e-6) + offset_s; host stamps = t (+ latency)"},
        "rig": rig_to_dict(truth.rig),
        "cameras": [sim_camera_dict(s.truth) for s in tracks],
    }
    if nominal is not None:
        doc["nominal_error"] = nominal_error(truth.rig, nominal)
    if not truth.profile.ideal:
        doc["profile"] = truth.profile.summary()
        doc["scene"]["tunnel"] = scene.spec.tunnel
        if scene.lighting is not None:
            doc["lighting"] = scene.lighting.describe()
        if truth.lidar.field is not None:
            doc["lidar"]["field"] = truth.lidar.field.summary()
        if person is not None:
            doc["person"] = person.describe()
        doc["camera_frames"] = {"columns": list(FIELD_COLUMNS), "delivered": "1 delivered, 0 dropped, 2 a repeat "
                                "of frame content_of", "stamp_t": "NaN when dropped",
                                "awb": "white balance gains (R, G, B) on the linear signal"}
    yaml_path.write_text(dump_yaml(doc))
    t = np.arange(0.0, traj.duration + 1e-9, 0.01)
    arrays: dict[str, np.ndarray] = {
        "trajectory_t": t, "trajectory_world_T_lidar": traj.poses(t),
        "rotation_index": np.asarray(rot_index, np.int64), "rotation_packets": np.asarray(rot_packets, np.int64),
        "rotation_returns": np.asarray(rot_returns, np.int64),
    }
    if truth.lidar.field is not None:
        arrays["laser_range_offset_m"] = np.asarray(truth.lidar.field.range_offset_m)
        arrays["laser_intensity_gain"] = np.asarray(truth.lidar.field.intensity_gain)
    if person is not None:
        x, y, _ = person.position(t)
        arrays["person_t"], arrays["person_xy"] = t, np.stack([x, y], 1)
    for s in tracks:
        if s.truth.field is not None:
            f = np.asarray(s.frames, np.float64).reshape(-1, len(FIELD_COLUMNS))
            for j, col in enumerate(FIELD_COLUMNS):
                arrays[f"{s.truth.name}/{col}"] = f[:, j]
            arrays[f"{s.truth.name}/mixing"] = np.asarray(s.truth.field.mixing)
        f = np.asarray([r[:7] for r in s.frames], np.float64).reshape(-1, 7)
        name = s.truth.name
        arrays[f"{name}/capture_t"] = f[:, 0]
        arrays[f"{name}/stamp_t"] = f[:, 1]
        arrays[f"{name}/exposure_s"] = f[:, 2]
        arrays[f"{name}/gain"] = f[:, 3]
        arrays[f"{name}/subframes"] = f[:, 4].astype(np.int64)
        arrays[f"{name}/blur_px"] = f[:, 5]
        arrays[f"{name}/brightness"] = f[:, 6]
        arrays[f"{name}/T_cam_lidar"] = s.truth.camera.T_cam_lidar
        arrays[f"{name}/K"] = s.truth.camera.K
        arrays[f"{name}/D"] = np.asarray(s.truth.camera.D)
    np.savez_compressed(npz_path, **arrays)


def load_truth(out_mcap_or_truth: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(truth yaml mapping, truth arrays) of a simulated recording (pass the .mcap or the .truth.yaml)."""
    p = Path(out_mcap_or_truth)
    if p.name.endswith(".truth.yaml"):
        p = Path(str(p)[: -len(".truth.yaml")] + ".mcap")
    y, z, _ = sidecar_paths(p)
    with np.load(z) as data:
        arrays = {k: data[k] for k in data.files}
    return yaml.safe_load(y.read_text()), arrays


def true_trajectory(recording: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(times on the recording's clock in s, world_T_lidar (N, 4, 4)) of a simulated recording: what an
    estimated trajectory is scored against."""
    return trajectory_of(*load_truth(recording))


def trajectory_of(doc: dict[str, Any], arrays: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """`true_trajectory` from a truth already loaded (`load_truth`)."""
    return doc["epoch_ns"] * 1e-9 + arrays["trajectory_t"], arrays["trajectory_world_T_lidar"]
