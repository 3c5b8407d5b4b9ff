"""Recorded data in: CSV bundles and ROS bags to mission logs (docs/import.md).

The acceptance test of issue 13: a CSV bundle and a bag made from a
simulated log smooth to the same estimate as the log itself. Conventions
(frames, angles, units) are checked on hand-made messages against vectors
worked out here, not only by round trips through our own writer, which a
symmetric mistake would survive.
"""

from __future__ import annotations

import codecs
import itertools
import math
from pathlib import Path

import numpy as np
import pyproj
import pytest
from numpy.testing import assert_allclose

from graphslam.cli import main
from graphslam.missionlog import read_log, write_log
from graphslam.missionlog.bundle import (
    COLUMN_HELP,
    MISSION_FILE,
    import_bundle,
    read_bundle,
    write_bundle,
    write_template,
)
from graphslam.missionlog.geodesy import (
    EARTH_RADIUS_M,
    geodetic_from_local,
    local_from_geodetic,
    proj_string,
)
from graphslam.missionlog.records import MEASUREMENT_TABLES
from graphslam.missionlog.rosbag import (
    _attitude_from_quaternions,
    _quaternions_from_attitude,
    import_rosbag,
    read_rosbag,
    typestore,
    write_rosbag,
)
from graphslam.scenarios.config import parse_scenario

DATA = Path(__file__).parent / "data" / "casts"

# A 20 s straight run east at 50 m over a 200 m seabed with one contact: 14
# pings, 17 detections, 2016 fan cells, one GNSS fix, one cast.
TINY = """
[scenario]
name = "tiny-import"
seed = 3

[world]
kind = "uniform"
depth_m = [0.0, 100.0, 300.0]
speed_mps = [1510.0, 1500.0, 1495.0]
seabed_m = 200.0
contacts_east_m = [600.0]
contacts_north_m = [0.0]

[trajectory]
kind = "straight"
heading_deg = 90.0
duration_s = 20.0
depth_m = 50.0
"""


@pytest.fixture(scope="module")
def sim_log():
    log = parse_scenario(TINY, source="tiny-import.toml").simulate()
    assert (len(log.pings), len(log.detections), len(log.navfix)) == (14, 17, 1)
    return log


def _table_differences(a, b) -> dict[str, float]:
    """Largest |difference| of every float column; integer and text columns must be equal."""
    out = {}
    for name, table in a.tables().items():
        for column, values in table.columns().items():
            other = getattr(b, name).columns()[column]
            assert values.shape == other.shape, (name, column)
            if values.dtype.kind == "f":
                out[f"{name}.{column}"] = (
                    float(np.max(np.abs(values - other))) if values.size else 0.0
                )
            else:
                assert np.array_equal(values, other), (name, column)
    return out


# -- geodesy --------------------------------------------------------------------------


def test_local_frame_is_the_simulators_equirectangular_mapping() -> None:
    lat0, lon0 = 32.8, -78.9
    frame = {"origin_latitude_deg": lat0, "origin_longitude_deg": lon0}
    # One degree of latitude is R·π/180 north; one of longitude R·π/180·cos φ0 east.
    east, north = local_from_geodetic(lat0 + 1.0, lon0 + 1.0, **frame)
    assert_allclose(north, EARTH_RADIUS_M * math.pi / 180.0, rtol=1e-15)
    assert_allclose(
        east, EARTH_RADIUS_M * math.pi / 180.0 * math.cos(math.radians(lat0)), rtol=1e-15
    )
    rng = np.random.default_rng(16)
    e, n = rng.uniform(-20e3, 20e3, (2, 2000))
    lat, lon = geodetic_from_local(e, n, **frame)
    e2, n2 = local_from_geodetic(lat, lon, **frame)
    assert_allclose(np.column_stack([e2, n2]), np.column_stack([e, n]), rtol=0.0, atol=1e-9)
    # pyproj with the documented PROJ string: the same mapping.
    x, y = pyproj.Proj(proj_string(**frame))(lon, lat)
    assert_allclose(np.column_stack([x, y]), np.column_stack([e, n]), rtol=0.0, atol=2e-9)
    with pytest.raises(ValueError, match=r"position 91\.0"):
        local_from_geodetic(91.0, 0.0, **frame)


# -- CSV bundle ----------------------------------------------------------------------


def test_bundle_round_trip_is_exact(tmp_path: Path, sim_log) -> None:
    write_bundle(sim_log, tmp_path / "bundle")
    names = sorted(p.name for p in (tmp_path / "bundle").iterdir())
    assert names == sorted([MISSION_FILE] + [f"{t}.csv" for t in MEASUREMENT_TABLES])
    back = read_log(import_bundle(tmp_path / "bundle", tmp_path / "mission.nc"))
    differences = _table_differences(sim_log.without_truth(), back)
    assert max(differences.values()) == 0.0, differences
    assert dict(back.meta) == dict(sim_log.meta)
    assert {k: dict(v) for k, v in back.sensors.items()} == {
        k: dict(v) for k, v in sim_log.sensors.items()
    }
    assert back.truth is None


def test_template_is_an_empty_commented_bundle(tmp_path: Path) -> None:
    folder = write_template(tmp_path / "template")
    for table, cls in MEASUREMENT_TABLES.items():
        lines = (folder / f"{table}.csv").read_text().splitlines()
        assert lines[-1] == ",".join(cls.COLUMNS)  # the header row, last
        assert all(line.startswith("#") for line in lines[:-1])
        for column in cls.COLUMNS:  # every column explained
            assert any(column in line for line in lines[:-1])
    assert "start_time_utc" in (folder / MISSION_FILE).read_text()
    log = read_bundle(folder)
    assert all(len(t) == 0 for t in log.tables().values())
    assert dict(log.meta) == {}
    with pytest.raises(ValueError, match=r"mission\.toml: exists"):
        write_template(folder)
    assert set(COLUMN_HELP) == set(MEASUREMENT_TABLES)
    for table, (_, help_) in COLUMN_HELP.items():
        assert set(help_) == set(MEASUREMENT_TABLES[table].COLUMNS)


def _template_with(folder: Path, meta: str, **tables: list[str]) -> Path:
    write_template(folder)
    (folder / MISSION_FILE).write_text(meta)
    for table, lines in tables.items():
        (folder / f"{table}.csv").write_text("\n".join(lines) + "\n")
    return folder


META = """
[meta]
origin_latitude_deg = 43.0
origin_longitude_deg = 9.5
start_time_utc = 2023-05-17T09:30:00Z
"""


def test_bundle_accepts_utc_degrees_and_latitudes(tmp_path: Path) -> None:
    """time_utc, *_deg and latitude/longitude read as the log's own columns."""
    lat, lon = 43.0 + 0.01, 9.5 - 0.02  # 1.112 km north, 1.627 km west
    folder = _template_with(
        tmp_path / "b",
        META,
        ins=[
            "time_utc,velocity_east_mps,velocity_north_mps,velocity_down_mps,heading_deg,"
            "pitch_deg,roll_deg",
            "2023-05-17T09:30:00.000Z,1.0,0.0,0.0,90,0,0",
            "2023-05-17T09:30:00.125Z,1.0,0.0,0.0,450,2,-3",
        ],
        navfix=["time_s,latitude_deg,longitude_deg,sigma_m", f"0.5,{lat!r},{lon!r},3.0"],
    )
    log = read_bundle(folder)
    assert_allclose(log.ins.time_s, [0.0, 0.125], rtol=0.0, atol=0.0)
    assert_allclose(log.ins.heading_rad, [math.pi / 2, 2.5 * math.pi], rtol=1e-15)
    assert_allclose(log.ins.pitch_rad[1], math.radians(2.0), rtol=1e-15)
    assert_allclose(log.ins.roll_rad[1], math.radians(-3.0), rtol=1e-15)
    r = EARTH_RADIUS_M * math.pi / 180.0
    assert_allclose(log.navfix.north_m, [0.01 * r], rtol=1e-12)
    assert_allclose(log.navfix.east_m, [-0.02 * r * math.cos(math.radians(43.0))], rtol=1e-12)


def test_bundle_csv_saved_by_excel(tmp_path: Path) -> None:
    folder = _template_with(tmp_path / "b", META)
    text = "time_s,depth_m\r\n0.0,12.5\r\n1.0,12.75\r\n"
    (folder / "depth.csv").write_bytes(codecs.BOM_UTF8 + text.encode())
    assert_allclose(read_bundle(folder).depth.depth_m, [12.5, 12.75], rtol=0.0, atol=0.0)


def test_bundle_casts_from_instrument_files(tmp_path: Path) -> None:
    """[[casts]] reads an EDF: its position becomes east/north, its launch time seconds."""
    folder = _template_with(
        tmp_path / "b",
        """
[meta]
origin_latitude_deg = 33.5
origin_longitude_deg = -118.8
start_time_utc = "2023-01-17T22:00:00Z"

[[casts]]
file = "T5_00004.EDF"
group = "patch"
""",
    )
    (folder / "T5_00004.EDF").write_bytes((DATA / "T5_00004.EDF").read_bytes())
    log = read_log(import_bundle(folder, tmp_path / "m.nc"))
    [profile] = log.cast_profiles()
    assert profile.n_nodes == 1030  # test_casts: the T-5 before its wire break
    r = EARTH_RADIUS_M * math.pi / 180.0
    lat, lon = 33 + 30.75146 / 60, -(118 + 47.86035 / 60)
    assert_allclose(log.casts.north_m, [(lat - 33.5) * r], rtol=1e-12)
    assert_allclose(
        log.casts.east_m, [(lon + 118.8) * r * math.cos(math.radians(33.5))], rtol=1e-12
    )
    assert_allclose(log.casts.time_s, [-(5 * 60 + 36.0)], rtol=0.0, atol=0.0)  # 21:54:24
    assert log.casts.group.tolist() == ["patch"]


BUNDLE_ERRORS = {
    "not-a-number": (
        {"depth": ["time_s,depth_m", "0.0,12.0", "1.0,twelve"]},
        r"depth\.csv line 3 column 'depth_m': value 'twelve' is not a number",
    ),
    "unknown-column": (
        {"depth": ["time_s,depth_m,depth_ft", "0.0,12.0,39.4"]},
        r"depth\.csv: unknown column 'depth_ft'",
    ),
    "missing-column": (
        {"velocimeter": ["time_s", "0.0"]},
        r"velocimeter\.csv line 1: column 'speed_mps' is missing",
    ),
    "short-row": (
        {"depth": ["time_s,depth_m", "0.0"]},
        r"depth\.csv line 2: 1 values, the header names 2",
    ),
    "two-forms": (
        {"pings": ["time_s,time_utc", "0.0,2023-05-17T09:30:00Z"]},
        r"pings\.csv: columns 'time_s' and 'time_utc' give the same field 'time_s'",
    ),
    "float-index": (
        {"fan": ["ping_index,two_way_time_s,elevation_rad,bearing_rad", "0.5,1.0,-0.1,0.0"]},
        r"fan\.csv line 2 column 'ping_index': value '0\.5' is not an integer",
    ),
    # Rules of the log writer, reported with the CSV line of the row.
    "time-backwards": (
        {"depth": ["# pressure depth", "time_s,depth_m", "0.0,12.0", "2.0,12.1", "1.0,12.2"]},
        r"depth\.csv line 5: .*table 'depth' row 2 field 'time_s': value 1\.0 is before",
    ),
    "elevation-in-degrees": (
        {
            "pings": ["time_s", "0.0"],
            "fan": ["ping_index,two_way_time_s,elevation_rad,bearing_rad", "0,1.2,-10.0,0.1"],
        },
        r"fan\.csv line 2: .*table 'fan' row 0 field 'elevation_rad': value -10\.0 is outside",
    ),
}


@pytest.mark.parametrize(("tables", "message"), BUNDLE_ERRORS.values(), ids=BUNDLE_ERRORS.keys())
def test_bundle_errors_name_file_line_column(tmp_path: Path, tables, message) -> None:
    folder = _template_with(tmp_path / "b", META, **tables)
    with pytest.raises(ValueError, match=message):
        import_bundle(folder, tmp_path / "m.nc")
    assert not (tmp_path / "m.nc").exists()


def test_bundle_refuses_stray_files_and_time_without_start(tmp_path: Path) -> None:
    folder = _template_with(tmp_path / "b", META)
    (folder / "Ins.csv").write_text("time_s\n")
    with pytest.raises(ValueError, match=r"Ins\.csv: not a table of the bundle"):
        read_bundle(folder)
    (folder / "Ins.csv").unlink()
    (folder / MISSION_FILE).write_text("[meta]\nscenario = 'x'\n")
    (folder / "pings.csv").write_text("time_utc\n2023-05-17T09:30:00Z\n")
    with pytest.raises(ValueError, match=r"pings\.csv column 'time_utc': \[meta\] has no"):
        read_bundle(folder)


# -- ROS bags -------------------------------------------------------------------------

# (ros, ins, fls): largest difference allowed per column kind. FlsPing is
# float64; SonarDetections float32 (2.4 s to 1.2e-7 relative) and it has
# no track labels.
BAGS = list(
    itertools.product((2, 1), ("odometry", "twist+imu"), ("graphslam_msgs", "marine_acoustic_msgs"))
)


@pytest.mark.parametrize(("ros", "ins", "fls"), BAGS, ids=["-".join(map(str, b)) for b in BAGS])
def test_rosbag_round_trip(tmp_path: Path, sim_log, ros, ins, fls) -> None:
    bag = tmp_path / ("mission.bag" if ros == 1 else "mission")
    write_rosbag(sim_log, bag, tmp_path / "map" / "map.toml", ros=ros, ins=ins, fls=fls)
    back = read_log(import_rosbag(bag, tmp_path / "map" / "map.toml", tmp_path / "m.nc"))
    expected = sim_log.without_truth()
    if fls == "marine_acoustic_msgs":
        assert (back.detections.detection_id == -1).all()
        expected = _with_detection_ids(expected, back.detections.detection_id)
    differences = _table_differences(expected, back)
    for column, difference in differences.items():
        table = column.split(".")[0]
        if table in ("detections", "fan") and fls == "marine_acoustic_msgs":
            limit = 2e-7  # float32
        elif table == "navfix":
            limit = 1e-9  # through latitude and longitude in degrees
        else:
            limit = 1e-12
        assert difference <= limit, (column, difference)
    assert dict(back.meta) == dict(sim_log.meta)


def _with_detection_ids(log, ids):
    import dataclasses

    columns = log.detections.columns()
    columns["detection_id"] = ids
    return dataclasses.replace(log, detections=type(log.detections)(**columns))


@pytest.mark.parametrize(
    ("heading_deg", "pitch_deg", "roll_deg"),
    [(30.0, 10.0, 5.0), (200.0, -20.0, -40.0), (359.0, 0.0, 0.0)],
    ids=["nne-nose-up-starboard-down", "ssw-nose-down-port-down", "just-west-of-north"],
)
def test_attitude_conventions(heading_deg, pitch_deg, roll_deg) -> None:
    """ENU/FLU orientation vs heading from north clockwise, pitch nose up, roll starboard down."""
    h, p, r = np.radians([heading_deg, pitch_deg, roll_deg])
    q = _quaternions_from_attitude([h], [p], [r])
    from scipy.spatial.transform import Rotation

    matrix = Rotation.from_quat(q).as_matrix()[0]  # columns: body x, y (left), z (up) in ENU
    forward = [math.sin(h) * math.cos(p), math.cos(h) * math.cos(p), math.sin(p)]
    assert_allclose(matrix[:, 0], forward, rtol=0.0, atol=1e-15)
    # Starboard down lifts the left (y) axis: its up component is cos(pitch) sin(roll).
    assert_allclose(matrix[2, 1], math.cos(p) * math.sin(r), rtol=0.0, atol=1e-15)
    heading, pitch, roll, _ = _attitude_from_quaternions(q)
    assert_allclose([heading[0], pitch[0], roll[0]], [h, p, r], rtol=0.0, atol=1e-14)


def _hand_made_bag(path: Path) -> None:
    """A bag written with rosbags alone: Odometry facing east at 2 m/s forward, one fix."""
    from rosbags.rosbag2 import Writer

    store = typestore(2)
    T = store.types
    start = 1_684_315_800 * 10**9  # 2023-05-17T09:30:00Z

    def header(ns, frame):
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
            frame_id=frame,
        )

    def vec(x, y, z):
        return T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    zero = np.zeros(36)
    with Writer(path, version=9) as writer:
        odo = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=store)
        fix = writer.add_connection("/fix", "sensor_msgs/msg/NavSatFix", typestore=store)
        sv = writer.add_connection("/sv", "std_msgs/msg/Float64", typestore=store)
        for k in range(3):
            ns = start + k * 250_000_000
            # yaw 0 in ENU: the body x axis points east; pitched 0; twist in the body frame.
            msg = T["nav_msgs/msg/Odometry"](
                header=header(ns, "odom"),
                child_frame_id="base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=T["geometry_msgs/msg/Pose"](
                        position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=-30.0 - k),
                        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                    ),
                    covariance=zero,
                ),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](
                        linear=vec(2.0, 0.0, 0.1), angular=vec(0, 0, 0)
                    ),
                    covariance=zero,
                ),
            )
            writer.write(odo, ns, store.serialize_cdr(msg, "nav_msgs/msg/Odometry"))
            writer.write(
                sv,
                ns + 5,
                store.serialize_cdr(
                    T["std_msgs/msg/Float64"](data=1500.0 + k), "std_msgs/msg/Float64"
                ),
            )
        status = T["sensor_msgs/msg/NavSatStatus"]
        for k, (state, lat) in enumerate([(-1, 0.0), (0, 43.001), (0, 43.002)]):
            ns = start + k * 10**9
            msg = T["sensor_msgs/msg/NavSatFix"](
                header=header(ns, "gps"),
                status=status(status=state, service=1),
                latitude=lat,
                longitude=9.5,
                altitude=0.0,
                position_covariance=np.zeros(9),
                position_covariance_type=0,
            )
            writer.write(fix, ns, store.serialize_cdr(msg, "sensor_msgs/msg/NavSatFix"))


HAND_MAP = """
[meta]
start_time_utc = "2023-05-17T09:30:00Z"

[ins]
topic = "/odom"

[depth]
topic = "/odom"

[velocimeter]
topic = "/sv"

[navfix]
topic = "/fix"
sigma_m = 5.0
"""


def test_rosbag_standard_messages_by_hand(tmp_path: Path, caplog) -> None:
    _hand_made_bag(tmp_path / "bag")
    (tmp_path / "map.toml").write_text(HAND_MAP)
    log = read_rosbag(tmp_path / "bag", tmp_path / "map.toml")
    assert_allclose(log.ins.time_s, [0.0, 0.25, 0.5], rtol=0.0, atol=0.0)
    assert_allclose(log.ins.velocity_east_mps, 2.0, rtol=0.0, atol=1e-15)
    assert_allclose(log.ins.velocity_north_mps, 0.0, rtol=0.0, atol=1e-15)
    assert_allclose(log.ins.velocity_down_mps, -0.1, rtol=0.0, atol=1e-15)  # z up 0.1: rising
    assert_allclose(log.ins.heading_rad, math.pi / 2, rtol=0.0, atol=1e-15)  # east
    assert_allclose(log.depth.depth_m, [30.0, 31.0, 32.0], rtol=0.0, atol=0.0)
    # std_msgs/Float64 has no header: the bag's record time, 5 ns after.
    assert_allclose(log.velocimeter.time_s, np.array([0.0, 0.25, 0.5]) + 5e-9, rtol=0, atol=1e-15)
    assert_allclose(log.velocimeter.speed_mps, [1500.0, 1501.0, 1502.0], rtol=0.0, atol=0.0)
    # The first fix (status -1, no fix) is dropped; the origin is the first real fix.
    assert log.meta["origin_latitude_deg"] == 43.001
    assert_allclose(log.navfix.time_s, [1.0, 2.0], rtol=0.0, atol=0.0)
    assert_allclose(log.navfix.north_m, [0.0, 0.001 * EARTH_RADIUS_M * math.pi / 180], rtol=1e-9)
    assert_allclose(log.navfix.sigma_m, 5.0, rtol=0.0, atol=0.0)
    assert len(log.pings) == 0


ROSBAG_ERRORS = {
    "topic-not-in-bag": (
        HAND_MAP.replace('"/sv"', '"/sound_velocity"'),
        r"map \[velocimeter\] topic '/sound_velocity': not in bag \(its topics: /fix, /odom, /sv\)",
    ),
    "wrong-type": (
        HAND_MAP.replace('[velocimeter]\ntopic = "/sv"', '[velocimeter]\ntopic = "/fix"'),
        r"bag topic '/fix': message type sensor_msgs/msg/NavSatFix, but \[velocimeter\] reads",
    ),
    "unknown-key": (
        HAND_MAP + "\n[fls]\ntopic = '/fls'\nsigma_range_m = 1.0\n",
        r"map\.toml \[fls\]: unknown key 'sigma_range_m'",
    ),
    "no-sigma": (
        HAND_MAP.replace("sigma_m = 5.0", ""),
        r"bag topic '/fix' message 1 \(stamp 1684315801\.000000000\): position covariance unknown",
    ),
    "unknown-table": (HAND_MAP + "\n[gps]\ntopic = '/fix'\n", r"map\.toml: unknown table \[gps\]"),
}


@pytest.mark.parametrize(("text", "message"), ROSBAG_ERRORS.values(), ids=ROSBAG_ERRORS.keys())
def test_rosbag_errors_name_topic_and_message(tmp_path: Path, text, message) -> None:
    _hand_made_bag(tmp_path / "bag")
    (tmp_path / "map.toml").write_text(text)
    with pytest.raises(ValueError, match=message):
        import_rosbag(tmp_path / "bag", tmp_path / "map.toml", tmp_path / "m.nc")


# -- acceptance: same estimate -----------------------------------------------------------


def test_imported_logs_smooth_to_the_same_estimate(tmp_path: Path, sim_log) -> None:
    """Issue 13: bundle and bag made from a simulated log smooth as the log (1e-9 m).

    Measured: the bundle gives the same estimate bit for bit; the bags
    differ by 3.9e-10 m, the rounding of the GNSS fix's latitude and
    longitude in degrees, and by under 1e-12 m/s in bias.
    """
    from graphslam.backend.graph import smooth_batch

    direct = smooth_batch(read_log(write_log(sim_log, tmp_path / "direct.nc")))
    write_bundle(sim_log, tmp_path / "bundle")
    logs = {"bundle": read_log(import_bundle(tmp_path / "bundle", tmp_path / "bundle.nc"))}
    write_rosbag(sim_log, tmp_path / "bag2", tmp_path / "m2" / "map.toml")
    logs["rosbag2"] = read_log(
        import_rosbag(tmp_path / "bag2", tmp_path / "m2" / "map.toml", tmp_path / "r2.nc")
    )
    write_rosbag(
        sim_log, tmp_path / "bag1.bag", tmp_path / "m1" / "map.toml", ros=1, ins="twist+imu"
    )
    logs["rosbag1"] = read_log(
        import_rosbag(tmp_path / "bag1.bag", tmp_path / "m1" / "map.toml", tmp_path / "r1.nc")
    )
    assert direct.position_m.shape == (14, 3)
    assert direct.contact_m.shape == (1, 3)
    for name, log in logs.items():
        estimate = smooth_batch(log)
        tolerance = 0.0 if name == "bundle" else 1e-9
        assert_allclose(
            estimate.position_m, direct.position_m, rtol=0.0, atol=tolerance, err_msg=name
        )
        assert_allclose(
            estimate.contact_m, direct.contact_m, rtol=0.0, atol=tolerance, err_msg=name
        )
        assert_allclose(estimate.bias_mps, direct.bias_mps, rtol=0.0, atol=tolerance, err_msg=name)
        assert_allclose(estimate.ssp_speed_mps, direct.ssp_speed_mps, rtol=0.0, atol=tolerance)
        assert estimate.contact_id.tolist() == direct.contact_id.tolist()


# -- command line -------------------------------------------------------------------------


def test_cli_import(tmp_path: Path, sim_log, capsys) -> None:
    write_bundle(sim_log, tmp_path / "bundle")
    assert main(["import", "csv", str(tmp_path / "bundle"), "--out", str(tmp_path / "a.nc")]) == 0
    assert_allclose(read_log(tmp_path / "a.nc").ins.time_s, sim_log.ins.time_s, rtol=0, atol=0)
    assert main(["import", "csv", "--template", str(tmp_path / "empty")]) == 0
    assert (tmp_path / "empty" / "ins.csv").is_file()
    write_rosbag(sim_log, tmp_path / "bag", tmp_path / "m" / "map.toml")
    argv = ["import", "rosbag", str(tmp_path / "bag"), "--map", str(tmp_path / "m" / "map.toml")]
    assert main([*argv, "--out", str(tmp_path / "b.nc")]) == 0
    assert len(read_log(tmp_path / "b.nc").pings) == 14
    capsys.readouterr()
    (tmp_path / "bundle" / "depth.csv").write_text("time_s,depth_m\n0.0,deep\n")
    assert main(["import", "csv", str(tmp_path / "bundle"), "--out", str(tmp_path / "c.nc")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "graphslam: error: depth.csv line 2 column 'depth_m': value 'deep' is not a number"
    ]
    assert main(["import", "csv", "--out", str(tmp_path / "c.nc")]) == 2
    assert "give the bundle folder DIR, or --template DIR" in capsys.readouterr().err
