"""The simulated rig: a corridor intersection seen by a Puck Hi-Res and four cameras.

A real source, not a mock: byte-exact Velodyne packets and JPEG frames in the MCAP layout, with ground
truth (true rig, trajectory, true surface colour) beside every recording. Two profiles (`profile.py`):
`ideal` (the default) and `field` (lamps, webcams, LiDAR weaknesses, a rough tunnel, a hand-measured rig).
"""

from .camera import CameraSim
from .captures import simulate_boards, simulate_chart
from .lidar import LidarSim
from .profile import FIELD, IDEAL, PROFILES, Profile, get_profile, with_changes
from .record import SimResult, load_truth, sidecar_paths, simulate
from .rig import CameraTruth, ColourResponse, LidarTruth, SensorSpec, SimRig, default_rig, nominal_rig
from .scene import Scene, build_scene
from .trajectory import SCENARIOS, Trajectory, make_trajectory

__all__ = [
    "CameraSim", "CameraTruth", "ColourResponse", "FIELD", "IDEAL", "LidarSim", "LidarTruth", "PROFILES", "Profile",
    "SCENARIOS", "Scene", "SensorSpec", "SimResult", "SimRig", "Trajectory", "build_scene", "default_rig",
    "get_profile", "load_truth", "make_trajectory", "nominal_rig", "sidecar_paths", "simulate", "simulate_boards",
    "simulate_chart", "with_changes",
]
