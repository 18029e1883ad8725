"""Simulator benchmark: generation times of both profiles, the field profile's measured figures, README mosaics.

    .venv/bin/python tests/bench/bench_sim.py record DIR [--profiles ideal,field] [--cases eval_light,...]
    .venv/bin/python tests/bench/bench_sim.py figures DIR [--docs docs/sim]

`record` makes each recording with `litmap sim` in a fresh process, one after another (25 s eval LIGHT and
DARK, 20 s calib, 30 s walk), and prints wall-clock and CPU seconds with the machine's load average (this
machine is shared: the load says how much of it the run had). `figures` measures the recordings in DIR
with tests/sim/field_measures.py (the tests' own measurements) and writes the LIGHT/DARK mosaics.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "sim"))

CASES = {
    "eval_light": ["--scenario", "eval", "--lux", "480"],
    "eval_dark": ["--scenario", "eval", "--lux", "0.5"],
    "calib": ["--scenario", "calib"],
    "walk": ["--scenario", "walk"],
}
CAMERAS = ("cam_front", "cam_left", "cam_back", "cam_right")


def record(out: Path, profiles: list[str], cases: list[str]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    times_path = out / "times.json"
    times = json.loads(times_path.read_text()) if times_path.exists() else {}
    for profile in profiles:
        for case in cases:
            name = f"{profile}_{case}"
            cmd = [sys.executable, "-m", "replay.cli", "sim", "record", str(out / f"{name}.mcap"), "--force",
                   "--profile", profile, *CASES[case]]
            load0 = os.getloadavg()[0]
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
            wall = time.perf_counter() - t0
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
            times[name] = {"wall_s": round(wall, 1), "cpu_s": round(cpu, 1), "load_before": round(load0, 2),
                           "load_after": round(os.getloadavg()[0], 2)}
            print(f"{name:18s} {wall:7.1f} s wall {cpu:7.1f} s CPU  load {load0:.1f} → {os.getloadavg()[0]:.1f}",
                  flush=True)
            times_path.write_text(json.dumps(times, indent=1))


def _last_frame(path: Path, camera: str) -> np.ndarray:
    from field_measures import decode, images

    msgs, _ = images(path, camera)
    return decode(msgs[-1])


def mosaics(src: Path, docs: Path) -> None:
    """Per profile, each camera's LIGHT and DARK frame side by side (640×360 each), one JPEG."""
    docs.mkdir(parents=True, exist_ok=True)
    for profile in ("ideal", "field"):
        light, dark = src / f"{profile}_eval_light.mcap", src / f"{profile}_eval_dark.mcap"
        if not (light.exists() and dark.exists()):
            continue
        rows = []
        for cam in CAMERAS:
            pair = [cv2.resize(_last_frame(p, cam), (640, 360), interpolation=cv2.INTER_AREA) for p in (light, dark)]
            row = np.hstack(pair)
            cv2.putText(row, f"{cam}  LIGHT 480 lx", (10, 26), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2)
            cv2.putText(row, "DARK 0.5 lx", (650, 26), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2)
            rows.append(row)
        out = docs / f"{profile}_light_dark.jpg"
        for q in (85, 80, 75, 70, 60):
            ok, buf = cv2.imencode(".jpg", np.vstack(rows), [cv2.IMWRITE_JPEG_QUALITY, q])
            if len(buf) < 290_000:
                break
        out.write_bytes(buf.tobytes())
        print(f"{out}: {len(buf) // 1000} KB (quality {q})")


def _brightness(path: Path, camera: str) -> tuple[float, float]:
    from recorder.recording import RecordingReader

    with RecordingReader(path) as r:
        values = [cv2.imdecode(np.frombuffer(m.data, np.uint8), cv2.IMREAD_GRAYSCALE).mean() / 255
                  for m in r.images(camera)]
    return float(np.mean(values)), float(np.std(values))


def _print_dropouts(d: dict) -> None:
    for lo, hi, share, predicted, n in d["by_range"]:
        print(f"- range {lo}-{hi} m: dropout {share:.3f} (model {predicted:.3f}, {n} firings)")
    for lo, hi, share, predicted, n in d["by_reflectivity"]:
        print(f"- reflectivity {lo}-{hi} at 4-12 m: dropout {share:.3f} (model {predicted:.3f}, {n} firings)")


def figures(src: Path) -> None:
    import field_measures as fm

    from recorder.sim import load_truth

    print("\n## brightness (mean, frame-to-frame σ) of the 25 s eval recordings")
    for profile in ("ideal", "field"):
        for case in ("eval_light", "eval_dark"):
            p = src / f"{profile}_{case}.mcap"
            if p.exists():
                cells = ", ".join(f"{c} {m:.3f} ± {s:.4f}" for c in CAMERAS for m, s in [_brightness(p, c)])
                print(f"- {profile} {case}: {cells}")
    light, dark = src / "field_eval_light.mcap", src / "field_eval_dark.mcap"
    if not light.exists():
        return
    print("\n## frame rate, exposure, gain (field)")
    for label, path in (("LIGHT", light), ("DARK", dark)):
        for cam, (expected, fps, exp, gain, max_exp, max_gain) in fm.measure_frame_rates(path).items():
            print(f"- {label} {cam}: {fps:.2f} fps (configured in the dark: {expected:g}), exposure {exp * 1000:.1f} ms"
                  f" (max {max_exp * 1000:.1f}), gain {gain:.2f} (max {max_gain:g})")
    print("\n## stamps (field LIGHT, 25 s)")
    for cam in CAMERAS:
        m = fm.measure_stamps(light, cam)
        print(f"- {cam}: latency {m['latency'] * 1000:.2f} ms (configured {m['latency_configured'] * 1000:.2f}), "
              f"jitter {m['jitter'] * 1000:.2f} ms ({m['jitter_configured'] * 1000:.2f}), drops found from stamps "
              f"{m['drops_measured']} = truth {m['drops_true']} of {m['frames']} ({m['drops_true'] / m['frames']:.3%},"
              f" configured {m['drop_rate']:.1%}), repeats {m['repeats_measured']} = {m['repeats_true']} "
              f"({m['repeats_true'] / m['frames']:.3%}, configured {m['dup_rate']:.1%})")
    truth, arrays = load_truth(light)
    q = np.concatenate([arrays[f"{c}/jpeg_quality"] for c in CAMERAS])
    print(f"- JPEG quality {q.min():.0f}-{q.max():.0f} (median {np.median(q):.0f})")
    print("\n## photometry (field, steady light)")
    steady = src / "steady.mcap"
    if not steady.exists():
        from recorder.sim import simulate
        from recorder.sim.profile import FIELD, with_changes

        simulate(steady, "eval", lux=480, duration=0.2, seed=3, cameras=("cam_front", "cam_back"),
                 profile=with_changes(FIELD, light={"mains_hz": 0.0}))
    f = fm.measure_falloff(steady)
    measured = f["e_bright"] * f["bright"] / (f["e_dim"] * f["dim"])
    print(f"- falloff: brightest tenth of wall pixels gets {f['e_bright'] / f['e_dim']:.2f}× the dimmest tenth's "
          f"light (configured lamps); measured signal ratio {measured:.2f}×; measured/expected {f['bright']:.3f}"
          f" and {f['dim']:.3f}")
    s = fm.measure_shadows(steady)
    print(f"- shadows: floor in shadow gets {s['e_shadow'] / s['e_sunny']:.2f}× the lit floor's light (expected); "
          f"measured/expected shadow {s['shadow']:.3f}, lit {s['sunny']:.3f}; measured/unshadowed expected "
          f"{s['measured_darkening']:.2f}")
    for cam, (configured, measured, worst) in fm.measure_vignetting().items():
        print(f"- vignetting {cam}: corner/centre configured {configured:.2f}, measured {measured:.3f} "
              f"(worst patch error {worst:.3f})")
    fb = fm.measure_flicker_bands(light)
    print(f"- flicker bands (cam_back): expected row swing {fb['swing_expected']:.3f}, measured "
          f"{fb['swing_measured']:.3f}, correlation {fb['corr']:.3f}, slope {fb['slope']:.2f}")
    print("\n## truth against the data (field LIGHT, first 5 rotations)")
    for cam in ("cam_front", "cam_left"):
        m = fm.measure_truth_agreement(light, cam)
        print(f"- {cam}: median range − rendered depth {m['median_diff'] * 1000:.2f} mm over {m['compared']} points;"
              f" depth-step points on edges {m['edge_hit']:.2f} (other points {m['edge_base']:.2f}, with the nominal "
              f"rig {m['edge_hit_nominal']:.2f})")
    print(f"- nominal rig error: {truth['nominal_error']}")
    print("\n## LiDAR (field LIGHT, first 5 rotations)")
    _print_dropouts(fm.measure_dropouts(light))
    o = fm.measure_laser_offsets(light)
    err = np.abs(o["recovered"] - o["true"])
    print(f"- per-laser range offsets (relief walls, mesh truth): true {o['true'].min() * 100:.1f} to "
          f"{o['true'].max() * 100:.1f} cm, recovered to {err.max() * 1000:.2f} mm at worst")
    print(f"- per-laser median intensity {o['intensity'].min():.0f}-{o['intensity'].max():.0f}")
    flat = src / "flat.mcap"
    if not flat.exists():
        from recorder.sim import simulate
        from recorder.sim.profile import FIELD, with_changes

        # the tests' flat-wall LiDAR (box tunnel, no relief), LiDAR only
        simulate(flat, "eval", duration=0.5, seed=3, cameras=(),
                 profile=with_changes(FIELD, scene={"tunnel": "box", "relief_m": 0.0, "floor_relief_m": 0.0}))
    print("\n## LiDAR (field, flat walls: box tunnel without relief, 0.5 s, as tests/sim/test_field_lidar.py)")
    _print_dropouts(fm.measure_dropouts(flat))
    o = fm.measure_laser_offsets(flat)
    err = np.abs(o["recovered"] - o["true"])
    print(f"- per-laser range offsets: true {o['true'].min() * 100:.1f} to {o['true'].max() * 100:.1f} cm "
          f"(spread {np.ptp(o['true']) * 100:.1f} cm), recovered to {err.max() * 1000:.2f} mm at worst "
          f"(median error {np.median(err) * 1000:.2f} mm, ≥ {o['points'].min()} wall points per laser)")
    print(f"- per-laser median intensity {o['intensity'].min():.0f}-{o['intensity'].max():.0f}, correlation with "
          f"the truth's gains {np.corrcoef(o['gains'], o['intensity'] / np.median(o['intensity']))[0, 1]:.2f}")
    ideal = src / "ideal_eval_light.mcap"
    if ideal.exists():
        oi = fm.measure_laser_offsets(ideal)
        print(f"- ideal per-laser median intensity {oi['intensity'].min():.0f}-{oi['intensity'].max():.0f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("record", "figures"))
    ap.add_argument("dir", type=Path)
    ap.add_argument("--profiles", default="ideal,field")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--docs", type=Path, default=ROOT / "docs" / "sim")
    a = ap.parse_args()
    if a.what == "record":
        record(a.dir, a.profiles.split(","), a.cases.split(","))
    else:
        mosaics(a.dir, a.docs)
        figures(a.dir)


if __name__ == "__main__":
    main()
