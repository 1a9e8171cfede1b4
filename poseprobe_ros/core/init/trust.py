"""Whether a registered view is reported: a confidence from evidence that does not trust the cuboid.

A pose is only as good as the agreement of independent evidence about it. Two views always agree with each
other's silhouettes once they agree epipolarly, so a pair cannot vouch for itself; a third view whose silhouette
the visual hull of the others explains can. The confidence is therefore built from the number of mutually
consistent views, the hull coverage of the set (core/init/visual_hull.py) and the view's own match support.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry.epipolar import sampson_px
from .matching import Matches
from .registration import essential_inliers


@dataclass
class TrustConfig:
    """When a registered view is trusted enough to be reported."""

    accept_confidence: float = 0.9
    """Views whose confidence is below this are held back (reported unregistered, with the reason) until
    more views confirm them. The one acceptance threshold; the confidence scale is calibrated on
    benchmarks/trust_scenes.py (BENCHMARKS.md)."""
    min_hull_coverage: float = 0.97
    """A new view is taken back when, with it, some view's mask is covered less than this by the visual hull
    of all registered views (the views without it being consistent)."""
    min_views: int = 3
    """Views that must agree (visual hull) before any of them is trusted: a pair cannot vouch for itself."""
    full_support: int = 150
    """Matches (probe and full-image) agreeing with a view's pose at which its match evidence counts in full."""
    epipolar_px: float = 2.0
    """A match agrees with a pair of poses when its Sampson distance under them is below this (pixels)."""
    min_scene_conflict_matches: int = 20
    """Full-image matches that fit one essential matrix from which their disagreement with a pair's poses
    counts as a conflict (fewer say too little)."""
    min_scene_agreement: float = 0.5
    """Share of those matches that must agree with the poses; below it the pair's views are not trusted."""
    min_closing_matches: int = 100
    """A contradiction from fewer matches than this is overruled by a third view with at least this many
    full-image matches agreeing with each of the two (repeated textures fit wrong essential matrices)."""
    max_scene_pull: float = 1.5
    """The full-image matches may raise the probe's own evidence (its matches' and silhouettes' residuals) by at most
    this factor in the adjustment with them (optim/bundle_adjust.py, adjust_with_scene_pull); beyond it the two
    disagree about the poses and no view of the adjustment is trusted. Measured on the bundled bags and trust
    development seeds (3 or more views): right captures 1.00-1.42, wrong ones 1.03-1.28 (not caught) and 2.5-3.3
    (a gingham table matched one period off): it catches gross contradictions only. Plain probes' few matches make
    it unstable: two right held-back captures measured 6.4 and 11.3 and were refused. On development seeds 1020-1039
    (`evidence.scene_pull`): sets of right views 0.62-1.26 passed and 1.9-3.9 were held back (plain probes); sets
    with a wrong view 0.99-1.18 passed (rich cans, a toy) and 3.1-55 were caught (BENCHMARKS.md, Trust)."""
    scene_registration: bool = True
    """A view with too few probe matches for PnP is posed from full-image matches (table and background), its
    baseline scaled by the probe, and then checked like any other."""
    hull_resolution: int = 64
    """Voxels per axis of the visual-hull carve."""
    hull_tolerance_px: int = 3
    """Pixels the masks are grown by when carving and shrunk by when checking coverage (mask and pose noise)."""


def view_confidence(n_consistent: int, hull_coverage: float, support: int, config: TrustConfig) -> float:
    """Confidence in [0, 1] of one view of a set of n_consistent views whose worst hull coverage is given.

    Below min_views the set cannot be cross-checked, and the confidence stays under the default acceptance
    threshold whatever the matches say. Above it, the hull's margin over min_hull_coverage and the view's match
    support both have to be there."""
    match_term = float(np.clip(support / config.full_support, 0.0, 1.0))
    if n_consistent < config.min_views:
        return 0.5 * match_term
    margin = (hull_coverage - config.min_hull_coverage) / max(1.0 - config.min_hull_coverage, 1e-9)
    hull_term = float(np.clip(0.5 + 0.5 * margin, 0.0, 1.0))
    return float(np.clip(0.6 + 0.4 * min(hull_term, match_term), 0.0, 1.0)) if margin >= 0 else 0.5 * hull_term


def scene_agreement(T_a: np.ndarray, K_a: np.ndarray, T_b: np.ndarray, K_b: np.ndarray, matches: Matches,
                    config: TrustConfig) -> tuple[int, int]:
    """(matches that fit their own essential matrix and agree with the poses, matches that fit it): full-image
    matches are independent of the probe's shape, so a pose they contradict is not trusted."""
    fits = essential_inliers(matches.uv_a, K_a, matches.uv_b, K_b)
    agree = sampson_px(T_a, K_a, T_b, K_b, matches.uv_a, matches.uv_b) < config.epipolar_px
    return int((fits & agree).sum()), int(fits.sum())
