"""One exception root for the whole project, a subclass per stage."""
from __future__ import annotations


class PoseProbeError(Exception):
    """Root of every error poseprobe_ros raises on purpose (bad input, failed stage)."""


class MessageConversionError(PoseProbeError):
    """A ROS message could not be converted (bad encoding, inconsistent size, bad values)."""


class BagError(PoseProbeError):
    """A capture bag is missing, unreadable, truncated or violates the contract."""


class RegistrationError(PoseProbeError):
    """A view could not be registered (probe not visible, too few matches, PnP failed)."""


class ConfigError(PoseProbeError):
    """A configuration value or node parameter is out of range."""
