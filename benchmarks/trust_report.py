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


def compare(before_path: Path, after_path: Path) -> str:
    """The summary rows of two runs on the same seeds, then every scene whose reported verdicts differ."""
    before, after = json.loads(before_path.read_text()), json.loads(after_path.read_text())
    rows = ["| run | commit | views | right | wrong | refused | alone | mean error of right (deg) |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, d in ((before_path.name, before), (after_path.name, after)):
        s = d["summary"]
        rows.append(f"| `{name}` | {d.get('commit', '?')} | {s['views']} | {s['right']} | {s['wrong']} | "
                    f"{s['refused']} | {s.get('alone', 0)} | {s['mean_rot_deg_right']} |")
    old = {sc["seed"]: sc for sc in before["scenes"]}
    changed = ["", "| seed | probe | before | after | why (after, first view) |", "| --- | --- | --- | --- | --- |"]
    for sc in after["scenes"]:
        b = old.get(sc["seed"])
        if b is None or [v["verdict"] for v in b["views"]] == [v["verdict"] for v in sc["views"]]:
            continue
        why = sc["views"][0]["reason"].split("; candidate:")[0][:140]
        changed.append(f"| {sc['seed']} | {sc['probe']} | {'; '.join(view_cell(v) for v in b['views'])} | "
                       f"{'; '.join(view_cell(v) for v in sc['views'])} | {why} |")
    if len(changed) == 3:
        changed = ["", "No scene's verdicts changed."]
    return "\n".join(rows + changed)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="+", type=Path)
    args = ap.parse_args(argv)
    print("\n\n".join(report(p) for p in args.results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
