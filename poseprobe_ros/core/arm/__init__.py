"""The arm cell (no ROS): the flange-pose track, the hand-eye closed form and the joint refinement.

Unknowns, as in CONTRACT.md section 3: X = T_flange_camera (hand-eye), Z = T_base_probe and the
metric scale s (metres per probe unit); every keyframe's camera is T_base_flange_i @ X.
"""
from .track import ArmPose, FlangeTrack, FlangeTrackConfig
from .hand_eye import HandEyeStart, closed_form, motion_problem
from .calibrate import ArmCalibration, ArmCalibrationConfig, calibrate_arm_cell

__all__ = ["ArmPose", "FlangeTrack", "FlangeTrackConfig", "HandEyeStart", "closed_form", "motion_problem",
           "ArmCalibration", "ArmCalibrationConfig", "calibrate_arm_cell"]
