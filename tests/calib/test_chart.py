"""The colour chart's reference palette agrees with the published values in the shared data."""

from __future__ import annotations

import csv
import warnings

import numpy as np

from calib.chart import chart_patches, reference_srgb


def test_reference_matches_the_published_lab_values(shared_data) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import colour
    rows = list(csv.DictReader(open(shared_data / "colorchecker" / "colorchecker24_reference.csv", newline="")))
    assert [p.name for p in chart_patches()] == [r["name"] for r in rows]
    lab_published = np.array([[float(r["L_D50_xrite_after_nov2014"]), float(r["a_after"]), float(r["b_after"])]
                              for r in rows])
    d50 = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D50"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        xyz = colour.sRGB_to_XYZ(reference_srgb(), illuminant=d50, chromatic_adaptation_transform="Bradford")
    lab = colour.XYZ_to_Lab(xyz, d50)
    delta_e = colour.delta_E(lab, lab_published, method="CIE 2000")
    in_gamut = np.array([p.name != "cyan" for p in chart_patches()])  # cyan lies outside sRGB and is clipped
    assert delta_e[in_gamut].max() < 0.5, delta_e
    assert delta_e[~in_gamut].max() < 8.0
    published8 = np.array([[int(r["sRGB8_R_commonly_published"]), int(r["sRGB8_G"]), int(r["sRGB8_B"])]
                           for r in rows])
    assert np.abs(reference_srgb() * 255 - published8).max() < 17  # the README's "up to 16 levels"
