"""The table plane fit and the conversions between pixels, the camera and the plane."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from assistd.geometry.calibration import Calibration
from assistd.perception.table_plane import (
    SceneGeometry,
    TablePlane,
    backproject,
    fit_table_plane,
    intersect_plane,
)
from assistd.sim.render import Renderer
from assistd.sim.scenarios import get_scenario
from assistd.types import Frame


@pytest.fixture(scope="module")
def frame(cal: Calibration) -> Frame:
    return Renderer(cal, seed=2).render(get_scenario("demo", cal).final_world())


def test_the_calibrated_table_is_the_prior(cal: Calibration) -> None:
    prior = TablePlane.from_calibration(cal)
    assert prior.offset == pytest.approx(0.52, abs=1e-6)  # the camera is 0.52 m above it
    table_point = cal.base_to_camera((0.19, 0.0, cal.table_z))
    assert float(prior.height(table_point)) == pytest.approx(0.0, abs=1e-9)
    above = cal.base_to_camera((0.19, 0.0, cal.table_z + 0.03))
    assert float(prior.height(above)) == pytest.approx(0.03, abs=1e-9)


def test_ransac_finds_the_table_despite_the_blocks(cal: Calibration, frame: Frame) -> None:
    prior = TablePlane.from_calibration(cal)
    plane = fit_table_plane(frame, prior)
    assert plane.source == "ransac"
    assert plane.tilt_deg(prior) < 0.3
    assert plane.offset == pytest.approx(prior.offset, abs=0.002)
    assert plane.inlier_rms_m < 0.003
    geo = SceneGeometry.measure(frame, plane)
    table = geo.height_m[geo.valid & (np.abs(geo.height_m) < 0.01)]
    assert abs(float(np.median(table))) < 0.0005


def test_a_tilted_table_is_fitted_and_a_wall_is_refused(cal: Calibration, frame: Frame) -> None:
    """Depth of a plane tilted 5° from the prior is fitted; at 30° the prior is kept."""
    prior = TablePlane.from_calibration(cal)
    k = frame.intrinsics
    uu, vv = np.meshgrid(np.arange(k.width), np.arange(k.height))
    for tilt_deg, expect_fit in ((5.0, True), (30.0, False)):
        axis = np.cross(prior.n, [1.0, 0.0, 0.0])
        axis /= np.linalg.norm(axis)
        t = math.radians(tilt_deg)
        # Rodrigues: the prior's normal turned by the tilt about an in-plane axis.
        n = prior.n * math.cos(t) + np.cross(axis, prior.n) * math.sin(t)
        tilted = TablePlane._oriented(n, prior.offset, 0.0, "test")
        depth_m = intersect_plane(k, tilted, uu, vv, 0.0)[..., 2]
        depth = np.where(np.isfinite(depth_m), depth_m * 1000.0, 0.0).astype(np.uint16)
        plane = fit_table_plane(replace(frame, depth=depth), prior)
        if expect_fit:
            assert plane.source == "ransac" and plane.tilt_deg(tilted) < 0.2
        else:
            assert plane is prior


def test_no_depth_means_the_prior(cal: Calibration, frame: Frame) -> None:
    prior = TablePlane.from_calibration(cal)
    empty = replace(frame, depth=np.zeros_like(frame.depth))
    assert fit_table_plane(empty, prior) is prior
    geo = SceneGeometry.measure(empty, prior)
    assert not geo.valid.any() and np.isnan(geo.height_m).all()


def test_pixels_planes_and_points_agree(cal: Calibration, frame: Frame) -> None:
    k = frame.intrinsics
    plane = TablePlane.from_calibration(cal)
    u, v = np.array([100.0, 320.0, 500.0]), np.array([300.0, 240.0, 350.0])
    on_top = intersect_plane(k, plane, u, v, 0.03)
    np.testing.assert_allclose(plane.height(on_top), 0.03, atol=1e-9)
    np.testing.assert_allclose(backproject(k, u, v, on_top[:, 2]), on_top, atol=1e-12)
    flat = plane.to_plane(on_top)
    np.testing.assert_allclose(plane.from_plane(flat, 0.03), on_top, atol=1e-12)
    uv = np.array([k.project(*p) for p in on_top])
    np.testing.assert_allclose(uv, np.column_stack((u, v)), atol=1e-9)
    # Plane coordinates are metric: the distance between two points is kept.
    assert float(np.linalg.norm(flat[0] - flat[1])) == pytest.approx(
        float(np.linalg.norm(on_top[0] - on_top[1]))
    )


def test_heights_and_points_follow_a_distorted_lens(cal: Calibration, frame: Frame) -> None:
    """The table seen through a lens with Brown-Conrady distortion (rays checked against the
    SDK's in test_distortion) measures flat; pinhole rays would bend it by millimetres."""
    k = replace(frame.intrinsics, model="brown_conrady", coeffs=(0.1, -0.05, 0.001, -0.001, 0.01))
    plane = TablePlane.from_calibration(cal)
    uu, vv = np.meshgrid(np.arange(k.width), np.arange(k.height))
    z = -plane.offset / (k.rays(uu, vv) @ np.asarray(plane.normal))
    depth = np.round(z / frame.depth_scale).astype(np.uint16)
    lens = replace(frame, depth=depth, intrinsics=k)
    geo = SceneGeometry.measure(lens, plane)
    assert float(np.nanmax(np.abs(geo.height_m))) < 0.001  # the 1 mm depth steps
    corners = (np.array([0, k.width - 1]), np.array([0, k.height - 1]))
    points = backproject(k, *corners, z[corners[1], corners[0]])
    assert np.abs(plane.height(points)).max() < 1e-6
    on_table = intersect_plane(k, plane, *corners, 0.0)
    np.testing.assert_allclose(on_table, points, atol=1e-6)
    pinhole = SceneGeometry.measure(replace(lens, intrinsics=k.undistorted()), plane)
    assert float(np.nanmax(np.abs(pinhole.height_m))) > 0.003
