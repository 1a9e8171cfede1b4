"""The arm cell's files in the results folder (CONTRACT.md section 3) and its metrics.json section.

hand_eye.json and poses_base_tum.txt as the contract fixes them; hand_eye_easy_handeye2.yaml in the layout
easy_handeye2 loads (its `parameters` and `transformation` keys), so an existing cell can use the result;
probe_mesh_base.ply, the probe mesh in the base frame, in metres.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import yaml

from msg_conventions.tum import format_tum
from poseprobe_ros.core.arm import ArmCalibration
from poseprobe_ros.core.geometry.quaternion import matrix_to_pose
from poseprobe_ros.core.types import Stamp
from poseprobe_ros.results import add_metrics_section, atomic_write, write_mesh_ply

ARM_SECTION = "arm_cell"


def easy_handeye2_dict(calibration: ArmCalibration, flange_frame: str, camera_frame: str, probe_frame: str) -> dict:
    """The eye-in-hand calibration as easy_handeye2 stores it: flange -> camera optical frame."""
    t, q = matrix_to_pose(calibration.X)
    return {
        "parameters": {"namespace": "poseprobe_ros/", "eye_on_hand": True, "robot_base_frame": calibration.base_frame,
                       "robot_effector_frame": flange_frame, "tracking_base_frame": camera_frame,
                       "tracking_marker_frame": probe_frame, "freehand_robot_movement": True},
        "transformation": {"x": float(t[0]), "y": float(t[1]), "z": float(t[2]),
                           "qx": float(q[0]), "qy": float(q[1]), "qz": float(q[2]), "qw": float(q[3])},
    }


def write_arm_results(directory: Path, calibration: ArmCalibration | None, stamps: list[Stamp], flange_frame: str,
                      camera_frame: str, probe_frame: str, mesh: tuple[np.ndarray, np.ndarray] | None,
                      total_s: float | None = None) -> None:
    """The arm cell's files and section; a refusal writes only the section (with its reason). `total_s`: the
    session's seconds in every recalibration (the stage time), else this calibration's."""
    if calibration is None:
        return
    directory = Path(directory)
    section = {"ok": calibration.ok, "reason": calibration.reason,
               "views": {stamps[k].to_tum(): s for k, s in sorted(calibration.source.items()) if k < len(stamps)}}
    if calibration.ok:
        hand_eye = calibration.hand_eye_json()
        hand_eye["views"] = section["views"]
        atomic_write(directory / "hand_eye.json", lambda p: p.write_text(json.dumps(hand_eye, indent=1) + "\n"))
        entries = [(stamps[k], T) for k, T in sorted(calibration.T_base_camera.items()) if k < len(stamps)]
        atomic_write(directory / "poses_base_tum.txt", lambda p: p.write_text(format_tum(entries)))
        easy = yaml.safe_dump(easy_handeye2_dict(calibration, flange_frame, camera_frame, probe_frame), sort_keys=False)
        atomic_write(directory / "hand_eye_easy_handeye2.yaml", lambda p: p.write_text(easy))
        if mesh is not None:
            verts = np.asarray(mesh[0], np.float64) * calibration.scale @ calibration.Z[:3, :3].T + calibration.Z[:3, 3]
            write_mesh_ply(directory / "probe_mesh_base.ply", verts, mesh[1])
        section.update({k: v for k, v in hand_eye.items() if k != "views"})
    section["calibration_s"] = calibration.wall_s
    add_metrics_section(directory / "metrics.json", ARM_SECTION, section,
                        stage_s=calibration.wall_s if total_s is None else total_s)
