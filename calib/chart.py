"""The 24-patch colour chart (ColorChecker Classic): patch layout and reference colours.

Reference values come from colour-science's tabulation of X-Rite's published CIE xyY (D50), converted to
sRGB (D65, Bradford adaptation): what an ideal sRGB camera records of each patch. The simulator paints its
chart with them and colour calibration fits against them, so both use one palette. `srgb8` is the commonly
published 8-bit sRGB list instead (not in colour-science; shipped as package data, `data/`, with its source).
"""

from __future__ import annotations

import csv
import io
import warnings
from dataclasses import dataclass
from functools import cache
from importlib import resources

import numpy as np

CHART_ROWS, CHART_COLS = 4, 6
REFERENCES = {
    "xrite2014": "ColorChecker24 - After November 2014",
    "xrite2005": "ColorChecker24 - Before November 2014",
    "srgb8": "the commonly published 8-bit sRGB values (package data: data/colorchecker24_srgb8.csv)",
}
SRGB8_FILE = "colorchecker24_srgb8.csv"


@dataclass(frozen=True)
class ChartPatch:
    index: int  # 1..24, row-major from dark skin (top left) to black (bottom right)
    row: int  # 1..4
    col: int  # 1..6
    name: str
    srgb: tuple[float, float, float]  # encoded sRGB 0..1


def _colour():
    with warnings.catch_warnings():  # colour-science warns about optional plotting packages on import
        warnings.simplefilter("ignore")
        import colour
    return colour


@cache
def chart_patches(reference: str = "xrite2014") -> tuple[ChartPatch, ...]:
    """The 24 patches with their reference sRGB colour (clipped to 0..1: cyan lies just outside sRGB)."""
    if reference not in REFERENCES:
        raise ValueError(f"unknown chart reference {reference!r}; known: {', '.join(REFERENCES)}")
    if reference == "srgb8":
        return _srgb8_patches()
    colour = _colour()
    chart = colour.CCS_COLOURCHECKERS[REFERENCES[reference]]
    names = list(chart.data)
    xyy = np.array([chart.data[n] for n in names], np.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rgb = colour.XYZ_to_sRGB(colour.xyY_to_XYZ(xyy), illuminant=chart.illuminant,
                                 chromatic_adaptation_transform="Bradford")
    rgb = np.clip(rgb, 0.0, 1.0)
    return tuple(ChartPatch(i + 1, i // CHART_COLS + 1, i % CHART_COLS + 1, name, tuple(float(v) for v in rgb[i]))
                 for i, name in enumerate(names))


def reference_srgb(reference: str = "xrite2014") -> np.ndarray:
    """(24, 3) reference sRGB 0..1, in patch order."""
    return np.array([p.srgb for p in chart_patches(reference)], np.float64)


def _srgb8_patches() -> tuple[ChartPatch, ...]:
    text = resources.files(__package__).joinpath("data", SRGB8_FILE).read_text()
    rows = list(csv.DictReader(io.StringIO("".join(line for line in text.splitlines(True)
                                                  if not line.startswith("#")))))
    return tuple(ChartPatch(int(r["index"]), (int(r["index"]) - 1) // CHART_COLS + 1,
                            (int(r["index"]) - 1) % CHART_COLS + 1, r["name"],
                            (int(r["R"]) / 255.0, int(r["G"]) / 255.0, int(r["B"]) / 255.0)) for r in rows)


def srgb_to_lab(srgb: np.ndarray) -> np.ndarray:
    """CIELAB (D65) of sRGB colours (…, 3) in 0..1."""
    colour = _colour()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.asarray(colour.XYZ_to_Lab(colour.sRGB_to_XYZ(np.clip(srgb, 0.0, 1.0))))


def ciede2000(srgb_a: np.ndarray, srgb_b: np.ndarray) -> np.ndarray:
    """CIEDE2000 colour difference between sRGB colours (…, 3) in 0..1 (colour-science's implementation)."""
    colour = _colour()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.asarray(colour.delta_E(srgb_to_lab(srgb_a), srgb_to_lab(srgb_b), method="CIE 2000"))
