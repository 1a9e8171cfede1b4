"""FlangeTrack: exact stamps, slerp interpolation, and the refusals (range, gaps, base-frame change, bad input)."""
import numpy as np
from scipy.spatial.transform import Rotation

from poseprobe_ros.core.arm import FlangeTrack, FlangeTrackConfig
from poseprobe_ros.core.arm.track import interpolate

MS = 1_000_000


def _pose(deg: float, x: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", deg, degrees=True).as_matrix()
    T[:3, 3] = [x, 0.0, 0.5]
    return T


def _stream(rate_hz: float = 100.0, n: int = 50, frame: str = "base_link") -> FlangeTrack:
    track = FlangeTrack()
    for k in range(n):
        assert track.add(int(k * 1e9 / rate_hz), frame, _pose(k * 1.0, k * 0.01)) is None
    return track


def test_exact_stamp_returns_that_pose():
    track = _stream()
    got = track.at(30 * 10 * MS)
    assert got.ok and got.how == "exact" and np.allclose(got.T_base_flange, _pose(30.0, 0.30))


def test_between_messages_slerp_and_linear():
    got = _stream().at(int(10.25 * 10 * MS))
    assert got.how == "interpolated"
    angle = Rotation.from_matrix(got.T_base_flange[:3, :3]).as_euler("xyz", degrees=True)[2]
    assert abs(angle - 10.25) < 1e-6 and abs(got.T_base_flange[0, 3] - 0.1025) < 1e-9


def test_interpolate_takes_the_short_way_and_ends_exactly():
    a, b = _pose(170.0, 0.0), _pose(-170.0, 1.0)
    mid = interpolate(a, b, 0.5)
    assert abs(abs(Rotation.from_matrix(mid[:3, :3]).as_euler("xyz", degrees=True)[2]) - 180.0) < 1e-6
    assert np.allclose(interpolate(a, b, 0.0), a) and np.allclose(interpolate(a, b, 1.0), b)


def test_outside_the_stream_is_refused_with_the_range():
    track = _stream()
    for stamp in (-5 * MS, 10**12):
        got = track.at(stamp)
        assert not got.ok and "outside the flange poses' range" in got.how


def test_a_gap_longer_than_the_limit_is_not_interpolated():
    track = _stream(n=20)
    assert track.add(int(0.5e9), "base_link", _pose(0.0, 0.0)) is None  # 310 ms after the last: a gap
    got = track.at(int(0.35e9))
    assert not got.ok and "gap" in got.how
    loose = FlangeTrack(FlangeTrackConfig(max_gap_s=1.0))
    for k in (0, 1, 5):
        loose.add(k * 100 * MS, "base_link", _pose(k, 0.0))
    assert loose.at(300 * MS).ok


def test_base_frame_change_and_bad_messages_are_refused():
    track = _stream(n=5)
    assert track.add(50 * MS, "world", _pose(0.0, 0.0)) is None
    got = track.at(45 * MS)
    assert not got.ok and "base frame changed" in got.how
    assert "older than the newest" in track.add(10 * MS, "base_link", _pose(0.0, 0.0))
    bad = _pose(0.0, 0.0)
    bad[0, 3] = np.nan
    assert "non-finite" in track.add(60 * MS, "base_link", bad)
    assert "frame_id" in track.add(70 * MS, "", _pose(0.0, 0.0))
    assert len(track) == 6  # nothing refused was stored, nothing else lost


def test_no_pose_at_all_says_so():
    assert FlangeTrack().at(0).how == "no flange pose received"
