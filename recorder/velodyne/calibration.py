"""Per-laser calibration files: VeloView XML and the ROS velodyne driver's YAML.

Both only replace a model's per-laser tables; firing timing and packet layout stay the model's.
"""

from __future__ import annotations

import math
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import yaml

from calib.lidar_models import SensorModel


class CalibrationError(ValueError):
    """A calibration file that cannot be read or does not fit the model; the message names the file."""


def load_calibration(path: str | Path, model: SensorModel) -> SensorModel:
    """`model` with the tables of a VeloView `.xml` or ROS `.yaml`/`.yml` calibration file."""
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: {'is a folder, not a' if path.is_dir() else 'no such'} calibration file")
    suffix = path.suffix.lower()
    try:
        if suffix == ".xml":
            tables = _read_veloview_xml(path, model.num_lasers)
        elif suffix in (".yaml", ".yml"):
            tables = _read_ros_yaml(path, model.num_lasers)
        else:
            raise CalibrationError(f"{path}: unknown calibration format (expected .xml or .yaml)")
        return model.with_tables(**tables)
    except CalibrationError:
        raise
    except (ET.ParseError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise CalibrationError(f"{path}: not a usable {model.name} calibration ({exc})") from None


def _warn_ignored(path: Path, dist: np.ndarray) -> None:
    if np.any(np.abs(dist) > 1e-9):
        warnings.warn(
            f"{path}: per-laser distance corrections are not applied (litmap's 16/32-laser models have none)",
            stacklevel=3,
        )


def _check_laser_count(path: Path, rows: dict, num_lasers: int, lasers: int | None = None) -> None:
    """The file's lasers are the model's: ids 0..num_lasers−1, and no more of them in use where the file says
    how many it uses (`lasers`: VeloView's `enabled_`; its files list 64 entries whatever the sensor, and a
    ROS file one per laser): a 32-laser table given for a 16-laser sensor would be read half and silently."""
    missing = [i for i in range(num_lasers) if i not in rows]
    if missing:
        raise CalibrationError(f"{path}: no entry for laser id(s) {missing[:5]}")
    if lasers is not None and lasers > num_lasers:
        raise CalibrationError(f"{path}: holds {lasers} lasers' corrections, the sensor has {num_lasers}: "
                               "a calibration of another model (check --model)")


def _read_veloview_xml(path: Path, num_lasers: int) -> dict:
    root = ET.parse(path).getroot()
    db = root.find("DB")
    if db is None:
        raise CalibrationError(f"{path}: no <DB> element, not a VeloView calibration")
    lsb = db.findtext("distLSB_")
    rows = {}
    for px in db.iter("px"):
        laser_id = int(px.findtext("id_"))
        rows[laser_id] = {k: float(px.findtext(k) or 0.0) for k in (
            "rotCorrection_", "vertCorrection_", "distCorrection_", "vertOffsetCorrection_",
            "horizOffsetCorrection_")}
    enabled = db.find("enabled_")  # VeloView lists 64 entries and marks the lasers in use, in id order
    flags = [] if enabled is None else [(item.text or "").strip() == "1" for item in enabled.iter("item")]
    in_use = sum(1 for i, on in enumerate(flags) if on and i in rows)
    _check_laser_count(path, rows, num_lasers, in_use or None)
    table = [rows[i] for i in range(num_lasers)]
    cm = 0.01  # VeloView keeps offsets and distance corrections in centimetres
    _warn_ignored(path, np.array([r["distCorrection_"] for r in table]))
    return dict(
        vert_angles_deg=np.array([r["vertCorrection_"] for r in table]),
        rot_corrections_deg=np.array([r["rotCorrection_"] for r in table]),
        vert_offsets_m=np.array([r["vertOffsetCorrection_"] for r in table]) * cm,
        horiz_offsets_m=np.array([r["horizOffsetCorrection_"] for r in table]) * cm,
        distance_resolution_m=float(lsb) * cm if lsb else None,
    )


def _read_ros_yaml(path: Path, num_lasers: int) -> dict:
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict) or "lasers" not in data:
        raise CalibrationError(f"{path}: no 'lasers' list, not a ROS velodyne calibration")
    rows = {int(r["laser_id"]): r for r in data["lasers"]}
    _check_laser_count(path, rows, num_lasers, len(rows))  # a ROS file lists the lasers it has
    table = [rows[i] for i in range(num_lasers)]
    _warn_ignored(path, np.array([float(r.get("dist_correction", 0.0)) for r in table]))
    return dict(
        vert_angles_deg=np.array([math.degrees(float(r["vert_correction"])) for r in table]),
        rot_corrections_deg=np.array([math.degrees(float(r.get("rot_correction", 0.0))) for r in table]),
        vert_offsets_m=np.array([float(r.get("vert_offset_correction", 0.0)) for r in table]),
        horiz_offsets_m=np.array([float(r.get("horiz_offset_correction", 0.0)) for r in table]),
        distance_resolution_m=float(data["distance_resolution"]) if "distance_resolution" in data else None,
    )
