"""ROS `camera_info` YAML (camera_calibration_parsers' format), written and read for a rig camera's intrinsics.

What `ros2 run camera_calibration cameracalibrator` writes and `camera_info_manager` loads: image size,
camera name, K, distortion model and coefficients, identity rectification and P = [K | 0]. The lens model
maps to ROS's names: pinhole with 4 or 5 coefficients is `plumb_bob`, with 8 `rational_polynomial`, fisheye
`equidistant`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

_MODELS = {"plumb_bob": "pinhole", "rational_polynomial": "pinhole", "equidistant": "fisheye"}


def _matrix(rows: int, cols: int, data) -> dict:
    return {"rows": rows, "cols": cols, "data": [float(v) for v in np.ravel(data)]}


def camera_info_dict(name: str, width: int, height: int, k: np.ndarray, d: np.ndarray, model: str = "pinhole"
                     ) -> dict:
    d = np.ravel(d)
    if model == "fisheye":
        ros_model = "equidistant"
    else:
        ros_model = "rational_polynomial" if len(d) == 8 else "plumb_bob"
        if len(d) == 4:
            d = np.append(d, 0.0)
    p = np.hstack([np.asarray(k, np.float64), np.zeros((3, 1))])
    return {"image_width": int(width), "image_height": int(height), "camera_name": name,
            "camera_matrix": _matrix(3, 3, k), "distortion_model": ros_model,
            "distortion_coefficients": _matrix(1, len(d), d), "rectification_matrix": _matrix(3, 3, np.eye(3)),
            "projection_matrix": _matrix(3, 4, p)}


def write_camera_info(path: str | Path, name: str, width: int, height: int, k: np.ndarray, d: np.ndarray,
                      model: str = "pinhole") -> Path:
    path = Path(path)
    path.write_text(yaml.safe_dump(camera_info_dict(name, width, height, k, d, model), sort_keys=False,
                                   default_flow_style=None))
    return path


def read_camera_info(path: str | Path) -> tuple[str, int, int, np.ndarray, np.ndarray, str]:
    """(name, width, height, K, D, lens model) of a camera_info YAML; a bad file names the field."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
        k = np.asarray(doc["camera_matrix"]["data"], np.float64).reshape(3, 3)
        d = np.asarray(doc["distortion_coefficients"]["data"], np.float64)
        ros_model = str(doc.get("distortion_model", "plumb_bob"))
        if ros_model not in _MODELS:
            raise ValueError(f"distortion_model {ros_model!r} is not one of {', '.join(_MODELS)}")
        return (str(doc.get("camera_name", "")), int(doc["image_width"]), int(doc["image_height"]), k, d,
                _MODELS[ros_model])
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: not a ROS camera_info YAML ({type(err).__name__}: {err})") from None
