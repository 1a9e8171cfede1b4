"""Markdown tables of trust_scenes.py results files, for BENCHMARKS.md (so its prose cannot drift from the figures).

Usage:
    .venv/bin/python benchmarks/trust_report.py benchmarks/results_trust_dev.json [more.json ...]

Per file: the summary row (views right / wrong / refused, mean error of the right ones, how often a confidence of
0.9 or more was right), then one row per scene with every view's verdict, error and confidence.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

SHORT = {"right": "R", "wrong": "W", "refused": "-", "alone": "A"}


def view_cell(view: dict) -> str:
    err = "" if view["rot_deg"] is None else f" {view['rot_deg']:.2f}"
    return f"{SHORT[view['verdict']]}{err} ({view['confidence']:.2f})"


def report(path: Path) -> str:
    data = json.loads(path.read_text())
    s = data["summary"]
    before = s.get("before_trust_check", {})
    lines = [f"`{path.name}`: commit {data.get('commit', '?')}, {data['date']}, {data['machine']}; "
             f"`{data['command']}`", "",
             "| scenes | views | right | wrong | refused | alone | mean error of right (deg) | right at confidence >= 0.9 |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |",
             f"| {s['scenes']} | {s['views']} | {s['right']} | {s['wrong']} | {s['refused']} | {s.get('alone', 0)} | "
             f"{s['mean_rot_deg_right']} | {s['right_share_confidence_ge_0.9']} ({s['confidence_ge_0.9']} views) |"]
    if before:
        lines += ["", f"The poses the pipeline held before its trust check: {before.get('right', 0)} right, "
                      f"{before.get('wrong', 0)} wrong, {before.get('refused', 0)} unposed, {before.get('alone', 0)} alone."]
    lines += ["", "| seed | probe | table | walls | distortion | views: verdict, error deg (confidence) |",
              "| --- | --- | --- | --- | --- | --- |"]
    for sc in data["scenes"]:
        cells = "; ".join(view_cell(v) for v in sc["views"])
        lines.append(f"| {sc['seed']} | {sc['probe']} | {sc['table']} | {sc['walls']} | "
                     f"{'yes' if sc['distortion'] else 'no'} | {cells} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="+", type=Path)
    args = ap.parse_args(argv)
    print("\n\n".join(report(p) for p in args.results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
