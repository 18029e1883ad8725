"""Built-in geometry and firing timing of the Velodyne models litmap decodes.

Angles and timings come from the sensors' user manuals (VLP-16 rev E, Puck Hi-Res, VLP-32C, HDL-32E
packet-structure application note); the per-laser tables match the ROS velodyne driver and VeloView.
A `SensorModel` is the whole description one decode needs; a calibration file only replaces its
per-laser tables.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace

import numpy as np

BLOCKS_PER_PACKET = 12
CHANNELS_PER_BLOCK = 32


@dataclass(frozen=True)
class SensorModel:
    """One Velodyne model: per-laser tables (indexed by laser id) and how a packet is filled."""

    name: str
    product_id: int
    num_lasers: int
    vert_angles_deg: np.ndarray
    rot_corrections_deg: np.ndarray
    vert_offsets_m: np.ndarray
    horiz_offsets_m: np.ndarray
    distance_resolution_m: float
    firing_cycle_us: float  # time between consecutive firing sequences
    single_firing_us: float  # time between consecutive firings inside a sequence
    lasers_per_firing: int = 1  # VLP-32C fires two lasers at once
    rpm_default: float = 600.0
    aliases: tuple[str, ...] = field(default=())

    @property
    def sequences_per_block(self) -> int:
        """16-laser sensors put two firing sequences into one 32-channel block."""
        return CHANNELS_PER_BLOCK // self.num_lasers

    @property
    def laser_of_channel(self) -> np.ndarray:
        """Laser id of each of the 32 channels of a block."""
        return np.arange(CHANNELS_PER_BLOCK) % self.num_lasers

    @property
    def rings(self) -> np.ndarray:
        """Ring number of each laser id: 0 is the lowest beam, as in the ROS driver."""
        order = np.argsort(self.vert_angles_deg, kind="stable")
        rings = np.empty(self.num_lasers, dtype=np.uint16)
        rings[order] = np.arange(self.num_lasers, dtype=np.uint16)
        return rings

    def firing_offsets_s(self, dual_return: bool = False) -> np.ndarray:
        """(12, 32) time of each channel's firing after the packet timestamp, in seconds.

        In dual-return mode a pair of blocks holds the two returns of one firing, so both
        blocks share the timing of single-return block i // 2.
        """
        block = np.arange(BLOCKS_PER_PACKET)[:, None]
        channel = np.arange(CHANNELS_PER_BLOCK)[None, :]
        if dual_return:
            block = block // 2
        sequence = block * self.sequences_per_block + channel // self.num_lasers
        in_sequence = (channel % self.num_lasers) // self.lasers_per_firing
        offsets_us = sequence * self.firing_cycle_us + in_sequence * self.single_firing_us
        return (offsets_us * 1e-6).astype(np.float64)

    def with_tables(
        self,
        vert_angles_deg: np.ndarray,
        rot_corrections_deg: np.ndarray,
        vert_offsets_m: np.ndarray | None = None,
        horiz_offsets_m: np.ndarray | None = None,
        distance_resolution_m: float | None = None,
    ) -> SensorModel:
        """The same model with per-laser tables from a calibration file."""
        n = len(vert_angles_deg)
        if n != self.num_lasers:
            raise ValueError(f"calibration has {n} lasers but {self.name} has {self.num_lasers}")
        zeros = np.zeros(n)
        return replace(
            self,
            vert_angles_deg=np.asarray(vert_angles_deg, dtype=np.float64),
            rot_corrections_deg=np.asarray(rot_corrections_deg, dtype=np.float64),
            vert_offsets_m=zeros if vert_offsets_m is None else np.asarray(vert_offsets_m, np.float64),
            horiz_offsets_m=zeros if horiz_offsets_m is None else np.asarray(horiz_offsets_m, np.float64),
            distance_resolution_m=distance_resolution_m or self.distance_resolution_m,
        )


def _focal_offsets(angles_deg: np.ndarray, focal_distance_m: float) -> np.ndarray:
    """Vertical beam-origin offsets of lasers whose beams all cross one focal point in front of the axis.

    A beam at elevation ω through a point `f` out from the rotation axis meets the axis at z = -f·tan ω;
    Velodyne's envelope drawings give f (41.91 mm VLP-16, 42.4 mm VLP-32C) and the VLP-16 manual's
    vertical-correction table matches it to 0.1 mm.
    """
    return -focal_distance_m * np.tan(np.deg2rad(angles_deg))


# VLP-16 manual, table 9-1 (vertical angle per laser id).
_VLP16_ANGLES = np.array([-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15], dtype=np.float64)
# Puck Hi-Res manual: ±10° in 1.33° steps, same interleaving; offsets from its envelope drawing (86-0129).
_HIRES_ANGLES = np.array(
    [-10.0, 0.67, -8.67, 2.0, -7.33, 3.33, -6.0, 4.67, -4.67, 6.0, -3.33, 7.33, -2.0, 8.67, -0.67, 10.0]
)
_HIRES_ANGLES = np.round(_HIRES_ANGLES * 3) / 3  # the manual's figures are thirds of a degree
_HIRES_OFFSETS_MM = np.array(
    [7.4, -0.9, 6.5, -1.8, 5.5, -2.7, 4.6, -3.7, 3.7, -4.6, 2.7, -5.5, 1.8, -6.5, 0.9, -7.4]
)
# VLP-32C manual: vertical angles and azimuth offsets per laser id.
_VLP32C_ANGLES = np.array(
    [-25, -1, -1.667, -15.639, -11.31, 0, -0.667, -8.843, -7.254, 0.333, -0.333, -6.148, -5.333, 1.333,
     0.667, -4, -4.667, 1.667, 1, -3.667, -3.333, 3.333, 2.333, -2.667, -3, 7, 4.667, -2.333, -2, 15,
     10.333, -1.333]
)
_VLP32C_AZIMUTH_OFFSETS = np.array(
    [1.4, -4.2, 1.4, -1.4, 1.4, -1.4, 4.2, -1.4, 1.4, -4.2, 1.4, -1.4, 4.2, -1.4, 4.2, -1.4, 1.4, -4.2,
     1.4, -4.2, 4.2, -1.4, 1.4, -1.4, 1.4, -1.4, 1.4, -4.2, 4.2, -1.4, 1.4, -1.4]
)
# HDL-32E envelope drawing (86-0106): vertical offsets of the beam origins, mm.
_HDL32E_OFFSETS_MM = np.array(
    [17.17, 4.76, 16.27, 4.07, 15.4, 3.38, 14.54, 2.7, 13.71, 2.02, 12.89, 1.35, 12.09, 0.67, 11.31, 0,
     10.54, -0.67, 9.78, -1.35, 9.04, -2.02, 8.3, -2.7, 7.58, -3.38, 6.86, -4.07, 6.15, -4.76, 5.45, -5.45]
)
# HDL-32E manual: -30.67° to +10.67° in 1.33° steps, interleaved.
_HDL32E_ANGLES = np.array(
    [-30.67, -9.33, -29.33, -8.0, -28.0, -6.67, -26.67, -5.33, -25.33, -4.0, -24.0, -2.67, -22.67, -1.33,
     -21.33, 0.0, -20.0, 1.33, -18.67, 2.67, -17.33, 4.0, -16.0, 5.33, -14.67, 6.67, -13.33, 8.0, -12.0,
     9.33, -10.67, 10.67]
)

_Z16 = np.zeros(16)
_Z32 = np.zeros(32)

VLP16 = SensorModel(
    name="VLP-16", product_id=0x22, num_lasers=16, vert_angles_deg=_VLP16_ANGLES,
    rot_corrections_deg=_Z16, vert_offsets_m=_focal_offsets(_VLP16_ANGLES, 41.91e-3), horiz_offsets_m=_Z16,
    distance_resolution_m=0.002, firing_cycle_us=55.296, single_firing_us=2.304,
    aliases=("vlp16", "puck", "puck-lite", "vlp-16"),
)
PUCK_HIRES = SensorModel(
    name="Puck Hi-Res", product_id=0x24, num_lasers=16, vert_angles_deg=_HIRES_ANGLES,
    rot_corrections_deg=_Z16, vert_offsets_m=_HIRES_OFFSETS_MM / 1000, horiz_offsets_m=_Z16,
    distance_resolution_m=0.002, firing_cycle_us=55.296, single_firing_us=2.304,
    aliases=("puck-hires", "puckhires", "vlp16-hires", "vlp-16-hires", "vlp16hires", "hires", "puck hi-res"),
)
VLP32C = SensorModel(
    name="VLP-32C", product_id=0x28, num_lasers=32, vert_angles_deg=_VLP32C_ANGLES,
    # stored the ROS way: the correction is subtracted from the azimuth
    rot_corrections_deg=-_VLP32C_AZIMUTH_OFFSETS, vert_offsets_m=_focal_offsets(_VLP32C_ANGLES, 42.4e-3),
    horiz_offsets_m=_Z32,
    distance_resolution_m=0.004, firing_cycle_us=55.296, single_firing_us=2.304, lasers_per_firing=2,
    aliases=("vlp32c", "vlp-32c", "ultra-puck", "ultrapuck"),
)
HDL32E = SensorModel(
    name="HDL-32E", product_id=0x21, num_lasers=32, vert_angles_deg=_HDL32E_ANGLES,
    rot_corrections_deg=_Z32, vert_offsets_m=_HDL32E_OFFSETS_MM / 1000, horiz_offsets_m=_Z32,
    distance_resolution_m=0.002, firing_cycle_us=46.08, single_firing_us=1.152,
    aliases=("hdl32e", "hdl-32e", "hdl32"),
)

MODELS: dict[str, SensorModel] = {m.name: m for m in (VLP16, PUCK_HIRES, VLP32C, HDL32E)}
MODEL_BY_PRODUCT_ID: dict[int, SensorModel] = {m.product_id: m for m in MODELS.values()}


def packet_interval_us(model: SensorModel) -> float:
    """Time between two data packets in single-return mode: 12 blocks of firing sequences."""
    return 12 * model.sequences_per_block * model.firing_cycle_us


def models_fitting_interval(interval_us: float, dual: bool = False, tolerance: float = 0.02) -> list[SensorModel]:
    """Models whose packet interval matches a measured one: tells a 16-laser stream from a 32-laser one
    even when the product byte is wrong (early VLP-16 firmware says HDL-32E)."""
    fits = []
    for model in MODELS.values():
        nominal = packet_interval_us(model) / (2 if dual else 1)  # dual: each firing fills two blocks
        if abs(interval_us - nominal) <= tolerance * nominal:
            fits.append(model)
    return fits


class UnknownModelError(ValueError):
    """A model name or product byte litmap has no table for."""


def _key(name: str) -> str:
    return re.sub(r"[^a-z0-9]", "", name.lower())


def get_model(name: str | SensorModel) -> SensorModel:
    """Look a model up by name or alias, case and punctuation insensitive ("vlp16", "VLP-16")."""
    if isinstance(name, SensorModel):
        return name
    wanted = _key(name)
    for model in MODELS.values():
        if wanted == _key(model.name) or wanted in {_key(a) for a in model.aliases}:
            return model
    known = ", ".join(MODELS)
    raise UnknownModelError(f"unknown LiDAR model {name!r}; known models: {known}")


def model_from_product_id(product_id: int) -> SensorModel:
    """The model a packet's product byte names (which early firmware sometimes gets wrong)."""
    try:
        return MODEL_BY_PRODUCT_ID[int(product_id)]
    except KeyError:
        raise UnknownModelError(
            f"packet product byte 0x{int(product_id):02X} names no supported model; set the model explicitly"
        ) from None
