"""The simulated rig: a corridor intersection seen by a Puck Hi-Res and four cameras.

A real source, not a mock: byte-exact Velodyne packets and JPEG frames in the MCAP layout, with ground
truth (true rig, trajectory, true surface colour) beside every recording.
"""

from .camera import CameraSim, brightness
from .captures import simulate_boards, simulate_chart
from .lidar import LidarSim
from .record import SimResult, load_truth, sidecar_paths, simulate
from .rig import (
                  CameraSpec,
                  ColourResponse,
                  Rig,
                  SensorSpec,
                  default_rig,
                  from_config,
                  nominal_rig,
                  read_rig,
                  rig_dict,
                  to_config,
                  write_rig,
)
from .scene import Scene, build_scene
from .trajectory import SCENARIOS, Trajectory, make_trajectory

__all__ = [
    "CameraSim", "CameraSpec", "ColourResponse", "LidarSim", "Rig", "SCENARIOS", "Scene", "SensorSpec", "SimResult",
    "Trajectory", "brightness", "build_scene", "default_rig", "from_config", "load_truth", "make_trajectory",
    "nominal_rig", "read_rig", "rig_dict", "sidecar_paths", "simulate", "simulate_boards", "simulate_chart",
    "to_config", "write_rig",
]
