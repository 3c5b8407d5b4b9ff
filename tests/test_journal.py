"""The write-ahead journal: framing, torn tails, and resume after a stop or a SIGKILL.

The resumed runs are compared with an uninterrupted run of the same log and
configuration: every estimate array must agree (to 1e-9; replay is in fact
bit-identical) and the journal must hold every ping exactly once.
"""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

from graphslam.acoustics import SoundSpeedProfile
from graphslam.backend.graph import SmootherConfig, smooth_online
from graphslam.backend.journal import (
    JOURNAL_FILE,
    MAGIC,
    Journal,
    JournalError,
    encode_record,
    frame,
    header_record,
    log_digest,
    read_journal,
    split_frames,
)
from graphslam.missionlog import read_log, write_log
from graphslam.missionlog.pings import ping_stream
from graphslam.scenarios.sensors import FlsModel, NavFixModel
from graphslam.scenarios.simulate import simulate_mission
from graphslam.scenarios.trajectory import straight
from graphslam.scenarios.world import HistoricalCast, UniformWorld

ROOT = Path(__file__).resolve().parents[1]
# Wall-clock and bookkeeping fields: not part of the estimate.
NOT_COMPARED = {"latency_s", "run_time_s", "info", "method"}
SUMMER = SoundSpeedProfile(
    depth_m=[0, 10, 20, 30, 40, 60, 80, 100, 150, 200, 250],
    speed_mps=[1540, 1539, 1535, 1525, 1515, 1508, 1504, 1502, 1500, 1499, 1499],
)
WINTER = SUMMER.replace_speeds(np.linspace(1500.0, 1495.0, SUMMER.n_nodes))


def _record(log, k):
    """Ping k's journal record, as the online smoother writes it."""
    return ping_stream(log, fix_window_s=SmootherConfig().fixes.window_s)[k].to_record(log)


def mission(duration_s: float, *, contacts=(), seed: int = 3, casts=None, fan: bool = False):
    """A straight run at 60 m in a uniform world, a fix at 0 s; a 3 x 3 fan only if ``fan``."""
    casts = casts or (
        HistoricalCast(time_s=0.0, east_m=0.0, north_m=0.0, group="a", profile=WINTER),
        HistoricalCast(time_s=1.0, east_m=0.0, north_m=0.0, group="a", profile=SUMMER),
    )
    world = UniformWorld(
        profile=SUMMER, seabed_m=210.0, contact_positions=list(contacts), casts=tuple(casts)
    )
    n = 3 if fan else 0
    return simulate_mission(
        world,
        straight(duration_s=duration_s, heading_rad=0.0, depth_m=60.0),
        fls=FlsModel(fan_n_bearings=n, fan_n_ranges=n, false_alarm_rate_per_ping=0.0),
        navfix=NavFixModel(fix_times_s=(0.0,)),
        rng=np.random.default_rng(seed),
    )


def _arrays(est) -> dict:
    return {
        f.name: getattr(est, f.name) for f in dataclasses.fields(est) if f.name not in NOT_COMPARED
    }


def _assert_same_estimate(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for name in a:
        x, y = np.asarray(a[name]), np.asarray(b[name])
        assert x.shape == y.shape, name
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9, err_msg=name)


class _Stop(Exception):
    pass


def _stop_after(n: int):
    count = [0]

    def progress(step):
        count[0] += step
        if count[0] >= n:
            raise _Stop

    return progress


# -- framing ---------------------------------------------------------------------


def _file(records) -> bytes:
    return MAGIC + b"".join(frame(encode_record(r)) for r in records)


def test_frames_round_trip_with_exact_floats():
    records = [{"kind": "x", "v": [0.1, 1 / 3, -2.5e-300, float("nan")]}, {"kind": "y"}]
    frames = split_frames(_file(records))
    assert frames.torn_bytes == 0
    back = [json.loads(p) for p in frames.payloads]
    assert back[0]["v"][:3] == [0.1, 1 / 3, -2.5e-300]  # bit-exact through repr
    assert np.isnan(back[0]["v"][3])
    assert back[1] == {"kind": "y"}


def test_a_torn_last_frame_is_dropped_at_every_cut():
    data = _file([{"kind": "a", "i": 1}, {"kind": "b", "i": 2}])
    first_end = len(MAGIC) + len(frame(encode_record({"kind": "a", "i": 1})))
    for cut in range(first_end, len(data)):
        frames = split_frames(data[:cut])
        assert len(frames.payloads) == 1, cut
        assert frames.valid_end == first_end
        assert frames.torn_bytes == cut - first_end


def test_a_bad_crc_is_a_torn_write_at_the_end_and_corruption_in_the_middle():
    data = bytearray(_file([{"i": 1}, {"i": 2}, {"i": 3}]))
    last = bytearray(data)
    last[-2] ^= 0x01
    assert len(split_frames(bytes(last)).payloads) == 2
    middle = bytearray(data)
    middle[len(MAGIC) + 9] ^= 0x01  # a payload byte of frame 0
    with pytest.raises(JournalError, match="frame 0 .* CRC-32 .* corrupt"):
        split_frames(bytes(middle))
    with pytest.raises(JournalError, match="bad magic"):
        split_frames(b"NOTAJRNL" + bytes(data[8:]))


def test_frame_layout_is_length_crc_payload():
    payload = encode_record({"ping": 7})
    raw = frame(payload)
    assert int.from_bytes(raw[:4], "little") == len(payload)
    assert int.from_bytes(raw[4:8], "little") == zlib.crc32(payload)
    assert raw[8:] == payload


# -- the journal file --------------------------------------------------------------


@pytest.fixture(scope="module")
def small_log():
    """12 s, 9 pings, two contacts seen by the sonar: the builder's association state matters."""
    return mission(12.0, contacts=[(0.0, 400.0), (-150.0, 700.0)]).without_truth()


def test_journal_holds_every_ping_once_and_rejects_misuse(tmp_path, small_log):
    header = header_record(log=small_log, config={"a": 1}, method="isam2")
    jr, replay, info = Journal.open(tmp_path, header=header, resume=False)
    with jr:
        assert replay == []
        assert info["replayed_pings"] == 0
        for k in range(3):
            jr.append(_record(small_log, k))
        with pytest.raises(JournalError, match="in use by another"):
            Journal.open(tmp_path, header=header, resume=True)
    with pytest.raises(JournalError, match="3 pings is already there"):
        Journal.open(tmp_path, header=header, resume=False)
    with pytest.raises(JournalError, match="config.*a was 1 in the journal, 2 now"):
        Journal.open(tmp_path, header=header | {"config": {"a": 2}}, resume=True)
    # A torn last append is cut off on resume, and the next append follows the good ones.
    path = tmp_path / JOURNAL_FILE
    with open(path, "ab") as f:
        f.write(frame(encode_record(_record(small_log, 3)))[:-5])
    jr, replay, info = Journal.open(tmp_path, header=header, resume=True)
    with jr:
        assert [r["ping"] for r in replay] == [0, 1, 2]
        assert info["torn_bytes_dropped"] > 0
        jr.append(_record(small_log, 3))
    _, pings, frames = read_journal(tmp_path)
    assert [r["ping"] for r in pings] == [0, 1, 2, 3]
    assert frames.torn_bytes == 0
    # A ping recorded twice is detected.
    with open(path, "ab") as f:
        f.write(frame(encode_record(_record(small_log, 3))))
    with pytest.raises(JournalError, match="record 5 should be ping 4, holds ping 3"):
        read_journal(tmp_path)


def test_ping_record_holds_the_measurements_of_the_ping(small_log):
    k = 4
    rec = _record(small_log, k)
    t = small_log.pings.time_s[k]
    assert rec["time_s"] == t
    assert rec["previous_time_s"] == small_log.pings.time_s[k - 1]
    rows = np.flatnonzero(small_log.detections.ping_index == k)
    assert len(rows) > 0
    assert [d["row"] for d in rec["detections"]] == rows.tolist()
    assert [d["two_way_time_s"] for d in rec["detections"]] == (
        small_log.detections.two_way_time_s[rows].tolist()
    )
    ins = np.array(rec["ins_time_s"])
    assert np.all((ins > small_log.pings.time_s[k - 1]) & (ins <= t))
    assert rec["depth_m"] == float(np.interp(t, small_log.depth.time_s, small_log.depth.depth_m))
    fan = np.flatnonzero(small_log.fan.ping_index == k)
    assert rec["fan"]["row"] == fan.tolist()


def test_log_digest_sees_any_change(small_log):
    det = small_log.detections
    changed = dataclasses.replace(
        small_log,
        detections=dataclasses.replace(
            det, two_way_time_s=det.two_way_time_s + np.r_[1e-12, np.zeros(len(det) - 1)]
        ),
    )
    assert log_digest(small_log) == log_digest(small_log.without_truth())
    assert log_digest(changed) != log_digest(small_log)


# -- resume in-process -------------------------------------------------------------


@pytest.fixture(scope="module")
def uninterrupted(small_log):
    return smooth_online(small_log, SmootherConfig())


@pytest.mark.parametrize("stop_at", [1, 5], ids=["after-1", "after-5"])
def test_resume_after_a_stop_equals_the_uninterrupted_run(
    tmp_path, small_log, uninterrupted, stop_at
):
    with pytest.raises(_Stop):
        smooth_online(small_log, SmootherConfig(), journal=tmp_path, progress=_stop_after(stop_at))
    _, pings, _ = read_journal(tmp_path)
    assert len(pings) == stop_at
    resumed = smooth_online(small_log, SmootherConfig(), journal=tmp_path, resume=True)
    assert resumed.info["journal"]["replayed_pings"] == stop_at
    assert resumed.info["journal"]["appended_pings"] == len(small_log.pings) - stop_at
    _assert_same_estimate(_arrays(resumed), _arrays(uninterrupted))
    # Replay is exact, not merely close.
    for name, value in _arrays(resumed).items():
        assert np.array_equal(value, _arrays(uninterrupted)[name], equal_nan=True), name
    _, pings, _ = read_journal(tmp_path)
    assert [r["ping"] for r in pings] == list(range(len(small_log.pings)))


def test_a_journaled_ping_not_yet_applied_is_applied_once(tmp_path, small_log, uninterrupted):
    # A kill between the fsync and the update: the record is there, its update is not.
    with pytest.raises(_Stop):
        smooth_online(small_log, SmootherConfig(), journal=tmp_path, progress=_stop_after(3))
    header, _, _ = read_journal(tmp_path)
    jr, _, _ = Journal.open(tmp_path, header=header, resume=True)
    with jr:
        jr.append(_record(small_log, 3))
    resumed = smooth_online(small_log, SmootherConfig(), journal=tmp_path, resume=True)
    assert resumed.info["journal"]["replayed_pings"] == 4
    _assert_same_estimate(_arrays(resumed), _arrays(uninterrupted))


def test_resume_refuses_another_log_or_configuration(tmp_path, small_log):
    with pytest.raises(_Stop):
        smooth_online(small_log, SmootherConfig(), journal=tmp_path, progress=_stop_after(2))
    config = SmootherConfig().with_options(huber_k=2.0)
    with pytest.raises(JournalError, match="huber_k was 3.0 in the journal, 2.0 now"):
        smooth_online(small_log, config, journal=tmp_path, resume=True)
    other = mission(12.0, contacts=[(0.0, 400.0)], seed=4)
    with pytest.raises(JournalError, match="another mission log"):
        smooth_online(other, SmootherConfig(), journal=tmp_path, resume=True)


# -- a real process killed with SIGKILL ----------------------------------------------


def _count_pings(directory: Path) -> int:
    # Frames only (no JSON): the poll must not steal the child's CPU.
    path = directory / JOURNAL_FILE
    if not path.exists():
        return 0
    return max(len(split_frames(path.read_bytes()).payloads) - 1, 0)


def _cli(log_path, journal, out, *, resume: bool):
    cmd = [sys.executable, "-m", "graphslam.cli", "smooth", str(log_path), "--online"]
    cmd += ["--journal", str(journal), "--out", str(out)] + (["--resume"] if resume else [])
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def test_sigkill_at_random_points_then_resume_gives_the_uninterrupted_estimate(tmp_path):
    # 101 pings, no contacts: a ping takes about a millisecond, so between two polls
    # (20 ms) the child may write a dozen; the kills aim at the first half.
    log_path = write_log(mission(150.0), tmp_path / "mission.nc")
    log = read_log(log_path)
    n = len(log.pings)
    reference = _arrays(smooth_online(log, SmootherConfig()))
    journal, out = tmp_path / "journal", tmp_path / "out"
    rng = np.random.default_rng(20261214)
    targets = np.sort(rng.choice(np.arange(1, n // 2), size=3, replace=False))
    counts = []
    for i, target in enumerate(targets):
        proc = _cli(log_path, journal, out, resume=i > 0)
        deadline = time.monotonic() + 120.0
        while proc.poll() is None and time.monotonic() < deadline:
            if _count_pings(journal) >= target:
                break
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.communicate()
        assert proc.returncode == -signal.SIGKILL, f"run {i} ended by itself before its kill"
        counts.append(_count_pings(journal))
    assert all(c < n for c in counts)
    assert counts == sorted(counts)
    proc = _cli(log_path, journal, out, resume=True)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    assert f"{counts[-1]} pings replayed, {n - counts[-1]} appended" in stdout
    _, pings, frames = read_journal(journal)
    assert [r["ping"] for r in pings] == list(range(n))
    assert frames.torn_bytes == 0
    with np.load(out / "isam2_estimate.npz") as saved:
        got = {name: saved[name] for name in reference if name in saved.files}
    assert set(got) == {k for k, v in reference.items() if isinstance(v, np.ndarray)}
    _assert_same_estimate(got, {k: reference[k] for k in got})


def test_cli_errors_are_one_line_with_exit_status_2(tmp_path, capsys):
    from graphslam.cli import main

    log_a = write_log(mission(3.0), tmp_path / "a.nc")
    log_b = write_log(mission(3.0, seed=5), tmp_path / "b.nc")
    journal, out = str(tmp_path / "j"), str(tmp_path / "out")
    assert main(["smooth", str(log_a), "--journal", journal, "--out", out]) == 2
    assert "add --online" in capsys.readouterr().err
    assert main(["smooth", str(log_a), "--online", "--resume", "--out", out]) == 2
    assert "add --journal DIR" in capsys.readouterr().err
    assert main(["smooth", str(log_a), "--online", "--journal", journal, "--out", out]) == 0
    assert "0 pings replayed, 3 appended" in capsys.readouterr().out
    # A new --out (the old one holds that run: refused, docs/outputs.md): the journal refuses.
    out2 = str(tmp_path / "out2")
    assert main(["smooth", str(log_a), "--online", "--journal", journal, "--out", out2]) == 2
    assert "pass --resume" in capsys.readouterr().err
    code = main(["smooth", str(log_b), "--online", "--journal", journal, "--out", out, "--resume"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1
    assert err.startswith("graphslam: error: ")
    assert "another mission log" in err
