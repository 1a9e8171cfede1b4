"""Damaged bags: what can be read is read, and the damage report says what was lost, per topic and chunk."""
from __future__ import annotations

import json
import os
import random
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from capture_bag_factory import CaptureSpec, write_capture_bag
from shared_paths import REPO, SHARED_BAGS
from poseprobe_ros.bagio import read_capture_bag, read_raw_bag
from poseprobe_ros.core.errors import BagError
from poseprobe_ros.replay import print_summary

BOX = SHARED_BAGS / "synth_box_3view.mcap"
if not BOX.exists():
    BOX = REPO / "bags" / "synth_can_3view.mcap"
IMG = "/camera/image_raw"


def clean_messages(path: Path) -> list[tuple[str, int, bytes]]:
    """(topic, log time, data) of every message, read by the mcap library."""
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]


def chunk_indexes(path: Path):
    with open(path, "rb") as f:
        return make_reader(f).get_summary().chunk_indexes


def check_read_subset(bag, clean) -> None:
    """Every message read is one of the bag's, byte for byte, and the report counts them right."""
    index = {(t, lt): d for t, lt, d in clean}
    for m in bag.messages:
        assert index[(m.topic, m.log_time_ns)] == m.data
    report = bag.damage_report()
    assert report is not None
    assert report.read == dict(Counter(m.topic for m in bag.messages))


def damaged_copy(tmp_path: Path, src: Path, edit) -> Path:
    data = bytearray(src.read_bytes())
    out = tmp_path / f"damaged_{src.name}"
    out.write_bytes(bytes(edit(data)))
    return out


@pytest.fixture(scope="module")
def box_clean():
    return clean_messages(BOX), read_capture_bag(BOX)


@pytest.mark.parametrize("keep", [0.3, 0.5, 0.9])
def test_truncated_box_reports_cut_and_unknown_totals(tmp_path, box_clean, keep):
    clean, good = box_clean
    path = damaged_copy(tmp_path, BOX, lambda d: d[: int(len(d) * keep)])
    bag = read_raw_bag(path)
    check_read_subset(bag, clean)
    report = bag.damage_report()
    assert not report.expected_known and report.lost(IMG) is None and report.expected_count(IMG) is None
    assert report.chunks_partial == 1 and report.bytes_missing > 0
    text = "\n".join(report.lines())
    assert "no MCAP footer" in text and "on which topics, is unknown" in text and "file ends inside chunk at byte" in text
    section = report.to_dict()
    assert section["topics"][IMG] == {"read": report.read[IMG], "expected": None, "lost": None}
    assert section["chunks"]["total"] is None
    # the messages read are the bag's first ones (log order), and the frames kept are intact
    assert sorted(m.log_time_ns for m in bag.messages) == sorted(lt for _, lt, _ in clean)[: len(bag.messages)]
    capture = read_capture_bag(path)
    for frame in capture.frames:
        ref = next(f for f in good.frames if f.stamp == frame.stamp)
        np.testing.assert_array_equal(frame.rgb, ref.rgb)
    if BOX.name == "synth_box_3view.mcap" and keep == 0.3:
        assert report.read[IMG] == 2  # the bag holds 3: the report must not pass 2 off as all


def test_garbage_in_middle_of_box_costs_only_what_follows_it(tmp_path, box_clean):
    clean, good = box_clean

    def garble(d):
        mid = len(d) // 2
        d[mid : mid + 1024] = random.Random(0).randbytes(1024)
        return d

    path = damaged_copy(tmp_path, BOX, garble)
    bag = read_raw_bag(path)
    check_read_subset(bag, clean)
    report = bag.damage_report()
    expected = Counter(t for t, _, _ in clean)
    assert report.expected_known and report.expected == dict(expected)
    for topic, n in expected.items():
        assert report.lost(topic) == n - report.read.get(topic, 0)
    assert sum(report.lost(t) for t in expected) > 0
    assert report.chunks_total == len(chunk_indexes(BOX))
    assert report.chunks_partial + report.chunks_unreadable >= 1
    assert "corrupt" in " ".join(report.notes) or "CRC" in " ".join(report.notes)
    capture = read_capture_bag(path)
    assert capture.frames
    if BOX.name == "synth_box_3view.mcap":
        assert len(capture.frames) == 3  # the garbage lies in the held-out views' part of the chunk
    for frame in capture.frames:
        ref = next(f for f in good.frames if f.stamp == frame.stamp)
        np.testing.assert_array_equal(frame.rgb, ref.rgb)
        np.testing.assert_array_equal(frame.mask, ref.mask)


def small_chunked_bag(tmp_path: Path, compression: str) -> Path:
    path = tmp_path / f"small_{compression}.mcap"
    write_capture_bag(path, CaptureSpec(n_frames=5, width=16, height=12, chunk_size=256, compression=compression))
    return path


def lost_exactly_chunk(bag, clean, chunk) -> None:
    """The messages lost are those of `chunk` (log times within its range), no more."""
    inside = [(t, lt) for t, lt, _ in clean if chunk.message_start_time <= lt <= chunk.message_end_time]
    assert inside
    got = {(m.topic, m.log_time_ns) for m in bag.messages}
    assert got == {(t, lt) for t, lt, _ in clean} - set(inside)
    report = bag.damage_report()
    lost = {t: report.lost(t) for t in report.expected if report.lost(t)}
    assert lost == dict(Counter(t for t, _ in inside))


def test_chunk_failing_its_crc_costs_that_chunk(tmp_path):
    src = small_chunked_bag(tmp_path, "none")
    clean, chunks = clean_messages(src), chunk_indexes(src)
    assert len(chunks) >= 4
    chunk = chunks[len(chunks) // 2]

    def flip(d):
        d[chunk.chunk_start_offset + chunk.chunk_length - 10] ^= 0xFF  # inside its records
        return d

    bag = read_raw_bag(damaged_copy(tmp_path, src, flip))
    check_read_subset(bag, clean)
    lost_exactly_chunk(bag, clean, chunk)
    report = bag.damage_report()
    assert report.chunks_unreadable == 1 and report.chunks_partial == 0 and report.chunks_total == len(chunks)
    assert any(f"chunk at byte {chunk.chunk_start_offset}" in n and "fails its CRC" in n for n in report.notes)


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_garbage_over_first_chunk_header_resynchronises(tmp_path, compression):
    # the first chunk also holds the Schema and Channel records: the summary's copies stand in for them
    src = small_chunked_bag(tmp_path, compression)
    clean, chunks = clean_messages(src), chunk_indexes(src)
    chunk = chunks[0]

    def garble(d):
        d[chunk.chunk_start_offset : chunk.chunk_start_offset + 40] = random.Random(1).randbytes(40)
        return d

    bag = read_raw_bag(damaged_copy(tmp_path, src, garble))
    check_read_subset(bag, clean)
    lost_exactly_chunk(bag, clean, chunk)
    report = bag.damage_report()
    assert report.chunks_unreadable == 1 and report.bytes_unreadable >= chunk.chunk_length
    assert any("unreadable (no complete, valid record there)" in n for n in report.notes)
    assert read_capture_bag(damaged_copy(tmp_path, src, garble)).frames  # later frames still complete


def test_intact_bag_has_no_damage_report(tmp_path):
    assert read_raw_bag(small_chunked_bag(tmp_path, "zstd")).damage_report() is None


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_cut_inside_a_chunk_keeps_earlier_chunks(tmp_path, compression):
    src = small_chunked_bag(tmp_path, compression)
    clean, chunks = clean_messages(src), chunk_indexes(src)
    chunk = chunks[-2]
    bag = read_raw_bag(damaged_copy(tmp_path, src, lambda d: d[: chunk.chunk_start_offset + chunk.chunk_length // 2]))
    check_read_subset(bag, clean)
    before = {(t, lt) for t, lt, _ in clean if lt < chunk.message_start_time}
    assert before <= {(m.topic, m.log_time_ns) for m in bag.messages}
    report = bag.damage_report()
    assert report.bytes_missing > 0 and report.chunks_partial + report.chunks_unreadable == 1
    assert any(f"file ends inside chunk at byte {chunk.chunk_start_offset}" in n for n in report.notes)


def test_nothing_readable_is_one_line(tmp_path):
    path = damaged_copy(tmp_path, small_chunked_bag(tmp_path, "zstd"), lambda d: d[:40])
    with pytest.raises(BagError) as info:
        read_raw_bag(path)
    text = str(info.value)
    assert "\n" not in text and "unreadable, no message could be read" in text and "truncated" in text


def test_replay_of_unreadable_bag_exits_with_one_line(tmp_path):
    path = damaged_copy(tmp_path, small_chunked_bag(tmp_path, "zstd"), lambda d: d[:200])
    env = dict(os.environ, PYTHONPATH=str(REPO), HF_HUB_OFFLINE="1")
    done = subprocess.run([sys.executable, "-m", "poseprobe_ros.replay", str(path), "--out", str(tmp_path / "o")],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "unreadable" in lines[0] and "Traceback" not in done.stderr


@pytest.mark.parametrize("views_expected,line", [
    (3, "2 of 3 views registered (2 read from the damaged bag)"),
    (None, "2 of 2 views registered; the bag is damaged and how many views it held is unknown"),
])
def test_summary_counts_views_the_bag_was_meant_to_hold(tmp_path, capsys, views_expected, line):
    metrics = {"n_views": 2, "n_registered": 2, "views": [], "bag_damage": {"views_expected": views_expected}}
    (tmp_path / "metrics.json").write_text(json.dumps(metrics))
    (tmp_path / "poses_tum.txt").write_text("")
    print_summary(tmp_path)
    assert capsys.readouterr().out.splitlines()[0] == line
