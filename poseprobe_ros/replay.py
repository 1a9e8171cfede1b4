"""`replay_bag BAG --out DIR`: the node's anytime session driven from a capture bag, no DDS involved.

The bag's image, probe_mask and camera_info messages go, in log-time order, into
the same ProbeSession (pairing, keyframe buffer, worker) and the same publishing
layer as the node; every published message is recorded into DIR/output.mcap, and
the results folder (docs/results_folder.md) is written at the end. Ground truth is
read only after estimation and goes only to the evaluation.
"""
from __future__ import annotations

import argparse
import os
import sys
import threading
import time
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from msg_conventions.topics import CaptureTopics
from poseprobe_ros.bagio import BagWriter, read_capture_bag, read_raw_bag
from poseprobe_ros.config_tree import Leaf, describe, find, leaves, parse_assignment, set_leaf
from poseprobe_ros.bagio.source import message_decoder
from poseprobe_ros.core.errors import BagError, ConfigError, MessageConversionError, PoseProbeError, RegistrationError
from poseprobe_ros.core.init.trust import TrustConfig
from poseprobe_ros.pairing import InputProblem, ProblemKind
from poseprobe_ros.publishing import OUTPUT_TOPICS, MessageOutputs, resolve_topic
from poseprobe_ros.session import ProbeSession, SessionConfig, SessionState
from poseprobe_ros.session.config import KEYFRAME_MODES

NODE_NAME = "probe_node"
# Problems a replay tolerates in stream mode: the stream keyframe selection skips such frames.
_STREAM_TOLERATED = {ProblemKind.PROBE_NOT_VISIBLE, ProblemKind.EMPTY_MASK}


_SCENE = {"scene": True}  # an option that reaches the session only with a scene budget


@dataclass
class ReplayOptions:
    """Flags of `replay_bag` (defaults = the node's parameters); "leaf" metadata names the setting a flag sets."""

    rate: float | None = field(default=None, metadata={"above": 0.0})
    """None: as fast as the worker takes frames (no drops); R > 0: R x the recorded rate, dropping like the node."""
    keyframe_mode: str = field(default="auto", metadata={"choices": ("auto", *KEYFRAME_MODES)})
    """'views', 'stream', or 'auto': views when the bag has at most max_keyframes images, else stream."""
    max_refine_steps: int = field(default=30, metadata={"leaf": "max_refine_steps"})
    """Refinement steps after the last keyframe."""
    max_keyframes: int = field(default=6, metadata={"leaf": "selection.max_keyframes"})
    """Keyframes kept at most."""
    device: str = field(default="cpu", metadata={"leaf": "device"})
    """'cpu' or 'cuda'."""
    accept_confidence: float = field(default=TrustConfig.accept_confidence, metadata={"leaf": "accept_confidence"})
    """A view is reported registered only at this confidence or above (core/init/trust.py)."""
    render_scale: float = field(default=1.0, metadata={"leaf": "save_render_scale"})
    """renders/ at this fraction of each view's resolution."""
    progress: bool = True
    """tqdm progress bars on the terminal."""
    scene_budget_s: float = field(default=0.0, metadata={"leaf": "scene_budget_s", "range": (0.0, None), **_SCENE})
    """> 0: after the poses, train the scene branch for this many seconds on the registered keyframes;
    renders/ then holds the scene model's renders and metrics.json a "scene" section (PSNR/SSIM on
    held-out views when the bag has them). 0: probe renders only."""
    scene_downscale: int = field(default=1, metadata={"leaf": "scene_downscale", **_SCENE})
    """The scene stage trains and renders at 1/N of the keyframes' resolution."""
    scene_refine_poses: bool = field(default=False, metadata={"leaf": "scene_refine_poses", **_SCENE})
    """Refine the keyframe poses with the scene model's losses (off by default, BENCHMARKS.md: on DTU it did not
    improve the pipeline's poses measurably and, with the grid pyramid, worsened their translation).
    `scene_joint` refines them too (with both branches' losses) and takes precedence."""
    scene_probe_depth: bool = field(default=False, metadata={"leaf": "scene_probe_depth", **_SCENE})
    """Give the scene stage the probe's depth maps (the pipeline's probe shape seen from each keyframe) as a
    dense depth prior on the probe mask (`stage.fit_scene(probe_depths=...)`; off by default, BENCHMARKS.md)."""
    scene_joint: bool = field(default=False, metadata={"leaf": "scene_joint", **_SCENE})
    """Train the paper's learned object branch (SDF probe, built on the pipeline's poses, extents and probe
    matches) jointly with the scene: L = lambda L_Obj + L_Sce on shared poses (`core/scene/joint.py`;
    off by default, BENCHMARKS.md)."""
    probe_size: float | tuple[float, float, float] | None = field(default=None, metadata={"leaf": "pipeline.probe_size",
                                                                                              "metavar": "SIDE|X,Y,Z"})
    """The probe's size in metres: a cube's side or a box's 'x,y,z' (default: unknown, outputs in probe units)."""
    overrides: tuple[str, ...] = field(default=(), metadata={"flag": False})
    """`--set key.path=value` assignments to any setting of the tree, applied last (they win over the flags)."""


class _BagSink:
    """emit() target recording every published message into output.mcap (thread-safe)."""

    def __init__(self, writer: BagWriter) -> None:
        self.writer = writer
        self.counts: dict[str, int] = {}
        self._lock = threading.Lock()

    def __call__(self, key: str, plain: dict) -> None:
        spec = OUTPUT_TOPICS[key]
        topic = resolve_topic(spec.name, NODE_NAME)
        with self._lock:
            self.writer.write(topic, spec.msgtype, plain, time.time_ns(), qos=spec.qos)
            self.counts[topic] = self.counts.get(topic, 0) + 1


def _choose_mode(options: ReplayOptions, n_images: int) -> str:
    if options.keyframe_mode != "auto":
        return options.keyframe_mode
    return "views" if n_images <= options.max_keyframes else "stream"


def replay(bag_path: str | os.PathLike, out_dir: str | os.PathLike, options: ReplayOptions | None = None,
           topics: CaptureTopics | None = None) -> Path:
    """Run the session on a bag and write DIR/{poses_tum.txt, metrics.json, probe_mesh.ply, renders/, output.mcap}.

    Raises:
        PoseProbeError (BagError, MessageConversionError, RegistrationError, ConfigError): one-line message
        naming topic, stamp and expectation.
    """
    options = options or ReplayOptions()
    topics = topics or CaptureTopics()
    if options.rate is not None and options.rate <= 0:
        raise ConfigError(f"--rate: {options.rate}, expected > 0")
    session_config(options, "stream")  # a bad setting fails before the bag is read
    raw = read_raw_bag(bag_path)
    decode = message_decoder(raw)
    inputs = [m for m in raw.messages if m.topic in (topics.image, topics.probe_mask, topics.camera_info,
                                                     topics.arm_pose)]
    n_images = sum(1 for m in inputs if m.topic == topics.image)
    damage = raw.damage_report()
    if n_images == 0:
        lost = f"; the file is damaged: {'; '.join(raw.damage)}" if damage else ""
        raise BagError(f"{bag_path}: no messages on {topics.image} (expected sensor_msgs/msg/Image training views){lost}")
    if damage is not None:
        print("\n".join(damage.lines()), file=sys.stderr, flush=True)
    config = session_config(options, _choose_mode(options, n_images))
    mode = config.keyframe_mode
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    problems: list[InputProblem] = []

    def on_problem(problem: InputProblem) -> None:
        if problem.kind == ProblemKind.BAD_ARM_POSE:  # that arm pose is left out and said; nothing else is lost
            print(f"replay_bag: {problem.line()}", file=sys.stderr, flush=True)
        elif not (mode == "stream" and problem.kind in _STREAM_TOLERATED):
            problems.append(problem)

    log_lines: list[str] = []

    def log(level: str, text: str) -> None:
        if level != "info":
            log_lines.append(text.splitlines()[0])

    with BagWriter(out / "output.mcap") as writer:
        sink = _BagSink(writer)
        outputs = MessageOutputs(sink, probe_frame=config.probe_frame, node_name=NODE_NAME)
        session = ProbeSession(
            config, outputs, log=log, topics=(topics.image, topics.probe_mask, topics.camera_info),
            on_problem=on_problem, arm_topic=topics.arm_pose,
        )
        session.start()
        try:
            _feed(session, inputs, decode, topics, options, problems)
            last_ns = inputs[-1].log_time_ns if inputs else 0
            session.flush(last_ns + 3_600 * 10**9)
            if problems:
                raise _input_error(problems[0])
            _settle(session, options)
            status = session.status()
            if status.state == SessionState.ERROR.value:
                raise PoseProbeError(f"estimation failed: {status.last_error}")
            if status.registered > 0 and options.scene_budget_s > 0:  # the node's ~/train_scene: the same scene
                session.request_train_scene().result()                 # worker, function and metrics
            if status.keyframes > 0:  # a refusal is an answer too: every view's reason is saved
                ground_truth = read_capture_bag(bag_path, topics).ground_truth  # only now, only for evaluation
                session.request_save(out, ground_truth=ground_truth).result()
                if damage is not None:
                    _add_damage_section(out, damage, topics)
            if status.registered == 0:
                why = status.last_rejection or status.last_problem or "no frame passed keyframe selection"
                saved = f"; every view's reason is in {out / 'metrics.json'}" if status.keyframes > 0 else ""
                raise RegistrationError(f"{bag_path}: no keyframe could be registered ({why}){saved}")
        finally:
            session.stop(60.0)
    return out


def session_config(options: ReplayOptions, mode: str) -> SessionConfig:
    """The session's settings for a replay: the flags' leaves (scene ones with a budget), then every --set."""
    config = SessionConfig(keyframe_mode=mode, block_when_full=options.rate is None, render_period_s=30.0,
                           mesh_period_s=60.0)
    for leaf in leaves(ReplayOptions):
        target = leaf.meta.get("leaf")
        if target and (options.scene_budget_s > 0 or not leaf.meta.get("scene")):
            config = set_leaf(config, target, getattr(options, leaf.name))
    for assignment in options.overrides:
        config = set_leaf(config, *parse_assignment(assignment))
    config.validate()
    return config


def _add_damage_section(out: Path, damage, topics: CaptureTopics) -> None:
    """metrics.json gains "bag_damage": what the damaged bag lost, and how many views it was meant to hold."""
    from poseprobe_ros.results import add_metrics_section

    add_metrics_section(out / "metrics.json", "bag_damage",
                        {**damage.to_dict(), "views_expected": damage.expected_count(topics.image)})


def _input_error(problem: InputProblem) -> PoseProbeError:
    """The replay's one-line error for the first bad input it met."""
    return MessageConversionError(problem.line())


def _feed(session: ProbeSession, inputs, decode, topics: CaptureTopics, options: ReplayOptions, problems) -> None:
    offer = {
        topics.image: session.offer_image,
        topics.probe_mask: session.offer_mask,
        topics.camera_info: session.offer_camera_info,
        topics.arm_pose: session.offer_flange_pose,
    }
    bar = _bar(len(inputs), "messages", options.progress)
    t0_wall, t0_log = time.monotonic(), inputs[0].log_time_ns if inputs else 0
    try:
        for msg in inputs:
            if options.rate is not None:
                due = t0_wall + (msg.log_time_ns - t0_log) / 1e9 / options.rate
                time.sleep(max(0.0, due - time.monotonic()))
            try:
                decoded = decode(msg)
            except Exception as exc:  # a corrupt CDR payload is bad input, not a crash
                raise BagError(f"{msg.topic} @ log time {msg.log_time_ns} ns: cannot decode {msg.msgtype} ({exc})") from None
            offer[msg.topic](decoded, msg.log_time_ns)
            if problems:
                return
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()


def _settle(session: ProbeSession, options: ReplayOptions) -> None:
    budget = max(session.config.max_refine_steps, 0)
    bar = _bar(budget, "refine steps", options.progress) if budget else None
    try:
        while not session.wait_until_settled(timeout=0.5):
            if not session.worker_alive:
                raise PoseProbeError("the worker thread died")
            if bar is not None:
                bar.n = min(session.status().iteration, budget)
                bar.refresh()
    finally:
        if bar is not None:
            bar.n = min(session.status().iteration, budget)
            bar.close()


def _bar(total: int, unit: str, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    # disable=None: a bar on a terminal, nothing when stderr is a pipe or a file.
    return tqdm(total=total, unit=f" {unit}", file=sys.stderr, dynamic_ncols=True, leave=False, disable=None)


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (exit code 2), as replay_bag's other errors."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def option_leaves() -> list[Leaf]:
    """ReplayOptions' flags as leaves; a flag without constraints of its own takes those of the leaf it sets."""
    out = []
    for leaf in leaves(ReplayOptions):
        target = leaf.meta.get("leaf")
        if target and not {"range", "above", "choices"} & set(leaf.meta):
            inherited = {k: v for k, v in find(SessionConfig, target).meta.items() if k in ("range", "above", "choices")}
            leaf = dataclasses.replace(leaf, meta={**inherited, **leaf.meta})
        if leaf.meta.get("flag", True):
            out.append(leaf)
    return out


def _add_flag(parser: argparse.ArgumentParser, leaf: Leaf) -> None:
    """--name for a leaf (bools: --name when off by default, --no-name when on); help = its docstring."""
    name, text = leaf.name.replace("_", "-"), leaf.description.replace("%", "%%")
    if leaf.type is bool:
        parser.add_argument(f"--no-{name}" if leaf.default else f"--{name}", dest=leaf.name,
                            help=f"turn off: {text}" if leaf.default else text,
                            action="store_false" if leaf.default else "store_true")
        return

    def convert(value: str):
        try:
            return leaf.convert(value)
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    metavar = leaf.meta.get("metavar") or ("{" + ",".join(leaf.choices) + "}" if leaf.choices
                                           else leaf.type_name().split(" ")[0].upper())
    parser.add_argument(f"--{name}", dest=leaf.name, type=convert, default=leaf.default, metavar=metavar,
                        help=f"{text} (default: %(default)s)")


def build_parser() -> argparse.ArgumentParser:
    """replay_bag's flags, generated from ReplayOptions; --set for any leaf, all of them listed in --help."""
    p = _Parser(prog="replay_bag", description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                epilog="settings for --set PATH=VALUE (the node's parameters are among them):\n" + describe(SessionConfig))
    p.add_argument("bag", help="capture bag: an .mcap file or a rosbag2 directory")
    p.add_argument("--out", required=True, help="results folder to write")
    for leaf in option_leaves():
        _add_flag(p, leaf)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="PATH=VALUE",
                   help="set any setting listed below, e.g. --set selection.min_baseline_deg=10 (repeatable; wins)")
    return p


def options_from_args(args: argparse.Namespace) -> ReplayOptions:
    """ReplayOptions from parsed flags."""
    return ReplayOptions(**{leaf.name: getattr(args, leaf.name) for leaf in option_leaves()},
                         overrides=tuple(args.overrides))


def print_summary(out: Path) -> None:
    """What the run found, from the results it wrote: one line per view, then the pose errors."""
    import json

    metrics = json.loads((out / "metrics.json").read_text())
    registered, n_views, damage = metrics.get("n_registered", "?"), metrics.get("n_views", "?"), metrics.get("bag_damage")
    if damage is None:
        print(f"{registered} of {n_views} views registered")
    elif damage.get("views_expected") is None:
        print(f"{registered} of {n_views} views registered; the bag is damaged and how many views it held is unknown")
    else:
        expected = damage["views_expected"]
        print(f"{registered} of {expected} views registered ({n_views} read from the damaged bag)")
    for view in metrics.get("views", []):
        print(f"  {view.get('stamp', '?')}: {view.get('reason', '')}")
    errors = metrics.get("pose_errors") or {}
    for name in ("umeyama", "pair_anchored"):
        e = errors.get(name)
        if e:
            print(f"  {name:13s} mean rotation error {e['mean_rot_deg']:.2f} deg, translation x100 {e['mean_trans_x100']:.2f}")
    for line in (out / "poses_tum.txt").read_text().splitlines():
        print(f"  pose (TUM) {line}")
    arm = metrics.get("arm_cell")
    if arm:
        print(f"  arm cell: {arm['reason']}" + (f"; vision vs arm {arm['residual_rot_deg']:.2f} deg, "
                                                f"{arm['residual_trans_mm']:.1f} mm rms" if arm["ok"] else ""))
    scene = metrics.get("scene")
    if scene:
        nv = scene.get("novel_view")
        print(f"  scene model: {scene['train_steps']} steps in {scene['train_wall_s']:.0f} s, keyframe PSNR "
              + ", ".join(f"{p:.1f}" for p in scene["train_view_psnr"]))
        if nv:
            a, b = nv["without_refinement"], nv["with_refinement"]
            print(f"  held-out views: PSNR {a['psnr']:.2f} / {b['psnr']:.2f}, SSIM {a['ssim']:.3f} / {b['ssim']:.3f}"
                  " (without / with test-time pose refinement)")
        else:
            print(f"  held-out views: none scored ({scene.get('novel_view_reason')})")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point `replay_bag`: 0 on success; on bad input one line on stderr and exit code 2."""
    args = build_parser().parse_args(argv)
    options = options_from_args(args)
    try:
        out = replay(args.bag, args.out, options)
    except PoseProbeError as exc:
        print(f"replay_bag: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}", file=sys.stderr, flush=True)
        return 2
    print_summary(Path(out))
    print(f"replay_bag: results in {out}", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
