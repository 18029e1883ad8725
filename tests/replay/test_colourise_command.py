"""`litmap colourise`: real scans and photos through the fusion code, and the same colours as a recording."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import yaml
from litmap_cli import litmap

from calib.rig import load_rig, rig_from_dict
from replay.colourise import colourise_files
from replay.pointclouds import read_scan

PJLAB = {"ours_2": "calib.jpg", "ours_3": "calib.png"}


def _pjlab_rig(shared_data, name: str, tmp_path):
    folder = shared_data / "lidar_camera_pjlab" / name
    fields = dict(line.split(":", 1) for line in (folder / "calib.txt").read_text().strip().splitlines())
    k = np.array(fields["K"].split(), float).reshape(3, 3)
    d = np.array(fields["D"].split(), float)
    t = np.vstack([np.array(fields["T"].split(), float).reshape(3, 4), [0, 0, 0, 1]])
    image = cv2.imread(str(folder / PJLAB[name]))
    rig = {"lidar": {"model": "HDL-32E"}, "cameras": [
        {"name": "front", "width": image.shape[1], "height": image.shape[0], "fps": 10, "K": k.tolist(),
         "D": d.tolist(), "T_cam_lidar": t.tolist()}]}
    path = tmp_path / f"{name}.rig.yaml"
    path.write_text(yaml.safe_dump(rig))
    return folder, path, image


def _by_position(xyz: np.ndarray) -> np.ndarray:
    """An order of the points by position: the same points in two files, whatever their order, match."""
    return np.lexsort((xyz[:, 2], xyz[:, 1], xyz[:, 0]))


def _plain_reference(scan, cam, image):
    """OpenCV's own projection through K, D, T and the 3×3 mean at the projected (sub-pixel) position."""
    t = cam.T_cam_lidar
    pc = scan.xyz.astype(np.float64) @ t[:3, :3].T + t[:3, 3]
    front = pc[:, 2] > 0.05
    uv = np.full((len(pc), 2), -1e6, np.float32)
    uv[front] = cv2.projectPoints(pc[front], np.zeros(3), np.zeros(3), cam.K, cam.D)[0].reshape(-1, 2)
    inside = front & (uv[:, 0] >= -0.5) & (uv[:, 0] < cam.width - 0.5) & (uv[:, 1] >= -0.5) & \
        (uv[:, 1] < cam.height - 0.5)
    mean = cv2.blur(image.astype(np.float32), (3, 3), borderType=cv2.BORDER_REPLICATE)
    n = len(uv)
    pad = np.full((-n % 1024, 2), -1e6, np.float32)
    grid = np.vstack([uv, pad]).reshape(-1, 1024, 2)  # remap wants maps under 32767 wide
    rgb = cv2.remap(mean, grid[..., 0], grid[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return inside, np.floor(rgb.reshape(-1, 3)[:n, ::-1] + 0.5)


@pytest.mark.parametrize("name", sorted(PJLAB))
def test_real_frames_agree_with_a_plain_opencv_reference(shared_data, tmp_path, name):
    folder, rig_path, image = _pjlab_rig(shared_data, name, tmp_path)
    header = (folder / "calib.pcd").read_bytes()[:400].decode(errors="replace")
    points = int(next(line.split()[1] for line in header.splitlines() if line.startswith("POINTS")))
    scan = read_scan(folder / "calib.pcd")
    assert "binary_compressed" in header and len(scan) == points  # every point of the compressed PCD
    out = tmp_path / f"{name}.ply"
    if name == "ours_2":  # once as a user runs it
        result = litmap("colourise", folder / "calib.pcd", "--image", f"front={folder / PJLAB[name]}", "--rig",
                        rig_path, "-o", out)
        assert "points coloured" in result.stdout
        report = None
    else:
        report = colourise_files(folder / "calib.pcd", {"front": folder / PJLAB[name]}, load_rig(rig_path), out)
    assert out.exists() and (tmp_path / f"{name}.front.png").exists()
    import open3d as o3d

    cloud = o3d.t.io.read_point_cloud(str(out))
    assert len(cloud.point["positions"]) == points
    coloured = report.scan if report else None
    if coloured is None:  # read the result back from the PLY the command wrote
        data = out.read_bytes()
        body = data[data.index(b"end_header\n") + len(b"end_header\n"):]
        rec = np.frombuffer(body, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"),
                                         ("blue", "u1"), ("camera", "i1"), ("coloured", "u1"), ("occluded", "u1"),
                                         ("intensity", "u1")])
        rgb = np.column_stack([rec["red"], rec["green"], rec["blue"]])
        is_coloured, occluded = rec["coloured"].astype(bool), rec["occluded"].astype(bool)
    else:
        rgb, is_coloured, occluded = coloured.rgb, coloured.coloured, coloured.occluded
    cam = load_rig(rig_path).camera("front")
    inside, reference = _plain_reference(scan, cam, image)
    share = (is_coloured & inside).sum() / inside.sum()
    agree = np.abs(rgb[is_coloured & inside].astype(int) - reference[is_coloured & inside]).max(1) <= 3
    print(f"{name}: {inside.sum()} points in the photo, {100 * share:.1f} % coloured, {100 * agree.mean():.1f} % "
          f"within 3 levels of the plain reference, {(inside & occluded).sum()} occluded")
    assert share >= 0.90
    assert agree.mean() >= 0.95
    # the points in view left uncoloured were occluded (a handful on the image border or beyond the lens's
    # valid radius aside)
    assert (inside & ~is_coloured & ~occluded).sum() <= 0.005 * inside.sum()


def test_same_colours_as_the_recording_path(shared_data, tmp_path):
    """The shared VLP-16 capture with a synthetic camera: the recording path and `litmap colourise` on the
    exported first rotation give every point the same colour."""
    from calib.camera import rotation
    from fusion.sync import sweep_time
    from recorder.recording import RecordingReader, RecordingWriter
    from replay.pipeline import Pipeline
    from replay.streams import RecordingStreams

    mcap = tmp_path / "vlp16.mcap"
    litmap("import", shared_data / "velodyne" / "vlp-16-test-90deg-1-50-frames.pcap", "-o", mcap, "--model", "VLP-16")
    t_lidar_cam = np.eye(4)
    t_lidar_cam[:3, :3] = rotation([0, 0, 0.3]) @ np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])
    t_lidar_cam[:3, 3] = [0.05, 0.0, 0.08]
    rig = rig_from_dict({"lidar": {"model": "VLP-16"}, "cameras": [
        {"name": "cam", "source": "testpattern:cam", "width": 640, "height": 480, "fps": 30,
         "K": [[420, 0, 320], [0, 420, 240], [0, 0, 1]], "D": [-0.05, 0.01, 0, 0, 0],
         "T_cam_lidar": np.linalg.inv(t_lidar_cam).tolist()}]})
    rng = np.random.default_rng(3)
    image = cv2.resize(rng.integers(0, 256, (60, 80, 3), dtype=np.uint8), (640, 480), interpolation=cv2.INTER_NEAREST)
    first = next(iter(RecordingStreams(mcap, rig=rig).scans()))
    stamp_ns = int(round(sweep_time(first, rig.camera("cam")) * 1e9))
    with_cam = tmp_path / "with_cam.mcap"
    ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 95])
    with RecordingReader(mcap) as r, RecordingWriter(with_cam, metadata=r.metadata()["litmap"]) as w:
        for msg in r.messages():
            w.write_raw(msg.topic, msg.schema_name, bytes(msg.data), msg.log_time_ns, msg.publish_time_ns)
        w.write_compressed_image("cam", jpeg.tobytes(), stamp_ns)
    coloured = next(iter(Pipeline.open(with_cam, rig=rig, resolution="full").run()))  # (the CLI's photo is whole)
    assert "cam" in coloured.rotation.frames and coloured.stats.coloured > 1000
    # the CLI path: the same rotation exported, the same photo, the same rig
    litmap("export", with_cam, "-o", tmp_path / "frames", "--model", "VLP-16")
    (tmp_path / "cam.png").write_bytes(cv2.imencode(".png", cv2.imdecode(jpeg, cv2.IMREAD_COLOR))[1].tobytes())
    rig_path = tmp_path / "rig.yaml"
    from calib.rig import save_rig

    save_rig(rig, rig_path)
    litmap("colourise", tmp_path / "frames" / "frame_00000.npz", "--image", f"cam={tmp_path / 'cam.png'}",
           "--rig", rig_path, "-o", tmp_path / "cli.npz")
    with np.load(tmp_path / "cli.npz") as z:
        cli_xyz, cli_rgb, cli_col = z["xyz"], z["rgb"], z["coloured"]
    rec_scan = coloured.scan.scan
    a, b = _by_position(rec_scan.xyz), _by_position(cli_xyz)
    np.testing.assert_array_equal(rec_scan.xyz[a], cli_xyz[b])
    np.testing.assert_array_equal(coloured.scan.coloured[a], cli_col[b])
    np.testing.assert_array_equal(coloured.scan.rgb[a], cli_rgb[b])


def _pcd(path, points: np.ndarray, data: str = "binary", declared: int | None = None) -> None:
    n = len(points) if declared is None else declared
    head = (f"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\n"
            f"POINTS {n}\nDATA {data}\n").encode()
    body = (points.astype("<f4").tobytes() if data == "binary"
            else "".join(f"{x} {y} {z}\n" for x, y, z in points).encode())
    path.write_bytes(head + body)


def test_scan_files_that_do_not_hold_what_they_declare_are_refused(shared_data, tmp_path):
    """Open3D reads a cut or mislabelled PCD/PLY without complaint (as garbage or zeros); litmap says which
    file and what is wrong, and reads every point of the intact ones."""
    from replay.pointclouds import ScanFileError

    rng = np.random.default_rng(3)
    pts = rng.uniform(-20, 20, (500, 3))
    for data in ("binary", "ascii"):
        _pcd(tmp_path / f"ok_{data}.pcd", pts, data)
        assert len(read_scan(tmp_path / f"ok_{data}.pcd")) == 500
        _pcd(tmp_path / f"cut_{data}.pcd", pts[:300], data, declared=500)
        with pytest.raises(ScanFileError, match="declares 500 points"):
            read_scan(tmp_path / f"cut_{data}.pcd")
    # what PCL and Open3D also read: bytes after the binary data (a newline), a header without POINTS
    binary = (tmp_path / "ok_binary.pcd").read_bytes()
    (tmp_path / "newline.pcd").write_bytes(binary + b"\n")
    assert len(read_scan(tmp_path / "newline.pcd")) == 500
    (tmp_path / "no_points.pcd").write_bytes(binary.replace(b"POINTS 500\n", b""))
    assert len(read_scan(tmp_path / "no_points.pcd")) == 500
    _pcd(tmp_path / "weird.pcd", pts, "weird")
    with pytest.raises(ScanFileError, match="DATA 'weird'"):
        read_scan(tmp_path / "weird.pcd")
    real = (shared_data / "lidar_camera_pjlab" / "ours_3" / "calib.pcd").read_bytes()
    (tmp_path / "half.pcd").write_bytes(real[: len(real) // 2])  # binary_compressed, cut
    with pytest.raises(ScanFileError, match="does not hold them"):
        read_scan(tmp_path / "half.pcd")
    kitti = np.column_stack([pts, np.ones(500)]).astype("<f4").tobytes()
    (tmp_path / "ok.bin").write_bytes(kitti)
    assert len(read_scan(tmp_path / "ok.bin")) == 500
    (tmp_path / "cut.bin").write_bytes(kitti[:-3])
    with pytest.raises(ScanFileError, match="not a multiple of 16"):
        read_scan(tmp_path / "cut.bin")
    (tmp_path / "empty.bin").write_bytes(b"")
    with pytest.raises(ScanFileError, match="no point with a return"):
        read_scan(tmp_path / "empty.bin")
    ply = "ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    (tmp_path / "cut.ply").write_text(ply + "1 2 3\n4 5 6\n")
    with pytest.raises(ScanFileError, match="declares 5 points"):
        read_scan(tmp_path / "cut.ply")
    (tmp_path / "ok.ply").write_text(ply + "".join(f"{x} {y} {z}\n" for x, y, z in pts[:5]))
    assert len(read_scan(tmp_path / "ok.ply")) == 5
    bad_type = real.replace(b"TYPE F F F F U F", b"TYPE Q F F F U F", 1)
    (tmp_path / "type.pcd").write_bytes(bad_type)
    with pytest.raises(ScanFileError, match=r"type.pcd: cannot read scan: Unsupported data type Q\.$"):
        read_scan(tmp_path / "type.pcd")


def test_colourise_never_writes_over_an_input_and_asks_before_replacing(shared_data, tmp_path):
    folder, rig_path, _ = _pjlab_rig(shared_data, "ours_3", tmp_path)
    scan, photo = tmp_path / "scan.pcd", tmp_path / "photo.png"
    scan.write_bytes((folder / "calib.pcd").read_bytes())
    photo.write_bytes((folder / "calib.png").read_bytes())
    before = {p: p.read_bytes() for p in (scan, photo, rig_path)}
    image = f"front={photo}"
    # the rig, and (through its overlay's name, OUT.CAMERA.png) the photo named as outputs
    result = litmap("colourise", scan, "--image", image, "--rig", rig_path, "-o", rig_path, ok=False)
    assert "names the input" in result.stderr and len(result.stderr.strip().splitlines()) == 1
    photo_named = tmp_path / "photo.front.png"
    photo_named.write_bytes(before[photo])
    result = litmap("colourise", scan, "--image", f"front={photo_named}", "--rig", rig_path, "-o",
                    tmp_path / "photo.ply", ok=False)
    assert "front overlay" in result.stderr and "names the input" in result.stderr
    assert all(p.read_bytes() == b for p, b in before.items()) and photo_named.read_bytes() == before[photo]
    out = tmp_path / "coloured.ply"
    litmap("colourise", scan, "--image", image, "--rig", rig_path, "-o", out)
    first = out.read_bytes()
    result = litmap("colourise", scan, "--image", image, "--rig", rig_path, "-o", out, ok=False)
    assert "already exists; pass --force" in result.stderr and out.read_bytes() == first
    litmap("colourise", scan, "--image", image, "--rig", rig_path, "-o", out, "--force")
    result = litmap("colourise", scan, "--image", image, "--rig", rig_path, "-o", tmp_path / "no" / "c.ply", ok=False)
    assert "does not exist" in result.stderr and not (tmp_path / "no").exists()


def _room_scan(rng) -> np.ndarray:
    """A 16-beam sweep (−15…15°, 0.2° steps) of a box room 10 × 10 × 6 m around the sensor."""
    elev, az = np.meshgrid(np.radians(np.arange(-15, 16, 2.0)), np.radians(np.arange(0, 360, 0.2)), indexing="ij")
    d = np.stack([np.cos(elev) * np.cos(az), np.cos(elev) * np.sin(az), np.sin(elev)], -1).reshape(-1, 3)
    with np.errstate(divide="ignore"):
        t = np.min(np.where(np.abs(d) > 1e-9, np.array([5.0, 5.0, 3.0]) / np.abs(d), np.inf), axis=1)
    return (d * t[:, None] * (1 + rng.normal(0, 1e-4, len(t)))[:, None]).astype(np.float32)


def _looking(forward) -> list:
    """T_cam_lidar of a level camera at the sensor looking along `forward` (x right, y down, z forward)."""
    f = np.asarray(forward, float)
    right = np.cross(f, [0, 0, 1.0])
    t = np.eye(4)
    t[:3, :3] = np.stack([right, [0, 0, -1.0], f])
    t[:3, 3] = [0.0, 0.02, -0.05]
    return t.tolist()


def test_every_scan_format_greyscale_photos_and_what_it_says(tmp_path):
    """One scan in each format `litmap colourise` reads (npz, PCD ascii and binary, PLY, KITTI .bin) gives the
    same colours; a greyscale photo gives grey ones; the colours are the photo's; the per-camera lines it
    prints are the written file's counts; each overlay is the photo with the visible points drawn on it."""
    import open3d as o3d

    rng = np.random.default_rng(5)
    xyz = _room_scan(rng)
    k = [[400.0, 0, 320], [0, 400.0, 240], [0, 0, 1]]
    rig = {"lidar": {"model": "VLP-16"}, "cameras": [
        {"name": "front", "width": 640, "height": 480, "fps": 10, "K": k, "D": [0, 0, 0, 0, 0],
         "T_cam_lidar": _looking([1, 0, 0])},
        {"name": "left", "width": 640, "height": 480, "fps": 10, "K": k, "D": [0, 0, 0, 0, 0],
         "T_cam_lidar": _looking([0, 1, 0])}]}
    rig_path = tmp_path / "rig.yaml"
    rig_path.write_text(yaml.safe_dump(rig))
    blocks = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)
    colour = cv2.resize(blocks, (640, 480), interpolation=cv2.INTER_NEAREST)  # 40 px blocks
    grey = cv2.resize(rng.integers(0, 256, (12, 16), dtype=np.uint8), (640, 480), interpolation=cv2.INTER_NEAREST)
    cv2.imwrite(str(tmp_path / "front.png"), colour)
    cv2.imwrite(str(tmp_path / "left.png"), grey)
    photos = {"front": tmp_path / "front.png", "left": tmp_path / "left.png"}
    intensity = rng.integers(0, 255, len(xyz)).astype(np.float32)
    np.savez(tmp_path / "scan.npz", xyz=xyz, intensity=intensity.astype(np.uint8))
    cloud = o3d.t.geometry.PointCloud(o3d.core.Tensor(xyz))
    cloud.point["intensity"] = o3d.core.Tensor(intensity[:, None])
    o3d.t.io.write_point_cloud(str(tmp_path / "scan.ply"), cloud)
    o3d.t.io.write_point_cloud(str(tmp_path / "scan_bin.pcd"), cloud)
    o3d.t.io.write_point_cloud(str(tmp_path / "scan_ascii.pcd"), cloud, write_ascii=True)
    np.column_stack([xyz, intensity]).astype("<f4").tofile(tmp_path / "scan.bin")
    loaded = load_rig(rig_path)
    results = {name: colourise_files(tmp_path / name, photos, loaded, tmp_path / f"{name}.out.npz")
               for name in ("scan.npz", "scan_bin.pcd", "scan_ascii.pcd", "scan.ply", "scan.bin")}
    first = results["scan.npz"].scan
    a = _by_position(first.scan.xyz)
    for name, report in results.items():  # the same points (in any order), so the same colours
        b = _by_position(report.scan.scan.xyz)
        assert len(b) == len(xyz), name
        np.testing.assert_allclose(report.scan.scan.xyz[b], first.scan.xyz[a], atol=1e-5, err_msg=name)
        np.testing.assert_array_equal(report.scan.coloured[b], first.coloured[a], err_msg=name)
        assert (np.abs(report.scan.rgb[b].astype(int) - first.rgb[a].astype(int)) <= 1).all(), name
    cams = first.cameras
    by_left = first.coloured & (first.camera == cams.index("left"))
    by_front = first.coloured & (first.camera == cams.index("front"))
    assert by_left.sum() > 1000 and by_front.sum() > 1000
    assert (first.rgb[by_left] == first.rgb[by_left][:, :1]).all()  # grey photo, grey colours
    # the front camera's colours are its photo's, away from the blocks' edges
    from fusion.colourise import camera_views, options_for_scan

    views = dict(zip(cams, camera_views(first.scan, [loaded.camera(n) for n in cams], options_for_scan(first.scan))))
    view = views["front"]
    u, v = view.u[by_front], view.v[by_front]
    inner = (np.abs((u + 0.5) % 40 - 20) < 14) & (np.abs((v + 0.5) % 40 - 20) < 14)
    expected = colour[np.rint(v[inner]).astype(int), np.rint(u[inner]).astype(int), ::-1]
    assert (np.abs(first.rgb[by_front][inner].astype(int) - expected).max(1) <= 3).mean() > 0.98
    # what the command prints is what it wrote
    out = tmp_path / "cli.npz"
    result = litmap("colourise", tmp_path / "scan_bin.pcd", "--image", f"front={photos['front']}", "--image",
                    f"left={photos['left']}", "--rig", rig_path, "-o", out)
    with np.load(out) as z:
        written_coloured, written_camera = z["coloured"], z["camera"]
    stats = results["scan_bin.pcd"].stats
    assert f"{written_coloured.sum()} of {len(xyz)} points coloured" in result.stdout
    for i, name in enumerate(cams):
        count = int((written_coloured & (written_camera == i)).sum())
        in_view = results["scan_bin.pcd"].in_view[name]
        assert f"  {name}: {count} points coloured of {in_view} in its image ({100 * count / in_view:.1f} %)" \
            in result.stdout
        assert stats.per_camera[name] == count
        # the overlay: the photo, changed only where visible points are drawn
        drawn = cv2.imread(str(tmp_path / f"cli.{name}.png"))
        photo = cv2.imread(str(photos[name]))
        changed = (drawn != photo).any(2)
        assert 0.01 < changed.mean() < 0.6
        view = views[name]
        ys, xs = np.nonzero(changed)
        pu, pv = view.u[view.visible], view.v[view.visible]
        assert xs.min() >= pu.min() - 4 and xs.max() <= pu.max() + 4 and ys.min() >= pv.min() - 4 \
            and ys.max() <= pv.max() + 4
    # where every point went: the blind ones are those no camera's image holds (projected independently)
    blind = np.ones(len(xyz), bool)
    for cam in loaded.cameras:
        blind &= ~_plain_reference(first.scan, cam, cv2.imread(str(photos[cam.name])))[0]
    s = results["scan.npz"].stats
    assert abs(s.blind - blind.sum()) <= 0.001 * len(xyz)  # (colourise projects the snapped points)
    assert s.coloured + s.blind + s.occluded + s.no_frame == s.points
    assert s.occluded <= 0.001 * s.points and s.no_frame == 0  # an empty room hides nothing


def test_a_point_two_cameras_see_takes_the_view_nearer_the_centre():
    """Two cameras 40° apart over one wall: each point goes to the camera that has it nearer its image
    centre, whichever order the rig lists them in (not the one that ran last), and takes that camera's
    colour."""
    from calib.types import CameraFrame
    from fusion.colourise import camera_view, colourise, options_for_scan
    from replay.pointclouds import _scan

    rng = np.random.default_rng(2)
    xyz = _room_scan(rng)
    scan = _scan(xyz, None, None, None)
    k = [[400.0, 0, 320], [0, 400.0, 240], [0, 0, 1]]
    turned = [np.cos(np.radians(40)), np.sin(np.radians(40)), 0.0]
    cams = [{"name": n, "width": 640, "height": 480, "fps": 10, "K": k, "D": [0, 0, 0, 0, 0],
             "T_cam_lidar": _looking(f)} for n, f in (("a", [1, 0, 0]), ("b", turned))]
    frames = {n: CameraFrame(n, 0.0, np.full((480, 640, 3), 100 if n == "a" else 200, np.uint8)) for n in "ab"}
    options = options_for_scan(scan)
    picks, runs = [], []
    for order in (cams, cams[::-1]):
        rig = rig_from_dict({"lidar": {"model": "VLP-16"}, "cameras": order})
        coloured, _ = colourise(scan, rig.cameras, frames, options=options)
        runs.append((rig, coloured))
        picks.append(np.where(coloured.coloured, np.array(coloured.cameras)[np.maximum(coloured.camera, 0)], ""))
    rig, first = runs[0]
    views = {c.name: camera_view(scan, c, options) for c in rig.cameras}
    both = views["a"].visible & views["b"].visible
    centre = {n: np.hypot((v.u - 320) / 320, (v.v - 240) / 240) for n, v in views.items()}
    nearer = np.where(centre["a"] < centre["b"], "a", "b")
    clear = both & (np.abs(centre["a"] - centre["b"]) > 0.02)
    assert clear.sum() > 500
    assert (picks[0][clear] == nearer[clear]).mean() > 0.99
    assert (picks[0] == picks[1])[clear].all()  # (an exact tie, halfway between the two, goes to the first)
    got = np.array([frames[n].image[0, 0, 0] if n else 0 for n in picks[0]])  # each took its camera's colour
    assert (first.rgb[:, 0][picks[0] != ""] == got[picks[0] != ""]).all()
