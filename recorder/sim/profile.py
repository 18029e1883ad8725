"""Simulation profiles: `ideal` (uniform light, perfect sensors) and `field` (what a mine does to a rig).

A profile says *what* to simulate and the spread of each effect; the seed then draws the realised values
(each camera's latency, each laser's range offset, the lamps' colours …), which the truth records
(`SimRig`, `CameraTruth.field`, `LidarTruth.field`, `Scene.lighting`). `ideal` switches every effect off
and is byte-for-byte the simulator as it was before profiles existed; `field` is the default for figures we
report. Tests change one knob with `dataclasses.replace`, e.g. flat walls for a range-offset check.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

TUNNELS = ("box", "irregular", "arch")


@dataclass(frozen=True)
class SceneSpec:
    """Geometry: the tunnel's cross-section, wall relief, clutter, wet floor, a walking person."""

    tunnel: str = "box"  # box: flat walls and ceiling; irregular: undulating walls; arch: barrel vaults
    relief_m: float = 0.0  # amplitude of the walls' and vault's roughness (0: flat quads, the ideal mesh)
    floor_relief_m: float = 0.0
    mesh_step_m: float = 0.1  # grid step of relief meshes (also the resolution of baked lighting)
    clutter: bool = False  # pipes, cables and a rock pile against the walls
    wet_floor: float = 0.0  # share of the floor under puddles (dark, weak LiDAR returns)
    person: bool = False  # someone walking through the `walk` scenario

    @property
    def gridded(self) -> bool:
        return self.tunnel != "box" or self.relief_m > 0 or self.floor_relief_m > 0 or self.clutter


@dataclass(frozen=True)
class LightSpec:
    """Lamps instead of uniform light. `--lux` is the fixtures' mean illuminance on the floor around the
    crossing (lighting.REFERENCE_RADIUS_M), so every level lights the scene the same way."""

    lamps: bool = False
    fixtures: int = 6  # ceiling fixtures, each with its own colour temperature
    headlamp: bool = True  # the trolley's lamp, moving with the rig
    headlamp_gain: float = 12.0  # on-axis illuminance at 1 m, in units of the reference illuminance
    mains_hz: float = 0.0  # 50 or 60: fixtures flicker at twice that; 0: steady
    flicker_depth: float = 0.35  # peak-to-mean modulation of the fixtures' output
    ambient: float = 0.06  # bounce light, a fraction of the reference illuminance everywhere
    shadow_samples: int = 6  # points along each tube fixture (soft shadows)


@dataclass(frozen=True)
class CameraSpec:
    """UVC webcams: exposure and frame-rate control, rolling shutter, ISP, fixed-pattern noise, timing."""

    uvc: bool = False
    latency_s: tuple[float, float] = (0.02, 0.07)  # per-camera stamp bias, drawn in this range
    jitter_s: tuple[float, float] = (0.002, 0.005)  # per-camera stamp jitter (σ), drawn in this range
    drop_rate: float = 0.01  # frames captured but never delivered
    dup_rate: float = 0.005  # frames delivered as a copy of the one before
    readout_s: tuple[float, float] = (0.022, 0.030)  # rolling-shutter readout, top row to bottom row
    mixing: tuple[float, float] = (0.04, 0.14)  # colour crosstalk: off-diagonal share of each channel
    awb_tau_s: float = 2.5  # auto white balance settles with this time constant
    awb_drift: float = 0.015  # and wanders by this much (log gain σ)
    denoise: float = 1.0  # ISP noise reduction strength (scaled by gain)
    sharpen: float = 0.6  # ISP unsharp-mask amount
    prnu: float = 0.01  # pixel gain non-uniformity (σ, relative)
    dsnu_e: float = 2.0  # pixel dark-offset non-uniformity (σ, electrons)
    column_dn: float = 0.6  # column offsets (σ, ADC codes): vertical banding
    row_noise_e: float = 1.5  # per-frame row offsets (σ, electrons): horizontal banding
    hot_pixels: int = 40  # pixels with a high dark current
    bitrate_mbps: tuple[float, float] = (20.0, 40.0)  # MJPEG bitrate budget per camera


@dataclass(frozen=True)
class LidarSpec:
    """The sensor's own weaknesses: weak returns drop out, per-laser biases, mixed pixels, dust, clock."""

    field: bool = False
    range_offset_m: float = 0.02  # per-laser range offset σ (a calibration table's entries)
    intensity_gain: float = 0.12  # per-laser intensity gain σ (relative)
    white_range_m: float = 100.0  # a 100 % reflective target facing the sensor is detected out to here
    detect_sigma: float = 0.35  # softness of the detection threshold (log power)
    mixed_prob: float = 0.6  # share of edge firings that return a range between the two surfaces
    mixed_edge_m: float = 0.15  # depth step within the beam that makes an edge
    dust_rate: float = 3e-4  # firings answered by a dust particle near the sensor
    clock_offset_s: float = 0.35  # sensor clock ahead of the host's (no PPS)
    clock_drift_ppm: float = 20.0
    receive_jitter_s: float = 60e-6


@dataclass(frozen=True)
class RigSpec:
    """How far the nominal rig (what the user starts from) is from the truth."""

    hand_measured: bool = False  # several degrees and centimetres instead of a design drawing's tolerance
    rotation_deg: tuple[float, float] = (2.0, 5.0)
    translation_m: tuple[float, float] = (0.02, 0.05)


@dataclass(frozen=True)
class Profile:
    name: str
    scene: SceneSpec = field(default_factory=SceneSpec)
    light: LightSpec = field(default_factory=LightSpec)
    camera: CameraSpec = field(default_factory=CameraSpec)
    lidar: LidarSpec = field(default_factory=LidarSpec)
    rig: RigSpec = field(default_factory=RigSpec)

    @property
    def ideal(self) -> bool:
        return self == IDEAL

    def summary(self) -> dict:
        """Everything the profile sets, for the truth file."""
        from dataclasses import asdict

        return asdict(self)


IDEAL = Profile("ideal")
FIELD = Profile(
    "field",
    scene=SceneSpec(tunnel="arch", relief_m=0.03, floor_relief_m=0.004, clutter=True, wet_floor=0.12,
                    person=True),
    light=LightSpec(lamps=True, mains_hz=50.0),
    camera=CameraSpec(uvc=True),
    lidar=LidarSpec(field=True),
    rig=RigSpec(hand_measured=True),
)
PROFILES = {"ideal": IDEAL, "field": FIELD}


def get_profile(profile: str | Profile) -> Profile:
    """A profile by name (`ideal`, `field`) or as given."""
    if isinstance(profile, Profile):
        return profile
    try:
        return PROFILES[profile]
    except KeyError:
        raise ValueError(f"unknown profile {profile!r}; choose one of {', '.join(PROFILES)}") from None


def with_changes(profile: Profile, **parts: dict) -> Profile:
    """`profile` with fields of its parts replaced: with_changes(FIELD, scene={"relief_m": 0})."""
    return replace(profile, **{k: replace(getattr(profile, k), **v) for k, v in parts.items()})


def profile_of(truth: dict) -> Profile:
    """The profile a recording was made with (its truth records every knob; ideal truths record none)."""
    if "profile" not in truth:
        return IDEAL
    return with_changes(get_profile(truth["profile"]["name"]),
                        **{k: v for k, v in truth["profile"].items() if k != "name"})
