"""RANSAC sphere fitting on noisy partial spheres with outliers."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.perception.sphere import fit_sphere_ransac, sample_sphere_cap, sphere_through


def test_sphere_through_four_points_is_exact():
    rng = np.random.default_rng(0)
    c, r = np.array([0.1, -0.2, 0.6]), 0.03
    d = rng.normal(size=(5, 4, 3))
    pts = c + r * d / np.linalg.norm(d, axis=2, keepdims=True)
    cs, rs = sphere_through(pts)
    np.testing.assert_allclose(cs, np.broadcast_to(c, cs.shape), atol=1e-9)
    np.testing.assert_allclose(rs, r, atol=1e-9)


@pytest.mark.parametrize("cap_deg, prior", [(35, True), (60, False), (90, False)])
def test_partial_noisy_sphere_with_outliers(cap_deg, prior):
    """A camera sees a 35-90 degree cap with 1 mm noise and 30% outliers: centre within a few mm.
    A 35-degree cap needs a radius prior (as the pipeline has from the 2D silhouette, here with
    10% error)."""
    rng = np.random.default_rng(cap_deg)
    errs = []
    for trial in range(20):
        c = np.array([0.0, 0.0, 0.5]) + rng.normal(0, 0.05, 3)
        r = rng.uniform(0.015, 0.03)
        cap = sample_sphere_cap(c, r, 200, np.zeros(3), np.radians(cap_deg), rng)
        cap += rng.normal(0, 0.001, cap.shape)
        outliers = c + rng.uniform(-0.05, 0.05, (90, 3))
        pts = np.r_[cap, outliers]
        r0 = r * rng.uniform(0.9, 1.1) if prior else None
        fit = fit_sphere_ransac(
            pts,
            threshold=0.002,
            r_min=0.012,
            r_max=0.035,
            viewpoint=np.zeros(3),
            radius_prior=r0,
            radius_sigma=0.0015,  # the prior's +-10 % is about +-1.5 mm (1 sigma)
            rng=trial,
        )
        assert fit is not None
        errs.append(np.linalg.norm(fit.center - c))
        # the inliers are mostly the cap points, few outliers
        assert fit.inliers[:200].mean() > 0.8
        assert fit.inliers[200:].mean() < 0.2
        assert 0.012 <= fit.radius <= 0.035
    tol = {35: 0.006, 60: 0.003, 90: 0.002}[cap_deg]
    assert np.median(errs) < tol / 2
    assert np.max(errs) < tol * 2


def test_centre_lies_behind_the_visible_surface():
    """With a viewpoint, the mirror solution (centre in front of the cap) is excluded."""
    rng = np.random.default_rng(7)
    c = np.array([0.0, 0.0, 0.5])
    cap = sample_sphere_cap(c, 0.02, 150, np.zeros(3), np.radians(30), rng) + rng.normal(0, 0.0015, (150, 3))
    fit = fit_sphere_ransac(cap, r_min=0.012, r_max=0.035, viewpoint=np.zeros(3), rng=1)
    assert fit is not None and fit.center[2] > cap[:, 2].mean()


def test_degenerate_inputs():
    assert fit_sphere_ransac(np.zeros((3, 3))) is None
    assert fit_sphere_ransac(np.full((10, 3), np.nan)) is None
    plane = np.c_[np.random.default_rng(0).uniform(-0.02, 0.02, (50, 2)), np.full(50, 0.5)]
    # a flat patch has no sphere within the bounds unless a viewpoint says where "behind" is
    fit = fit_sphere_ransac(plane, r_min=0.012, r_max=0.035, viewpoint=np.zeros(3))
    assert fit is None or (np.isfinite(fit.center).all() and fit.center[2] > 0.5)
