"""The cuboid fit (init/geometric_refine.py): refinement by yield stops once a step gains nothing."""
from __future__ import annotations

import numpy as np

from poseprobe_ros.core.init.geometric_refine import GeometricRefineConfig, GeometricRefiner

from test_bundle_adjust import HALF, K, _scene


def _refiner(min_step_gain: float) -> GeometricRefiner:
    """Exact matches of points on the box HALF; the fit starts from a cube of the same volume."""
    gt, pairs = _scene(np.random.default_rng(2), noise_px=0.1, n=60)
    cube = np.full(3, float(np.prod(HALF)) ** (1 / 3))
    return GeometricRefiner(gt, {k: K for k in gt}, pairs, cube, metric=False,
                            config=GeometricRefineConfig(fit_poses=False, min_step_gain=min_step_gain))


def test_the_fit_converges_and_then_stops_gaining():
    ref = _refiner(1e-3)
    steps = 0
    while not ref.converged and steps < 30:
        ref.step()
        steps += 1
    assert ref.converged and 5 <= steps < 30
    h = ref.half_extents()
    assert np.allclose(h / h.max(), HALF / HALF.max(), atol=0.05)  # the box's proportions, from a cube
    longer = _refiner(0.0)  # the same fit with every step run: no better
    for _ in range(30):
        longer.step()
    assert not longer.converged
    assert np.allclose(longer.half_extents(), h, rtol=1e-3)
