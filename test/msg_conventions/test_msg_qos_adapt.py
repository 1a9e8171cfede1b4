"""QoS adaptation to the discovered publishers (rosbag2's rule), as plain decisions without rclpy."""
from __future__ import annotations

from msg_conventions import qos
from msg_conventions.qos import OfferedQos

RELIABLE = OfferedQos("reliable", "volatile")
BEST_EFFORT = OfferedQos("best_effort", "volatile")
LATCHED = OfferedQos("reliable", "transient_local")


def test_reliable_only_when_every_publisher_is_reliable():
    assert qos.adapted_reliability([]) is None  # none discovered yet: wait
    assert qos.adapted_reliability([RELIABLE, LATCHED]) == "reliable"
    assert qos.adapted_reliability([RELIABLE, BEST_EFFORT]) == "best_effort"
    assert qos.adapted_reliability([OfferedQos("unknown", "volatile")]) == "best_effort"  # matches anything


def test_adapted_stream_keeps_the_sensor_data_depth_and_stays_volatile():
    assert qos.adapted_stream([]) is None
    spec = qos.adapted_stream([LATCHED])
    assert (spec.reliability, spec.durability, spec.depth) == ("reliable", "volatile", qos.SENSOR_DATA.depth)
    assert qos.adapted_stream([BEST_EFFORT]) == qos.SENSOR_DATA


def test_latched_adopted_once_a_transient_local_publisher_shows_up():
    assert qos.adopted_latched([]) is None and qos.adopted_latched([RELIABLE]) is None
    assert qos.adopted_latched([RELIABLE, LATCHED]) == qos.LATCHED


def test_offered_profiles_described_for_a_warning():
    assert qos.describe_offered([]) == "no publisher discovered"
    assert qos.describe_offered([BEST_EFFORT]) == "1 publisher offers best_effort/volatile"
    assert qos.describe_offered([RELIABLE, LATCHED]) == "2 publishers offer reliable/volatile, reliable/transient_local"
