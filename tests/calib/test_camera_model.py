"""The shared camera model against OpenCV's own functions, and the helpers every stage uses."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calib.camera import (
    brightness,
    field_of_view_deg,
    max_valid_radius,
    pixel_rays,
    project,
    rotation,
    srgb_decode,
    srgb_encode,
    transform_error,
    undistort,
)

K = np.array([[700.0, 0.0, 652.0], [0, 701.5, 355.0], [0, 0, 1]])
K_SKEW = np.array([[700.0, 0.7, 652.0], [0, 701.5, 355.0], [0, 0, 1]])  # OpenCV's pinhole ignores skew
PINHOLE_D = {
    4: np.array([-0.08, 0.01, 0.0007, -0.0004]),
    5: np.array([-0.06, 0.012, 0.0006, -0.0004, -0.002]),
    8: np.array([0.2, -0.05, 0.0005, 0.0002, 0.01, 0.25, -0.04, 0.008]),
}
FISHEYE_D = np.array([0.05, -0.01, 0.003, -0.0005])


def _points(n: int = 2000, spread: float = 0.9) -> np.ndarray:
    rng = np.random.default_rng(1)
    xy = rng.uniform(-spread, spread, (n, 2))
    z = rng.uniform(0.5, 20, n)
    return np.column_stack([xy * z[:, None], z])


@pytest.mark.parametrize("n", sorted(PINHOLE_D))
def test_pinhole_projection_is_opencvs(n: int) -> None:
    pts = _points()
    ours = project(pts, K, PINHOLE_D[n])
    cv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, PINHOLE_D[n])
    np.testing.assert_allclose(ours, cv.reshape(-1, 2), atol=1e-7)


def test_fisheye_projection_is_opencvs() -> None:
    pts = _points(spread=2.5)  # up to ~68° off axis
    ours = project(pts, K_SKEW, FISHEYE_D, "fisheye")
    cv, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K_SKEW, FISHEYE_D,
                                      alpha=K_SKEW[0, 1] / K_SKEW[0, 0])
    np.testing.assert_allclose(ours, cv.reshape(-1, 2), atol=1e-6)


@pytest.mark.parametrize(("model", "d"), [("pinhole", PINHOLE_D[5]), ("pinhole", PINHOLE_D[8]),
                                          ("fisheye", FISHEYE_D)])
def test_undistort_inverts_project(model: str, d: np.ndarray) -> None:
    u, v = np.meshgrid(np.linspace(0, 1279, 41), np.linspace(0, 719, 23))
    pixels = np.column_stack([u.ravel(), v.ravel()])
    xy = undistort(pixels, K_SKEW, d, model)
    back = project(np.column_stack([xy, np.ones(len(xy))]), K_SKEW, d, model)
    assert np.abs(back - pixels).max() < 1e-6


@pytest.mark.parametrize("n", sorted(PINHOLE_D))
def test_undistort_kernel_matches_its_reference(n: int) -> None:
    """Whole images go through the numba kernel; the vectorised cv2 + Newton path is its reference."""
    u, v = np.meshgrid(np.arange(0, 1280, 3.3), np.arange(0, 720, 2.7))
    pixels = np.column_stack([u.ravel(), v.ravel()])
    assert len(pixels) >= 4096  # the size from which the kernel is used
    ours = undistort(pixels, K_SKEW, PINHOLE_D[n])
    ref = undistort(pixels, K_SKEW, PINHOLE_D[n], backend="numpy")
    np.testing.assert_allclose(ours, ref, atol=1e-12)
    back = project(np.column_stack([ours, np.ones(len(ours))]), K_SKEW, PINHOLE_D[n])
    assert np.abs(back - pixels).max() < 1e-9


def test_pixel_rays_pass_through_pixel_centres() -> None:
    rays = pixel_rays(64, 48, np.array([[50.0, 0, 31.5], [0, 50, 23.5], [0, 0, 1]]), PINHOLE_D[5])
    assert rays.shape == (48, 64, 3)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=2), 1, atol=1e-6)
    uv = project(rays.reshape(-1, 3).astype(np.float64), np.array([[50.0, 0, 31.5], [0, 50, 23.5], [0, 0, 1]]),
                 PINHOLE_D[5])
    v, u = np.mgrid[0:48, 0:64]
    assert np.abs(uv - np.column_stack([u.ravel(), v.ravel()])).max() < 1e-4  # float32 rays


def test_valid_radius_is_where_the_lens_folds_back() -> None:
    d = PINHOLE_D[5]  # k1 < 0 and k3 < 0: the radial polynomial peaks and turns back
    r_max = max_valid_radius(d)
    r = np.array([0.9 * r_max, r_max, 1.5 * r_max])
    rd = r * (1 + d[0] * r**2 + d[1] * r**4 + d[4] * r**6)
    assert 1.0 < r_max < 4.0 and rd[0] < rd[1] and rd[2] < rd[1]
    # a point far outside the field of view projects back inside the image: this is what must be culled
    far = np.array([[1.3 * r_max, 0.0, 1.0]])
    assert 0 <= project(far, K, d)[0, 0] < 1280
    assert max_valid_radius(np.zeros(5)) == 10.0
    assert max_valid_radius(FISHEYE_D, "fisheye") > 5


def test_field_of_view_of_an_ideal_lens() -> None:
    k = np.array([[640.0, 0, 639.5], [0, 640.0, 359.5], [0, 0, 1]])
    h, v = field_of_view_deg(k, np.zeros(5), 1280, 720)
    assert h == pytest.approx(2 * np.degrees(np.arctan(640 / 640)), abs=1e-6)
    assert v == pytest.approx(2 * np.degrees(np.arctan(360 / 640)), abs=1e-6)


def test_brightness_and_srgb() -> None:
    img = np.zeros((10, 10, 3), np.uint8)
    img[:5] = 255
    assert brightness(img) == pytest.approx(0.5)
    x = np.linspace(0, 1, 101)
    np.testing.assert_allclose(srgb_decode(srgb_encode(x)), x, atol=1e-12)
    assert srgb_encode(np.array(0.5)) == pytest.approx(0.735357, abs=1e-6)  # the sRGB standard's curve
    assert srgb_decode(np.array(0.04045)) == pytest.approx(0.04045 / 12.92)


def test_transform_error() -> None:
    t = np.eye(4)
    t[:3, :3] = rotation([0.1, -0.2, 0.3])
    t[:3, 3] = [0.5, -1.0, 2.0]
    delta = np.eye(4)
    delta[:3, :3] = rotation(np.deg2rad(0.25) * np.array([0, 0, 1.0]))
    delta[:3, 3] = [0.003, 0.004, 0]
    mm, deg = transform_error(delta @ t, t)
    assert mm == pytest.approx(0.005) and deg == pytest.approx(0.25)


def test_brightness_is_numpys_mean_for_every_layout():
    rng = np.random.default_rng(7)
    for shape in [(72, 128), (72, 128, 1), (72, 128, 3), (72, 128, 4), (72, 128, 5)]:
        img = rng.integers(0, 256, shape, dtype=np.uint8)
        for view in (img, img[::2, 1::3], img[:, ::-1]):
            assert brightness(view) == pytest.approx(float(np.mean(view)) / 255.0, abs=1e-12)
    assert brightness(np.full((4, 4, 3), 0.5)) == pytest.approx(0.5 / 255.0)  # float images: numpy's mean
