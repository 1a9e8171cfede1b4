"""Render BENCHMARKS.md's tables from the committed results files, so that its prose and numbers cannot disagree.

Usage:
    .venv/bin/python benchmarks/render_benchmarks.py           # rewrite every rendered block in place
    .venv/bin/python benchmarks/render_benchmarks.py --check   # exit 1 and name the blocks that differ

A block is `<!-- rendered: NAME -->` ... `<!-- /rendered -->`; NAME picks a function in RENDERERS, which reads its
results file(s) and returns the table, after one line per file naming it with its commit and command.
"""
from __future__ import annotations

import argparse
import functools
import json
import re
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Callable

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent))

import trust_report  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks"
DOC = ROOT / "BENCHMARKS.md"
BLOCK = re.compile(r"(<!-- rendered: (?P<name>[\w.-]+) -->\n)(?P<body>.*?)(<!-- /rendered -->)", re.S)
RENDERERS: dict[str, Callable[[], str]] = {}


def renderer(fn: Callable[[], str]) -> Callable[[], str]:
    RENDERERS[fn.__name__.replace("_", "-")] = fn
    return fn


# -- the blocks ------------------------------------------------------------------------------------------------------

def render_text(text: str, renderers: dict[str, Callable[[], str]]) -> tuple[str, list[str]]:
    """`text` with every block's body replaced by its renderer's output, and the names of the blocks that changed."""
    changed: list[str] = []

    def replace(m: re.Match) -> str:
        name = m.group("name")
        if name not in renderers:
            raise KeyError(f"no renderer named {name!r} (block in the document)")
        body = renderers[name]().rstrip("\n") + "\n"
        if body != m.group("body"):
            changed.append(name)
        return m.group(1) + body + m.group(4)

    return BLOCK.sub(replace, text), changed


# -- what every table says about its source --------------------------------------------------------------------------

def load(name: str) -> dict:
    return json.loads((RESULTS / name).read_text())


def last_commit(name: str) -> str | None:
    out = subprocess.run(["git", "log", "--format=%h", "-1", "--", f"benchmarks/{name}"], cwd=ROOT,
                         capture_output=True, text=True).stdout.strip()
    return out or None


def source(name: str, header: dict | None = None) -> str:
    """One line: the file, the commit that produced it (or says it is not recorded) and its command."""
    header = load(name) if header is None and name.endswith(".json") else (header or {})
    commit = header.get("commit")
    row_commits = {r.get("commit") for r in header.get("summary", []) if isinstance(r, dict)} - {None}
    if not commit and len(row_commits) == 1:  # one checkout timed: its rows name the commit (latency.py)
        commit = row_commits.pop()
    if commit:
        commit_text = f"commit {commit}"
    else:
        added = last_commit(name)
        commit_text = "commit not recorded" + (f" (file last committed in {added})" if added else "")
    command = header.get("command")
    if command is None and isinstance(header.get("commands"), list):
        command = "; ".join(header["commands"])
    runs = header.get("runs")
    if command is None and isinstance(runs, list) and runs and all("command" in r for r in runs):
        command_text = "commands: each run's `command` in the file"
    else:
        command_text = f"`{command}`" if command else "command not recorded in the file"
    date = f", {header['date']}" if header.get("date") else ""
    return f"`{name}`: {commit_text}{date}; {command_text}"


def sources(*names: str) -> str:
    return "\n".join(f"- {source(n)}" for n in names) if len(names) > 1 else source(names[0])


def f(v, digits: int = 2) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def table(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def block(names: tuple[str, ...], body: str) -> str:
    return sources(*names) + "\n\n" + body


def short(bag: str) -> str:
    return bag.removesuffix(".mcap")


# -- poses -----------------------------------------------------------------------------------------------------------

@renderer
def poses_replay() -> str:
    rows = []
    for r in load("results_poses_replay.json")["rows"]:
        if "error" in r:
            why = re.search(r"view [\d.]+: (.*?)(?: \(registered|$)", r["error"])
            rows.append([r["bag"], "–", f"0 (refused: {why.group(1) if why else r['error']})", "–", "–", "–", "–",
                         f(r["wall_s"], 1)])
            continue
        rows.append([r["bag"], r["views"], r["registered"], f(r["umeyama_rot_deg"]), f(r["umeyama_trans_x100"]),
                     f(r["pair_anchored_rot_deg"]), f(r["pair_anchored_trans_x100"]), f(r["wall_s"], 1)])
    return block(("results_poses_replay.json",), table(
        ["bag", "views", "reported", "rot um", "trans um", "rot pa", "trans pa", "wall s"], rows))


def poses_before_after(before_file: str, after_file: str) -> str:
    """An accuracy check: the same bags through replay() before a change and after it."""
    before, after = (by_bag(load(n)["rows"]) for n in (before_file, after_file))

    def cell(r: dict | None, key: str) -> str:
        if r is None or "error" in r:
            return "0 (refused)" if r is not None and key == "registered" else "–"
        return str(r[key]) if key == "registered" else f(r[key])

    rows = [[bag, *(f"{cell(before.get(bag), k)} / {cell(after.get(bag), k)}"
                    for k in ("registered", "umeyama_rot_deg", "umeyama_trans_x100"))] for bag in before]
    return block((before_file, after_file), table(
        ["bag", "reported (before / after)", "rot um deg", "trans um x100"], rows))


@renderer
def turn_support() -> str:
    """Each turn's matches / right ones / epipolar support per pair, and the most support a wrong turn reached."""
    data = load("results_turn_support.json")
    rows = [[r["capture"], "-".join(map(str, r["pair"])), r["region"],
             *(f"{v['matches']} / {v['right']} / {v['support']}" for v in r["per_turn"].values()),
             int(r["picked"]) * 90, int(r["most_right"]) * 90] for r in data["rows"]]
    note = (f"\n\nThe most support of a turn whose matches were mostly wrong: "
            f"{data['summary']['most_support_of_a_wrong_turn']}.")
    return block(("results_turn_support.json",), table(
        ["capture", "pair", "region", "0 deg", "90 deg", "180 deg", "270 deg", "picked by the full search", "most right"], rows) + note)


@renderer
def bundle_adjust_scaling() -> str:
    """Every recorded bundle_adjust call of a replay re-solved by scipy's differences and by the per-view Jacobian."""
    rows = [[r["bag"], r["views"], len(r["calls"]), f(r["bundle_adjust_s"], 1), f(r["old_s"], 1), f(r["new_s"], 1),
             f(r["old_s"] / r["new_s"], 1), f"{r['max_rot_diff_deg']:.0e}", f(r["mean_rot_deg"])]
            for r in load("results_bundle_adjust_scaling.json")["rows"]]
    return block(("results_bundle_adjust_scaling.json",), table(
        ["bag", "views", "calls", "replay's BA stage s", "scipy differences s", "per view s", "ratio",
         "max rotation difference deg", "mean rot err deg"], rows))


@renderer
def local_adjustment() -> str:
    """Per bag and setting of the incremental adjustment: its stage time, errors, and how far from `all views`."""
    rows, files = [], ("results_local_adjustment.json", "results_local_adjustment_3view.json")
    for r in (r for name in files for r in load(name)["rows"]):
        for name in r["settings"]:
            x = r[name]
            if "error" in x:
                rows.append([r["bag"], r["run"], name, "–", "–", f"refused: {x['error'][:80]}", "–", f(x["wall_s"], 1)])
                continue
            per = " / ".join(f(v) for v in (x["rot_deg_per_view"] or {}).values())
            gap = x.get("max_rot_gap_deg")
            rows.append([r["bag"], r["run"], name, x["registered"], f(x["stage_times_s"].get("bundle_adjust"), 1), per,
                         "–" if gap is None else "0" if gap == 0 else f"{gap:.0e}" if gap < 0.01 else f(gap),
                         f(x["wall_s"], 1)])
    return block(files, table(
        ["bag", "run", "setting", "reported", "BA stage s", "rot err per view deg", "apart from all views deg",
         "replay s"], rows))


@renderer
def refine_yield() -> str:
    """The bundled bags through replay() with every refinement step run and with the cuboid fit stopping once it
    converges."""
    return stage_change("results_poses_refine_all_steps.json", "results_poses_refine_yield.json", "refine")


@renderer
def scene_far() -> str:
    """The bundled bags through replay() before (80050df) and with the turn search of far-apart views' whole-image
    matches ending without coarse support (d1f972c, taken back)."""
    return stage_change("results_poses_scene_far_base.json", "results_poses_scene_far.json", "matching")


def stage_change(before_file: str, after_file: str, stage: str) -> str:
    """The same bags through replay() before a change and after it: the stage's seconds, the replay's, the mean
    rotation error and the largest per-view change."""
    files = (before_file, after_file)
    before, after = (by_bag(load(n)["rows"]) for n in files)
    rows = []
    for bag, a in before.items():
        b = after.get(bag)
        if b is None or "error" in a or "error" in b:
            rows.append([bag, "–", "–", "–", "–", "–"])
            continue
        per_a, per_b = a["umeyama_rot_deg_per_view"] or {}, b["umeyama_rot_deg_per_view"] or {}
        moved = max((abs(per_a[k] - per_b[k]) for k in per_a if k in per_b), default=None)
        rows.append([bag, f"{a['registered']} / {b['registered']}",
                     f"{f(a['stage_times_s'].get(stage), 1)} / {f(b['stage_times_s'].get(stage), 1)}",
                     f"{f(a['wall_s'], 0)} / {f(b['wall_s'], 0)}",
                     f"{f(a['umeyama_rot_deg'], 3)} / {f(b['umeyama_rot_deg'], 3)}", f(moved, 3)])
    return block(files, table(["bag", "reported", f"{stage} stage s", "replay s", "rot err deg (mean)",
                               "largest per-view change deg"], rows))


@renderer
def distortion_twins() -> str:
    """Per scene: the twins' relative-rotation differences per view pair, the two controls' (the distorted capture
    remapped to the pinhole camera; the pinhole twin posed again) and each capture's rotation errors."""
    def errors(values: dict) -> str:
        return " / ".join(f(v) for v in values.values()) or "none posed"

    def pairs(values: list | None) -> str:
        return " / ".join(f(d) for d in values) if values else "–"

    rows = [[r["seed"], r["probe"], f(r["D"][0], 3), pairs(r["pair_difference_deg"]),
             pairs(r.get("remapped_vs_pinhole_deg")), pairs(r.get("pinhole_rerun_deg")),
             errors(r["distorted_rot_deg"]), errors(r["pinhole_rot_deg"])]
            for r in load("results_distortion_twins.json")["rows"]]
    return block(("results_distortion_twins.json",), table(
        ["seed", "probe", "k1", "twins' difference per view pair deg", "remapped vs pinhole deg",
         "pinhole posed again deg", "distorted: rot err per view deg", "pinhole: rot err per view deg"], rows))


@renderer
def evidence_at_truth() -> str:
    """Per trust scene: the candidates' verdicts, the probe evidence's cost at the pipeline's poses and at the truth
    (raw matches with silhouettes; kept inliers), and each pair's relative rotation error."""
    rows = []
    for r in load("results_evidence_at_truth.json")["rows"]:
        verdicts = "; ".join(f"{v[0]} {f(v[1], 1) if v[1] is not None else ''}".strip() for v in r["verdicts"])
        if r.get("cost_at_poses") is None:
            rows.append([r["seed"], r["probe"], verdicts, "–", "–", "–", "–"])
            continue
        truth_higher = "yes" if r["cost_at_truth"] > r["cost_at_poses"] else "no"
        rows.append([r["seed"], r["probe"], verdicts, f"{f(r['cost_at_poses'], 1)} / {f(r['cost_at_truth'], 1)}",
                     f"{f(r['inlier_cost_at_poses'], 1)} / {f(r['inlier_cost_at_truth'], 1)}", truth_higher,
                     " / ".join(f"{k} {f(v, 1)}" for k, v in r["pair_rot_err_deg"].items())])
    return block(("results_evidence_at_truth.json",), table(
        ["seed", "probe", "candidates: verdict, error deg", "cost, raw matches: poses / truth",
         "cost, kept inliers: poses / truth", "truth costs more", "pair rotation error deg"], rows))


def pose_rows(rows: list[dict], first: bool = True) -> list[list[str]]:
    out = []
    for r in rows:
        if "skipped" in r:
            out.append([r["bag"], "–", f"skipped: {r['skipped']}"] + [""] * (7 if first else 4))
            continue
        cells = [r["bag"], r["views"], r["registered"], f(r["final_umeyama_rot_deg"]), f(r["final_umeyama_trans_x100"]),
                 f(r["final_pair_anchored_rot_deg"]), f(r["final_pair_anchored_trans_x100"])]
        if first:
            cells += [f(r["first_umeyama_rot_deg"]), f(r["first_pose_s"], 1), f(r["final_pose_s"], 1)]
        out.append(cells)
    return out


@renderer
def poses() -> str:
    return block(("results_poses.json",), table(
        ["bag", "views", "registered", "rot um", "trans um", "rot pa", "trans pa", "first rot um", "first_s", "final_s"],
        pose_rows(load("results_poses.json")["rows"])))


def by_bag(rows: list[dict]) -> dict[str, dict]:
    return {short(r["bag"]): r for r in rows}


def rot_trans(r: dict | None, stage: str = "final") -> str:
    if r is None:
        return "–"
    if r.get(f"{stage}_umeyama_rot_deg") is None:
        return "– / –"
    return f"{f(r[f'{stage}_umeyama_rot_deg'])} / {f(r[f'{stage}_umeyama_trans_x100'])}"


@renderer
def fresh_scenes() -> str:
    data = load("results_session12_rotation.json")["before_search_run_poses"]["result"]["rows"]
    before = {r["bag"].removesuffix(".mcap").removeprefix("gen_"): r for r in data}
    rows = []
    for r in load("results_fresh_scenes.json")["rows"]:
        kind, seed = r["capture"].split(":")
        b = before.get(f"{kind}_{seed}")
        b_cell = "–" if b is None else f"{b['registered']}/{b['views']}" + (
            f" / {f(b['final_umeyama_rot_deg'])}" if b["final_umeyama_rot_deg"] is not None else "")
        rows.append([f"{kind} {seed}", b_cell, f"{r['registered']}/{r['views']} / {rot_trans(r)}",
                     f(r["first_pose_s"], 1), f(r["final_pose_s"], 1)])
    return block(("results_session12_rotation.json", "results_fresh_scenes.json"), table(
        ["capture", "before the search (`before_search_run_poses`): registered / rot um",
         "with the search: registered / rot um / trans um", "first_s", "final_s"], rows))


@renderer
def pair_geometry() -> str:
    rows = []
    for r in load("results_pair_geometry.json")["rows"]:
        if r["bag"] != "synth_toy_3view.mcap":
            continue
        p, s = r["probe"], r["scene"]
        rows.append([f"{r['pair'][0]}-{r['pair'][1]}, {r['turn_deg']} deg",
                     f"{p['matches']} / {p['right']} / {p['fundamental_support']} / {p['homography_support']}",
                     f(p["essential_rotation_error_deg"], 1) + " deg", f"{s['matches']} / {s['right']}",
                     f(s["essential_rotation_error_deg"], 1) + " deg"])
    return block(("results_pair_geometry.json",), table(
        ["pair, turn", "probe matches / right / F / H", "E error, probe matches", "crop matches / right",
         "E error, crop matches"], rows))


def fresh_rot(rows: list[dict]) -> list[float]:
    return [r["final_umeyama_rot_deg"] for r in rows]


def mean_under(values: list[float]) -> tuple[str, int]:
    return f(statistics.mean(values)), sum(v < 0.5 for v in values)


@renderer
def fresh_scene_matches() -> str:
    out = []
    for label, name in (("with (default)", "results_fresh_scenes.json"),
                        ("without", "results_fresh_scenes_no_scene_matches.json")):
        rows = load(name)["rows"]
        rot = fresh_rot(rows)
        mean, under = mean_under(rot)
        out.append([label] + [f(v) for v in rot] + [mean, f"{under} of {len(rot)}"])
    captures = [r["capture"].replace(":", " ") for r in load("results_fresh_scenes.json")["rows"]]
    return block(("results_fresh_scenes.json", "results_fresh_scenes_no_scene_matches.json"),
                 table(["capture"] + captures + ["mean", "under 0.5"], out))


BUNDLED_3 = ("synth_box_3view", "synth_can_3view", "dtu_scan37_3view")


@renderer
def scene_weight() -> str:
    sweep, poses = load("results_scene_weight_sweep.json"), by_bag(load("results_poses.json")["rows"])
    fresh_default = load("results_fresh_scenes.json")["rows"]
    first = load("results_fresh_scenes_no_scene_matches.json")["rows"]

    def fresh_cell(rows: list[dict]) -> str:
        rot = fresh_rot(rows)
        mean, under = mean_under(rot)
        toy = next(r for r in rows if r["capture"] == "toy:123")["final_umeyama_rot_deg"]
        return f"{mean} ({under} of {len(rot)}; toy 123 {f(toy)})"

    rows = [["1.0 (default)", fresh_cell(fresh_default)] + [rot_trans(poses[b]) for b in BUNDLED_3]]
    for w in ("0.3", "0.1"):
        bags = by_bag(sweep["bags"][w]["rows"])
        rows.append([w, fresh_cell(sweep["fresh"][w]["rows"])] + [rot_trans(bags.get(b)) for b in BUNDLED_3])
    rows.append(["0 (the first poses)", fresh_cell(first)] + [rot_trans(poses[b], "first") for b in BUNDLED_3])
    return block(("results_scene_weight_sweep.json", "results_fresh_scenes.json",
                  "results_fresh_scenes_no_scene_matches.json", "results_poses.json"),
                 table(["scene_weight", "fresh scenes: mean rot (under 0.5 deg)", "box 3-view", "can 3-view",
                        "DTU scan37 3-view"], rows))


@renderer
def scene_regate() -> str:
    data, poses = load("results_scene_regate.json"), by_bag(load("results_poses.json")["rows"])
    rot = fresh_rot(data["fresh"]["rows"])
    mean, under = mean_under(rot)
    lines = [f"Fresh scenes with the re-gate: mean {mean} deg, {under} of {len(rot)} under 0.5 deg.", ""]
    rows = []
    for group in ("bags", "bags_6view_session14"):
        for b, r in by_bag(data[group]["rows"]).items():
            rows.append([b, f"`{group}`", rot_trans(poses.get(b)), rot_trans(r)])
    return block(("results_scene_regate.json", "results_poses.json"), "\n".join(lines) + "\n" + table(
        ["bag", "run in the file", "default (`results_poses.json`)", "re-gate 2 px"], rows))


def _reported_before_after(before_file: str, after_file: str, after_cell: Callable[[dict], str],
                           head: list[str]) -> str:
    """Per bag of `after_file`: reported views / rotation / translation before (run_poses' final stage) and after."""
    before, after = by_bag(load(before_file)["rows"]), load(after_file)["rows"]
    rows = [[r["bag"], f"{b['registered']} / {rot_trans(b)}" if (b := before.get(short(r["bag"]))) else "–",
             after_cell(r)] for r in after]
    return block((before_file, after_file), table(head, rows))


@renderer
def poses_trust() -> str:
    return _reported_before_after("results_poses.json", "results_poses_trust.json",
                                  lambda r: f"{r['registered']} / {rot_trans(r)}",
                                  ["bag", "before (`results_poses.json`): reported / rot um / trans um",
                                   "with the trust checks"])


@renderer
def poses_trust_coarse() -> str:
    """The bundled bags with the trust checks (69dc008) and again at 177fa53 (the coarse pass and what followed)."""
    return _reported_before_after(
        "results_poses_trust.json", "results_poses_coarse.json",
        lambda r: (f"{r['registered']} / {f(r['umeyama_rot_deg'])} / {f(r['umeyama_trans_x100'])}"
                   if "registered" in r else "0 (refused)"),
        ["bag", "69dc008: reported / rot um / trans um", "177fa53"])


@renderer
def poses_dtu6() -> str:
    """DTU scan37's 6 views through replay_bag's entry point: reported views, mean and per-view rotation error."""
    name = "results_poses_dtu6.json"
    rows = [[r["bag"], f"{r['registered']} of {r['views']}", f(r["umeyama_rot_deg"]),
             " / ".join(f(e) for e in r["umeyama_rot_deg_per_view"].values()), f(r["umeyama_trans_x100"]),
             f"{r['wall_s']:.0f}"] for r in load(name)["rows"]]
    return block((name,), table(["bag", "reported", "rot deg (mean)", "rot deg per view", "trans x100", "wall s"],
                                rows))


# -- trust, arm cell, latency (their scripts' own tables) -------------------------------------------------------------

@renderer
def trust_tangency() -> str:
    """Each registered candidate's worst silhouette tangency (evidence.tangency_deg) by its verdict, a right one
    apart where a wrong one shares its set (its tangency is then against that view): what pnp.max_tangency_deg
    (the take-back after adjustment) is measured against."""
    name = "results_trust_dev2.json"
    groups: dict[str, list[float]] = {"right": [], "right, beside a wrong view": [], "wrong": []}
    for scene in load(name)["scenes"]:
        beside = any(v["candidate_verdict"] == "wrong" for v in scene["views"])
        for v in scene["views"]:
            t = (v.get("evidence") or {}).get("tangency_deg")
            key = {"right": "right, beside a wrong view" if beside else "right", "wrong": "wrong"}.get(v["candidate_verdict"])
            if t is not None and key:
                groups[key].append(t)
    rows = []
    for key, t in groups.items():
        if t:
            t = sorted(t)
            p95 = statistics.quantiles(t, n=20, method="inclusive")[-1] if len(t) > 1 else t[0]
            rows.append([key, len(t), f(t[0]), f(statistics.median(t)), f(p95), f(t[-1])])
    return block((name,), table(["candidate", "views", "min deg", "median deg", "95th pct deg", "max deg"], rows))


@renderer
def trust_hypotheses() -> str:
    """Fresh seeds before and with competing hypotheses (pnp.hypothesis_deg), then every view whose registration
    weighed two: each one's probe-evidence cost after its adjustment (none: taken back) and what was decided."""
    before, after = "results_trust_fresh_base.json", "results_trust_fresh.json"
    rows = []
    for scene in load(after)["scenes"]:
        for k, v in enumerate(scene["views"]):
            weighed = (v.get("evidence") or {}).get("hypotheses") or []
            if weighed:
                costs = " / ".join("taken back" if h["cost"] is None else f"{h['cost']:.1f}" for h in weighed)
                outcome = next((f"hypothesis {n + 1} kept" for n, h in enumerate(weighed) if h["chosen"]), "")
            elif "ambiguous:" in v["reason"]:
                costs = re.search(r"\(cost ([^;]+);", v["reason"]).group(1).replace(" vs ", " / ")
                outcome = "refused: ambiguous"
            else:
                continue
            err = v.get("candidate_rot_deg")
            rows.append([scene["seed"], scene["probe"], k, v["verdict"], "-" if err is None else f(err), costs, outcome])
    weighed = table(["seed", "probe", "view", "verdict", "candidate error deg", "cost per hypothesis", "decided"], rows)
    return "\n\n".join([block((before, after), trust_report.compare(RESULTS / before, RESULTS / after)), weighed])


@renderer
def trust_loop_overrule() -> str:
    """The loop overrule of the pull (04ec074, taken back): both held-back sets, before and with it."""
    return "\n\n".join([
        trust_report.compare(RESULTS / "results_trust_heldback.json", RESULTS / "results_trust_heldback_04ec074.json"),
        trust_report.compare(RESULTS / "results_trust_heldback2.json", RESULTS / "results_trust_heldback2_04ec074.json"),
        trust_report.report(RESULTS / "results_trust_plain_04ec074.json")])


@renderer
def trust_coarse_turns() -> str:
    """The trust benchmark before and with the coarse pass of the turn search (0b22fdd)."""
    return "\n\n".join([
        trust_report.compare(RESULTS / "results_trust_dev.json", RESULTS / "results_trust_dev_coarse.json"),
        trust_report.compare(RESULTS / "results_trust_heldback.json", RESULTS / "results_trust_heldback_coarse.json"),
        trust_report.compare(RESULTS / "results_trust_heldback2.json", RESULTS / "results_trust_heldback2_coarse.json")])


def arm_cell_table(name: str) -> str:
    import arm_cell  # its imports are heavy (OpenCV, the package): only where a block needs it

    return block((name,), arm_cell.markdown_table(load(name)))


@renderer
def arm_cell_block_jacobian() -> str:
    """The arm stage and the bundle adjustment before (e6399c3) and with a pair block's Jacobian from one view (123ad66)."""
    return arm_cell_commits("results_arm_cell_jacobian_base.json", "results_arm_cell_jacobian.json")


@renderer
def arm_cell_pose_factors() -> str:
    """The same before (2825e67) and with the calibration's pose differences recomputing one factor (5033acb)."""
    return arm_cell_commits("results_arm_cell_factors_base.json", "results_arm_cell_factors.json")


def arm_cell_commits(before: str, after: str) -> str:
    import arm_cell

    return block((before, after), arm_cell.commits_table(load(before), load(after)))


@renderer
def arm_cell_axis() -> str:
    """Where the 6-view hand-eye error lies: along the camera's optical axis (123ad66's runs, rescored)."""
    import arm_cell

    return block(("results_arm_cell_axis.json",), arm_cell.axis_table(load("results_arm_cell_axis.json")))


@renderer
def arm_cell_probe_centre() -> str:
    """The probe centre's error before (a07c7cd: the hull's centroid) and after (393642d: the frontier points)."""
    import arm_cell

    before, after = "results_arm_cell_frontier_base.json", "results_arm_cell_frontier.json"
    return block((before, after), arm_cell.probe_centre_table(load(before), load(after)))


@renderer
def stream_coverage() -> str:
    """Generator sweeps in stream mode, keyframe replacement off and on: span of the sweep, errors, seconds."""
    import stream_coverage as coverage

    return block(("results_stream_coverage.json",), coverage.markdown_table(load("results_stream_coverage.json")))


def latency_table(name: str) -> str:
    import latency

    body = latency.report(load(name)).split("\n", 2)[2]  # its own first line is replaced by source()
    return block((name,), body)


# -- where a replay's time goes ---------------------------------------------------------------------------------------

PROFILE_ROWS = (
    ("feature matching, all (`Matcher.match`)", "matching.py:291(match)"),
    ("- one quarter turn matched (`_match_turned`)", "matching.py:323(_match_turned)"),
    ("- ALIKED extraction", "aliked.py:753(forward)"),
    ("- LightGlue", "lightglue.py:486(forward)"),
    ("registration of a view (`_register`)", "pipeline.py:411(_register)"),
    ("refinement (`refine`)", "pipeline.py:542(refine)"),
    ("- full-image matches of the posed pairs (`_scene_pairs`)", "pipeline.py:350(_scene_pairs)"),
    ("probe ray casting", "raycast.py:26(raycast_surface)"),
    ("probe renders (`render`)", "pipeline.py:596(render)"),
    ("results folder (`write_session_results`)", "results_writer.py:53(write_session_results)"),
)


@renderer
def profile_replay() -> str:
    text = (RESULTS / "results_profile_replay.txt").read_text()
    header = text.splitlines()[0].lstrip("# ")
    rows = []
    for label, func in PROFILE_ROWS:
        line = next(ln for ln in text.splitlines() if ln.rstrip().endswith(func))
        ncalls, _tot, _per, cum = line.split()[:4]
        rows.append([label, ncalls, cum])
    return (f"`results_profile_replay.txt`: {header}\n\n"
            + table(["what (worker thread)", "calls", "cumulative s"], rows))


# -- COLMAP -----------------------------------------------------------------------------------------------------------

@renderer
def colmap() -> str:
    data, ours = load("results_colmap.json"), by_bag(load("results_poses.json")["rows"])
    cells: dict[str, dict[str, dict]] = {}
    for r in data["rows"]:
        cells.setdefault(short(r["bag"]), {})[r["features"]] = r
    rows = []
    for bag, c in cells.items():
        sift, our = c.get("sift"), c.get("ours")
        o = ours.get(bag)
        views = (sift or our)["views"]
        sift_cell = "–" if sift is None else f"{sift['registered']} / {f(sift['umeyama_rot_deg'])}"
        our_cell = "–" if our is None else (
            f"{our['registered']} / {f(our['umeyama_rot_deg'])} / {f(our['umeyama_trans_x100'])} / {f(our['wall_s'], 1)}")
        o_cell = "–" if o is None else f"{o['registered']} / {f(o['final_umeyama_rot_deg'])}"
        rows.append([bag, views, sift_cell, our_cell, o_cell])
    return block(("results_colmap.json", "results_poses.json"), table(
        ["bag", "views", "COLMAP SIFT: registered / rot um",
         "COLMAP + our matches: registered / rot um / trans um / wall s",
         "ours (`results_poses.json`): registered / rot um"], rows))


# -- scene branch -----------------------------------------------------------------------------------------------------

def held_out(nv: dict) -> tuple[str, str]:
    w, wo = nv.get("with_refinement") or {}, nv["without_refinement"]
    return (f"{f(wo['psnr'])} / {f(w.get('psnr'))}", f"{f(wo['ssim'], 3)} / {f(w.get('ssim'), 3)}")


def scene_row(run: dict, poses: str, previous: dict | None) -> list[str]:
    s = run.get("scene", run)
    nv = s["novel_view"]
    psnr, ssim = held_out(nv)
    prev = "–"
    if previous is not None:
        p = previous.get("scene", previous)
        pw = p["novel_view"]["with_refinement"]
        prev = (f"{f(p['novel_view']['without_refinement']['psnr'])} / {f(pw['psnr'])}, {f(pw['ssim'], 3)} "
                f"({p['train_steps']} steps, {f(p['train_wall_s'], 0)} s)")
    mf = nv["model_free_baselines"]
    res = "x".join(str(v) for v in s["resolution"])
    return [run.get("bag", "dtu_scan37_3view.mcap"), poses, res, f"{s['train_steps']} ({f(s['train_wall_s'], 0)} s)",
            " / ".join(f(v, 1) for v in s["train_view_psnr"]), psnr, ssim, prev,
            f"{f(mf['mean_colour_psnr'])} / {f(mf['nearest_view_psnr'])}"]


def replay_poses(run: dict) -> str:
    err = run["scene"].get("pose_error")
    if run["scene"].get("poses_refined") and err:
        return (f"estimated, poses refined: {f(err['before_scene']['rot_deg'])} -> {f(err['after_scene']['rot_deg'])}"
                f" deg / {f(err['before_scene']['trans_x100'])} -> {f(err['after_scene']['trans_x100'])}")
    u = run["pose_errors"]["umeyama"]
    return f"estimated ({f(u['mean_rot_deg'])} deg / {f(u['mean_trans_x100'])}), poses held"


@renderer
def scene() -> str:
    gt, replay = load("results_scene.json"), load("results_scene_replay.json")
    before = by_bag(gt["before"]["runs"])
    rows = [scene_row(r, "ground truth", before.get(short(r["bag"]))) for r in gt["runs"]]
    for run in (replay, replay["budget_300s"], replay["with_scene_refine_poses"]):
        rows.append(scene_row(run, f"{replay_poses(run)}; `{run['command'].split(' --out DIR ')[1]}`",
                              run.get("before")))
    return block(("results_scene.json", "results_scene_replay.json"), table(
        ["bag", "poses", "res.", "steps (train s)", "keyframe PSNR", "held-out PSNR without / with test-time refinement",
         "SSIM without / with", "the file's `before` (PSNR without / with, SSIM with)",
         "model-free: mean colour / nearest training image"], rows))


@renderer
def scene_finer_colour() -> str:
    rows = [scene_row(r, "ground truth", None)[:7] + [f(r["ms_per_step"], 0)]
            for r in load("results_scene_finer_colour.json")["runs"]]
    return block(("results_scene_finer_colour.json",), table(
        ["bag", "poses", "res.", "steps (train s)", "keyframe PSNR", "held-out PSNR without / with", "SSIM without / with",
         "ms per step"], rows))


@renderer
def scene_step_cost() -> str:
    data = load("results_scene_step_cost.json")
    rows = [[k, f(v["ms_per_step"], 0)] for k, v in data["variants"].items()]
    return block(("results_scene_step_cost.json",), table(["variant", "ms per step"], rows))


@renderer
def probe_depth() -> str:
    rows = []
    for r in load("results_probe_depth.json")["runs"]:
        cells = [r["bag"], r["with_probe_depth"]["priors"].rsplit("probe depth added on ", 1)[1]]
        for k in ("without", "with_probe_depth"):
            h = r[k]["held_out"]
            cells.append(f"{f(h['without_refinement']['psnr'])} / {f(h['with_refinement']['psnr'])}, "
                         f"{f(h['with_refinement']['ssim'], 3)}")
        rows.append(cells)
    return block(("results_probe_depth.json",), table(
        ["bag", "probe depth added on", "without the prior", "with the prior"], rows))


def joint_cell(mode: dict, before: dict | None) -> str:
    h, e = mode["held_out"], mode["pose_error"]
    pose = "poses held" if e is None else (
        f"{f(e['before_scene']['rot_deg'])} -> {f(e['after_scene']['rot_deg'])} / "
        f"{f(e['before_scene']['trans_x100'])} -> {f(e['after_scene']['trans_x100'])}")
    cell = f"{pose}; {f(h['without_refinement']['psnr'])} / {f(h['with_refinement']['psnr'])}, " \
           f"{f(h['with_refinement']['ssim'], 3)}"
    if before is not None:
        be, bh = before["pose_error"], before["held_out"]
        prev = f"{f(bh['without_refinement']['psnr'])} / {f(bh['with_refinement']['psnr'])}" if be is None else (
            f"-> {f(be['after_scene']['rot_deg'])} / {f(be['after_scene']['trans_x100'])}")
        cell += f" (`before`: {prev})"
    return cell


@renderer
def joint() -> str:
    data = load("results_joint.json")
    before = by_bag(data["before"]["runs"])
    rows = []
    for r in data["runs"]:
        b = before.get(short(r["bag"]), {})
        rows.append([r["bag"]] + [joint_cell(r[m], b.get(m)) for m in ("fixed", "scene_refine", "joint")])
    extra = []
    for name in ("results_joint_warmup.json", "results_joint_weight01.json"):
        for r in load(name)["runs"]:
            extra.append([f"`{name}` {r['bag']}", f"warm-up {r['object_warmup_steps']}, weight {r['object_weight']}",
                          joint_cell(r["joint"], None)])
    return block(("results_joint.json", "results_joint_warmup.json", "results_joint_weight01.json"),
                 table(["bag", "poses held (default)", "refined by the scene's losses (`--scene-refine-poses`)",
                        "joint, L = L_Obj + L_Sce (`--scene-joint`)"], rows) + "\n\n"
                 + table(["run", "variant", "joint"], extra))


def ablation_rows(rows: list[dict]) -> dict[tuple[str, str], dict]:
    return {(short(r["bag"]), r["variant"]): r for r in rows}


@renderer
def scene_ablation() -> str:
    data = load("results_scene_ablation.json")
    before = ablation_rows(data["before"]["rows"])
    rows = []
    for r in data["rows"]:
        b = before.get((short(r["bag"]), r["variant"]))
        rows.append([r["variant"], f(r["psnr"]), f(r["ssim"], 3), f(r["train_s"], 0),
                     "–" if b is None else f"{f(b['psnr'])} / {f(b['ssim'], 3)}"])
    return block(("results_scene_ablation.json",), table(
        ["variant", "held-out PSNR", "SSIM", "train s", "the file's `before` (PSNR / SSIM)"], rows))


def two_bag_table(first: str, cells: dict[str, dict[str, str]]) -> str:
    bags = sorted({b for c in cells.values() for b in c})
    return table([first] + bags, [[v] + [c.get(b, "–") for b in bags] for v, c in cells.items()])


@renderer
def scene_sweeps() -> str:
    data = load("results_scene_sweeps.json")
    cells: dict[str, dict[str, str]] = {}
    for group in ("runs", "before"):
        runs = data["runs"] if group == "runs" else data["before"]["runs"]
        for run in runs:
            for r in run["output"]["rows"]:
                text = f"{f(r['psnr'])} / {f(r['ssim'], 3)}"
                cell = cells.setdefault(r["variant"], {})
                b = short(r["bag"])
                cell[b] = text if group == "runs" else (cell[b] + f" (`before`: {text})" if b in cell else
                                                        f"`before`: {text}")
    return block(("results_scene_sweeps.json",), two_bag_table("variant", cells))


@renderer
def scene_session8() -> str:
    cells: dict[str, dict[str, str]] = {}
    for r in load("results_scene_session8.json")["rows"]:
        cells.setdefault(f"{r['variant']} ({r['code']})", {})[short(r["bag"])] = f"{f(r['psnr'])} / {f(r['ssim'], 3)}"
    return block(("results_scene_session8.json",), two_bag_table("variant (code)", cells))


def output_cells(output: dict) -> list[tuple[str, str]]:
    """(bag, "PSNR / SSIM" or "PSNR without / with, SSIM with") for one script output of a development-runs file."""
    if "rows" in output:
        seed = f", seed {output['seed']}" if output.get("seed") not in (None, 0) else ""
        return [(short(r["bag"]), f"{f(r['psnr'])} / {f(r['ssim'], 3)}{seed}") for r in output["rows"]]
    out = []
    for r in output["runs"]:
        nv = r["novel_view"]
        w = nv.get("with_refinement")
        if nv.get("test_time_steps", 1) and w and w["psnr"] != nv["without_refinement"]["psnr"]:
            out.append((short(r["bag"]), f"{f(nv['without_refinement']['psnr'])} / {f(w['psnr'])}, {f(w['ssim'], 3)}"))
        else:
            out.append((short(r["bag"]), f"{f(nv['without_refinement']['psnr'])} / {f(nv['without_refinement']['ssim'], 3)}"))
    return out


def development_runs(name: str) -> str:
    rows = []
    for run in load(name)["runs"]:
        outputs = run.get("outputs") or [run["output"]]
        cells = "; ".join(f"{b}: {c}" for o in outputs for b, c in output_cells(o))
        label = run["what"] + (f" ({run['code']})" if run.get("code") else "")
        rows.append([label, cells])
    return block((name,), table(["run (code)", "held-out PSNR / SSIM (full resolution: PSNR without / with, SSIM)"],
                                rows))


@renderer
def sweep_range_planes() -> str:
    rows = []
    for r in load("results_sweep_range_planes.json")["rows"]:
        normals = ", ".join("(" + ", ".join(f"{c:.2f}" for c in n) + ")" for n in r["plane_normals"])
        rows.append([r["downscale"], "x".join(map(str, r["resolution"])), f"{r['z_range'][0]}-{r['z_range'][1]}",
                     r["hypotheses"], f(r["px_per_step"]), normals or "none",
                     ", ".join(f"{100 * p:.0f} %" for p in r["pixels_with_depth"])])
    return block(("results_sweep_range_planes.json",), table(
        ["downscale", "resolution", "depth range", "hypotheses", "px per step", "plane normals found",
         "pixels with a depth"], rows))


@renderer
def scene_depth_validity() -> str:
    def pct(v) -> str:
        return "–" if v is None else f"{100 * v:.0f} %"

    def cells(views: list[dict]) -> list[str]:
        med = lambda key, sub: statistics.median([v[key][sub] for v in views if v[key][sub] is not None])  # noqa: E731
        return [pct(statistics.median([v["valid_fraction"] for v in views])),
                pct(med("all_pixels", "median_rel")), pct(med("valid_pixels", "median_rel")),
                pct(med("all_pixels", "within_10pct")), pct(med("valid_pixels", "within_10pct"))]

    data = load("results_scene_depth_validity.json")
    rows = []
    for run in data["captures"]:
        for role, label in (("train", "keyframes"), ("eval", "held-out")):
            views = [v for v in run["views"] if v["role"] == role]
            rows.append([run["seed"], run["probe_kind"], f"{label} ({len(views)})", *cells(views)])
    for role, label in (("train", "keyframes"), ("eval", "held-out")):
        views = [v for run in data["captures"] for v in run["views"] if v["role"] == role]
        rows.append(["all", "", f"**{label} ({len(views)})**", *cells(views)])
    return block(("results_scene_depth_validity.json",), table(
        ["seed", "probe", "views", "valid pixels", "median error, all pixels", "median error, valid pixels",
         "within 10 %, all", "within 10 %, valid"], rows))


# -- blocks that differ only by their results file ---------------------------------------------------------------

for _name, _files in (("poses-replay-before-after", ("results_poses_replay_777482f.json", "results_poses_replay.json")),
                      ("poses-expected-turns", ("results_poses_replay.json", "results_poses_expected_turns.json"))):
    RENDERERS[_name] = functools.partial(poses_before_after, *_files)

def _trust_report(name: str) -> str:
    return trust_report.report(RESULTS / name)


def _trust_compare(before: str, after: str) -> str:
    return trust_report.compare(RESULTS / before, RESULTS / after)


for _name, _files in (("trust-dev", ("results_trust_dev.json",)),
                      ("trust-heldback", ("results_trust_heldback.json",)),
                      ("trust-heldback2", ("results_trust_heldback2.json",)),
                      ("trust-dev2", ("results_trust_dev2.json",)),
                      ("trust-heldback3", ("results_trust_heldback3.json",)),
                      ("trust-heldback4", ("results_trust_heldback4.json",)),
                      ("trust-heldback5", ("results_trust_heldback5.json",)),
                      ("trust-heldback6", ("results_trust_heldback6.json",)),
                      ("trust-dev3", ("results_trust_dev3.json",))):
    RENDERERS[_name] = functools.partial(_trust_report, *_files)

for _name, _files in (("trust-dev-change", ("results_trust_dev_994300f.json", "results_trust_dev.json")),
                      ("trust-heldback-change", ("results_trust_heldback_994300f.json", "results_trust_heldback.json")),
                      ("trust-heldback6-change", ("results_trust_heldback6_0a32920.json", "results_trust_heldback6.json")),
                      # seeds 1020-1039 without the ray-to-probe hinge (bundle_adjust.ray_weight=0), not adopted
                      ("trust-no-hinge", ("results_trust_dev2.json", "results_trust_dev2_nohinge.json"))):
    RENDERERS[_name] = functools.partial(_trust_compare, *_files)

for _name, _table, _file in (("arm-cell-bags", arm_cell_table, "results_arm_cell.json"),
                             ("arm-cell-unseen", arm_cell_table, "results_arm_cell_unseen.json"),
                             ("arm-cell-speed", arm_cell_table, "results_arm_cell_speed.json"),
                             ("arm-cell-7ea655b", arm_cell_table, "results_arm_cell_7ea655b.json"),
                             ("arm-cell-sweep", arm_cell_table, "results_arm_cell_sweep.json"),
                             ("arm-cell-sweep-e40985b", arm_cell_table, "results_arm_cell_sweep_e40985b.json"),
                             ("arm-cell-sweep-coverage", arm_cell_table, "results_arm_cell_sweep_coverage.json"),
                             ("arm-cell-frontier", arm_cell_table, "results_arm_cell_frontier.json"),
                             ("latency-replay", latency_table, "results_latency.json"),
                             ("latency-dds", latency_table, "results_latency_dds.json"),
                             ("latency-paths", latency_table, "results_latency_paths.json"),
                             ("latency-turns-jacobian", latency_table, "results_latency_turns_jacobian.json"),
                             ("latency-coarse-turns", latency_table, "results_latency_coarse.json"),
                             ("latency-coarse-turns-box", latency_table, "results_latency_coarse_box.json"),
                             ("latency-dtu6", latency_table, "results_latency_dtu6.json"),
                             ("latency-6view", latency_table, "results_latency_6view.json"),
                             ("scene-session7", development_runs, "results_scene_session7.json"),
                             ("scene-session11", development_runs, "results_scene_session11.json")):
    RENDERERS[_name] = functools.partial(_table, _file)


# -- command line ----------------------------------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 naming the blocks that differ")
    ap.add_argument("--doc", type=Path, default=DOC)
    args = ap.parse_args(argv)
    text = args.doc.read_text()
    new, changed = render_text(text, RENDERERS)
    if args.check:
        if changed:
            print(f"{args.doc.name}: out of step with the results files: {', '.join(changed)} "
                  f"(run benchmarks/render_benchmarks.py)", file=sys.stderr)
            return 1
        return 0
    if new != text:
        args.doc.write_text(new)
    print(f"rendered {len(BLOCK.findall(text))} blocks, {len(changed)} changed: {', '.join(changed) or 'none'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
