"""ROS 1 / ROS 2 bag import: bags written here with rosbags' writers from real Velodyne packets."""

from __future__ import annotations

from pathlib import Path

import cv2
import dpkt
import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from recorder.imports import import_recording
from recorder.imports.rosbag import BagError, _register_velodyne, camera_name, import_bag
from recorder.recording import RecordingReader

VLP16 = "velodyne/vlp-16-test-90deg-1-50-frames.pcap"
T0 = 1_415_069_209_000_000_000


def _real_packets(shared_data: Path) -> tuple[np.ndarray, np.ndarray]:
    pk, st = [], []
    with open(shared_data / VLP16, "rb") as f:
        for ts, buf in dpkt.pcap.Reader(f):
            udp = dpkt.ethernet.Ethernet(buf).data.data
            if udp.dport == 2368 and len(udp.data) == 1206:
                pk.append(np.frombuffer(bytes(udp.data), np.uint8))
                st.append(round(ts * 1e6) * 1000)
    return np.array(pk), np.array(st, np.int64)


def _image(h: int, w: int, seed: int) -> np.ndarray:
    """A smooth RGB test image (gradients and soft blobs) that JPEG at quality 95 keeps above 35 dB."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    r = 128 + 100 * np.sin(x / 37.0 + seed)
    g = 128 + 100 * np.cos(y / 23.0 - seed)
    b = 255 * np.exp(-((x - w / 3) ** 2 + (y - h / 2) ** 2) / (2 * (w / 6) ** 2))
    return np.clip(np.stack([r, g, b], -1), 0, 255).astype(np.uint8)


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float(10 * np.log10(255.0**2 / mse))


def _time(store: Typestore, ns: int) -> object:
    return store.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def _header(store: Typestore, ns: int, frame: str, ros1: bool) -> object:
    h = store.types["std_msgs/msg/Header"]
    return (
        h(seq=0, stamp=_time(store, ns), frame_id=frame)
        if ros1
        else h(stamp=_time(store, ns), frame_id=frame)
    )


def _write_bag(
    path: Path, ros1: bool, packets: np.ndarray, stamps: np.ndarray, storage: StoragePlugin | None = None
) -> dict:
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    _register_velodyne(store, ros1)
    ser = store.serialize_ros1 if ros1 else store.serialize_cdr
    t = store.types
    writer = Writer1(path) if ros1 else Writer2(path, version=9, storage_plugin=storage)
    expect: dict = {"scans": [], "rgb": [], "mono16": [], "jpeg": []}
    with writer:

        def conn(topic: str, typ: str) -> object:
            return writer.add_connection(topic, typ, typestore=store)

        c_scan = conn("/velodyne_packets", "velodyne_msgs/msg/VelodyneScan")
        c_rgb = conn("/front/image_raw", "sensor_msgs/msg/Image")
        c_m16 = conn("/thermal/image_raw", "sensor_msgs/msg/Image")
        c_jpg = conn("/cam1/image_raw/compressed", "sensor_msgs/msg/CompressedImage")
        c_info = conn("/front/camera_info", "sensor_msgs/msg/CameraInfo")
        c_other = conn("/chatter", "std_msgs/msg/String")
        for i, s in enumerate(range(0, len(stamps), 76)):
            p, st = packets[s : s + 76], stamps[s : s + 76]
            msg = t["velodyne_msgs/msg/VelodyneScan"](
                header=_header(store, int(st[-1]), "velodyne", ros1),
                packets=[
                    t["velodyne_msgs/msg/VelodynePacket"](stamp=_time(store, int(x)), data=row)
                    for row, x in zip(p, st, strict=True)
                ],
            )
            writer.write(c_scan, int(st[-1]) + 1000, ser(msg, "velodyne_msgs/msg/VelodyneScan"))
            expect["scans"].append((p, st))
            if i % 10 == 0:
                ts = int(st[0])
                rgb = _image(120, 160, i)
                padded = np.zeros((120, 160 * 3 + 8), np.uint8)  # a row stride with padding
                padded[:, : 160 * 3] = rgb.reshape(120, -1)
                writer.write(
                    c_rgb,
                    ts,
                    ser(
                        t["sensor_msgs/msg/Image"](
                            header=_header(store, ts, "front", ros1),
                            height=120,
                            width=160,
                            encoding="rgb8",
                            is_bigendian=0,
                            step=160 * 3 + 8,
                            data=padded.ravel(),
                        ),
                        "sensor_msgs/msg/Image",
                    ),
                )
                expect["rgb"].append((ts, rgb))
                m16 = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.uint16) * 257
                writer.write(
                    c_m16,
                    ts,
                    ser(
                        t["sensor_msgs/msg/Image"](
                            header=_header(store, ts, "thermal", ros1),
                            height=120,
                            width=160,
                            encoding="mono16",
                            is_bigendian=0,
                            step=320,
                            data=m16.view(np.uint8).ravel(),
                        ),
                        "sensor_msgs/msg/Image",
                    ),
                )
                expect["mono16"].append((ts, m16))
                jpg = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes()
                writer.write(
                    c_jpg,
                    ts + 5,
                    ser(
                        t["sensor_msgs/msg/CompressedImage"](
                            header=_header(store, ts, "cam1", ros1),
                            format="jpeg",
                            data=np.frombuffer(jpg, np.uint8),
                        ),
                        "sensor_msgs/msg/CompressedImage",
                    ),
                )
                expect["jpeg"].append((ts, jpg))
                writer.write(c_other, ts, ser(t["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String"))
        k = np.array([200.0, 0, 80, 0, 201, 60, 0, 0, 1])
        info = {
            "header": _header(store, T0, "front", ros1),
            "height": 120,
            "width": 160,
            "distortion_model": "plumb_bob",
            "binning_x": 0,
            "binning_y": 0,
            "roi": t["sensor_msgs/msg/RegionOfInterest"](
                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
            ),
        }
        mats = {
            "D": np.array([-0.2, 0.05, 0.0, 0.0, 0.0]),
            "K": k,
            "R": np.eye(3).ravel(),
            "P": np.array([200.0, 0, 80, 0, 0, 201, 60, 0, 0, 0, 1, 0]),
        }
        info.update({(n if ros1 else n.lower()): v for n, v in mats.items()})
        writer.write(c_info, T0, ser(t["sensor_msgs/msg/CameraInfo"](**info), "sensor_msgs/msg/CameraInfo"))
    return expect


def _check(out: Path, expect: dict) -> None:
    with RecordingReader(out) as r:
        scans = list(r.velodyne_messages())
        assert len(scans) == len(expect["scans"])
        for (p, st), (gp, gs, lt) in zip(expect["scans"], scans, strict=True):
            assert np.array_equal(gp, p) and np.array_equal(gs, st) and lt == int(st[-1]) + 1000
        assert r.cameras() == ["cam1", "front", "thermal"]
        front = list(r.images("front"))
        assert [i.stamp_ns for i in front] == [ts for ts, _ in expect["rgb"]]
        for img, (_, rgb) in zip(front, expect["rgb"], strict=True):
            dec = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)
            assert img.format == "jpeg" and dec.shape == (120, 160, 3)
            assert _psnr(dec, rgb[:, :, ::-1]) > 35
        thermal = list(r.images("thermal"))
        assert len(thermal) == len(expect["mono16"])
        for img, (_, m16) in zip(thermal, expect["mono16"], strict=True):
            dec = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_UNCHANGED)
            assert dec.shape == (120, 160) and _psnr(dec, (m16 >> 8).astype(np.uint8)) > 35
        cam1 = list(r.images("cam1"))
        assert [i.data for i in cam1] == [j for _, j in expect["jpeg"]]
        assert [(i.stamp_ns, i.log_time_ns) for i in cam1] == [(ts, ts + 5) for ts, _ in expect["jpeg"]]
        (info,) = list(r.camera_infos())
        assert (info.camera, info.width, info.height, info.stamp_ns) == ("front", 160, 120, T0)
        assert info.K[0, 0] == 200.0 and info.K[1, 2] == 60 and np.allclose(info.D, [-0.2, 0.05, 0, 0, 0])


@pytest.mark.parametrize("kind", ["ros1", "ros2-sqlite3", "ros2-mcap"])
def test_import_bag(shared_data: Path, tmp_path: Path, kind: str) -> None:
    packets, stamps = _real_packets(shared_data)
    assert len(stamps) == 1902
    ros1 = kind == "ros1"
    bag = tmp_path / ("in.bag" if ros1 else "in_bag")
    storage = {"ros2-sqlite3": StoragePlugin.SQLITE3, "ros2-mcap": StoragePlugin.MCAP}.get(kind)
    expect = _write_bag(bag, ros1, packets, stamps, storage)
    out = tmp_path / "out.mcap"
    report = import_recording(bag, out, model="VLP-16")
    n_img = len(expect["rgb"])
    assert (report.data_packets, report.scans) == (1902, len(expect["scans"]))
    assert (report.images, report.camera_infos) == (3 * n_img, 1)
    assert report.ignored == {"topic /chatter (std_msgs/msg/String)": n_img}
    assert not report.truncated and report.problems == []
    _check(out, expect)
    with RecordingReader(out) as r:
        assert r.metadata()["litmap"]["lidar_model"] == "VLP-16"
        assert r.metadata()["litmap"]["source"] == bag.name


def test_camera_names() -> None:
    assert camera_name("/front/image_raw") == "front"
    assert camera_name("/cam1/image_raw/compressed") == "cam1"
    assert camera_name("/front/camera_info") == "front"
    assert camera_name("/rig/left cam/image_color") == "rig_left_cam"
    assert camera_name("/image_raw") == "camera"


def test_not_a_bag(tmp_path: Path) -> None:
    bad = tmp_path / "broken.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 10)
    with pytest.raises(BagError) as ei:
        import_bag(bad, tmp_path / "x.mcap")
    assert str(bad) in str(ei.value) and "\n" not in str(ei.value)
