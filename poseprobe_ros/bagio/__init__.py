"""Capture bags in, result bags out: rosbag2-compatible MCAP reading and writing."""
from __future__ import annotations

from msg_conventions.topics import CaptureTopics

from .reader import read_capture_bag
from .source import BagMessage, DecodedMessage, bag_files, iter_bag_messages, iter_decoded_messages, read_raw_bag
from .writer import BagWriter

__all__ = [
    "BagMessage",
    "BagWriter",
    "CaptureTopics",
    "DecodedMessage",
    "bag_files",
    "iter_bag_messages",
    "iter_decoded_messages",
    "read_capture_bag",
    "read_raw_bag",
]
