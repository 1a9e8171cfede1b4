"""Reliability plot of a trust_scenes.py results file: each pose the pipeline held, its confidence against its error.

Usage:
    .venv/bin/python benchmarks/plot_trust.py RESULTS.json [RESULTS.json ...] --out benchmarks/trust_reliability.png

Every candidate pose (before the trust check decides what is reported) is a point: x its confidence, y its
rotation error under the scene's consensus alignment (log scale; errors below 0.01 deg are drawn at 0.01).
The dashed lines are the acceptance threshold and the 2 deg line between right and wrong.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from poseprobe_ros.core.init.trust import TrustConfig  # noqa: E402

RIGHT_DEG = 2.0


def candidate_points(paths: list[Path]) -> list[tuple[float, float, str]]:
    """(confidence, error deg, label) of every registered candidate pose in the results files."""
    out = []
    for path in paths:
        data = json.loads(path.read_text())
        for scene in data["scenes"]:
            for view in scene["views"]:
                err = view.get("candidate_rot_deg")
                if view.get("candidate_verdict") in (None, "refused", "alone") or err is None:
                    continue
                out.append((view["confidence"], max(err, 0.01), scene["probe"]))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("trust_reliability.png"))
    args = ap.parse_args(argv)
    points = candidate_points(args.results)
    accept = TrustConfig().accept_confidence
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    for label in sorted({p[2] for p in points}):
        xs = [p[0] for p in points if p[2] == label]
        ys = [p[1] for p in points if p[2] == label]
        ax.scatter(xs, ys, s=18, label=label, alpha=0.8)
    ax.axvline(accept, ls="--", c="k", lw=1)
    ax.axhline(RIGHT_DEG, ls="--", c="r", lw=1)
    ax.set_yscale("log")
    ax.set_xlim(-0.02, 1.02)
    ax.set_xlabel("confidence (views at or above the dashed line are reported)")
    ax.set_ylabel("rotation error (deg)")
    above = [p for p in points if p[0] >= accept]
    right = sum(p[1] < RIGHT_DEG for p in above)
    ax.set_title(f"{len(points)} candidate poses; {right} of {len(above)} at confidence >= {accept:g} right",
                 fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(args.out)
    print(f"{args.out}: {len(points)} points, {right}/{len(above)} right above {accept:g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
