"""Recorded ROS 1 / ROS 2 bags into a mission log (and a log into a bag), without ROS.

:func:`read_rosbag` reads a bag with the ``rosbags`` package and a map file
(TOML, ``docs/import.md`` "The rosbag map") that says which topic feeds
which table of the log; :func:`import_rosbag` also writes the log, whose
writer validates it (a broken row is reported with its topic and message).
Standard messages are read in their ROS conventions (REP 103/105: world
frames ENU, body frames x forward, y left, z up) and turned into the log's
(x east, y north, z down; heading from north clockwise; pitch nose up;
roll starboard down):

- INS: ``nav_msgs/msg/Odometry`` (orientation, and twist in the body frame
  by REP 105, or ENU by the map), or ``geometry_msgs/msg/TwistStamped`` /
  ``TwistWithCovarianceStamped`` (ENU, or body) with the attitude from a
  ``sensor_msgs/msg/Imu`` topic;
- depth: ``sensor_msgs/msg/FluidPressure`` (hydrostatic, constants in the
  map), ``nav_msgs/msg/Odometry`` (−z) or ``std_msgs/msg/Float64``;
- sound speed: ``graphslam_msgs/msg/SoundSpeed`` (below) or ``std_msgs/msg/Float64``;
- fixes: ``sensor_msgs/msg/NavSatFix``, through
  :func:`graphslam.missionlog.geodesy.local_from_geodetic`;
- FLS: ``graphslam_msgs/msg/FlsPing`` (below: a ping's arrivals and bottom
  fan in the log's own terms, float64), or ``marine_acoustic_msgs/msg/SonarDetections``
  (float32 travel times and angles; sigmas from the map).

The two ``graphslam_msgs`` messages are this project's (:data:`MESSAGE_DEFINITIONS`);
``marine_acoustic_msgs`` is registered from its message definitions
(:data:`MARINE_ACOUSTIC_DEFINITIONS`), since neither ships with ``rosbags``.
:func:`write_rosbag` writes a log's measurements as such a bag plus its map
and cast files: the tests' way to make bags, and a way to replay a
simulated mission in ROS tools. Casts never travel in a bag: the map names
cast files (``[[casts]]``).
"""

from __future__ import annotations

import logging
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from graphslam.missionlog.convert import (
    casts_from_files,
    local_position,
    read_metadata,
    start_of,
    toml_document,
    write_converted,
)
from graphslam.missionlog.geodesy import geodetic_from_local
from graphslam.missionlog.records import (
    CastNodeTable,
    CastTable,
    DepthTable,
    DetectionTable,
    FanTable,
    InsTable,
    MissionLog,
    NavFixTable,
    PingTable,
    VelocimeterTable,
)

__all__ = [
    "MARINE_ACOUSTIC_DEFINITIONS",
    "MESSAGE_DEFINITIONS",
    "PRESSURE_DEFAULTS",
    "import_rosbag",
    "read_rosbag",
    "typestore",
    "write_rosbag",
]

log = logging.getLogger(__name__)

#: This project's messages (package ``graphslam_msgs``), message definition text.
MESSAGE_DEFINITIONS: dict[str, str] = {
    "graphslam_msgs/msg/FlsPing": """\
# One forward-looking sonar ping in the graphslam mission log's terms
# (docs/mission_log.md): its arrivals from contacts, one per resolved
# eigenray, and the bottom cells of its single-ping bathymetry.
std_msgs/Header header          # stamp: the ping's transmit time
float64[] two_way_time_s        # arrival two-way travel time (s)
float64[] elevation_rad         # arrival elevation at the sonar, positive up (rad)
float64[] bearing_rad           # from the vehicle heading, positive to starboard (rad)
float64[] sigma_time_s          # 1-sigma of two_way_time_s (s)
float64[] sigma_elevation_rad   # 1-sigma of elevation_rad (rad)
float64[] sigma_bearing_rad     # 1-sigma of bearing_rad (rad)
int64[] detection_id            # the sonar's track label, -1 when none
float64[] fan_two_way_time_s    # bottom cell two-way travel time (s)
float64[] fan_elevation_rad     # bottom cell elevation, positive up (rad)
float64[] fan_bearing_rad       # bottom cell bearing, positive to starboard (rad)
""",
    "graphslam_msgs/msg/SoundSpeed": """\
# Sound speed measured at the sonar array (a sound velocimeter).
std_msgs/Header header          # stamp: measurement time
float64 speed_mps               # sound speed (m/s)
""",
}

#: ``marine_acoustic_msgs`` (github apl-ocean-engineering/marine_msgs), the
#: fields of the messages an FLS's ``SonarDetections`` needs.
MARINE_ACOUSTIC_DEFINITIONS: dict[str, str] = {
    "marine_acoustic_msgs/msg/DetectionFlag": """\
uint8 DETECT_OK=0
uint8 DETECT_BAD_SONAR=1
uint8 DETECT_BAD_FILTER=2
uint8 DETECT_BAD_USER=4
uint8 flag
""",
    "marine_acoustic_msgs/msg/PingInfo": """\
float32 frequency
float32 sound_speed
float32[] tx_beamwidths
float32[] rx_beamwidths
""",
    "marine_acoustic_msgs/msg/SonarDetections": """\
std_msgs/Header header
marine_acoustic_msgs/PingInfo ping_info
marine_acoustic_msgs/DetectionFlag[] flags
float32[] two_way_travel_times
float32[] tx_delays
float32[] intensities
float32[] tx_angles
float32[] rx_angles
""",
}

_ODOMETRY = "nav_msgs/msg/Odometry"
_TWISTS = ("geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/TwistWithCovarianceStamped")
_IMU = "sensor_msgs/msg/Imu"
_PRESSURE = "sensor_msgs/msg/FluidPressure"
_FLOATS = ("std_msgs/msg/Float64", "std_msgs/msg/Float32")
_NAVSATFIX = "sensor_msgs/msg/NavSatFix"
_FLS_PING = "graphslam_msgs/msg/FlsPing"
_SOUND_SPEED = "graphslam_msgs/msg/SoundSpeed"
_SONAR_DETECTIONS = "marine_acoustic_msgs/msg/SonarDetections"

#: Hydrostatic depth from FluidPressure: d = (p − p_atm) / (ρ g); map keys and defaults.
PRESSURE_DEFAULTS = {
    "atmospheric_pressure_pa": 101_325.0,
    "water_density_kgm3": 1025.0,
    "gravity_mps2": 9.80665,
}

# ENU world <-> NED world coordinates (swap x, y; flip z), and body x-forward
# y-left z-up <-> x-forward y-right z-down: R_ned_frd = _ENU_NED @ R_enu_flu @ _FLU_FRD.
_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FLU_FRD = np.diag([1.0, -1.0, -1.0])

_SECTIONS = {
    "ins": {"topic", "velocity_frame", "attitude_topic"},
    "depth": {"topic"} | set(PRESSURE_DEFAULTS),
    "velocimeter": {"topic"},
    "navfix": {"topic", "sigma_m"},
    "fls": {
        "topic",
        "fan_topic",
        "elevation_sign",
        "sigma_time_s",
        "sigma_elevation_rad",
        "sigma_bearing_rad",
    },
}


def typestore(ros: int = 2):
    """A ``rosbags`` typestore: the standard messages, graphslam_msgs and marine_acoustic_msgs.

    ``ros=1``: ROS 1 Noetic's (``std_msgs/Header`` with ``seq``); ``ros=2``: Humble's.
    """
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    types = {}
    for name, text in {**MARINE_ACOUSTIC_DEFINITIONS, **MESSAGE_DEFINITIONS}.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


# -- attitude and frames ------------------------------------------------------------------


def _attitude_from_quaternions(q_xyzw: np.ndarray):
    """Heading, pitch, roll (rad; NED/FRD Tait-Bryan z-y-x) of ENU/FLU orientations."""
    r_enu_flu = Rotation.from_quat(q_xyzw).as_matrix()
    r = _ENU_NED @ r_enu_flu @ _FLU_FRD
    heading = np.arctan2(r[:, 1, 0], r[:, 0, 0])
    pitch = np.arcsin(np.clip(-r[:, 2, 0], -1.0, 1.0))
    roll = np.arctan2(r[:, 2, 1], r[:, 2, 2])
    if heading.size:
        heading = np.unwrap(heading)
        heading += -2.0 * np.pi * np.floor(heading[0] / (2.0 * np.pi))  # first in [0, 2π)
    return heading, pitch, roll, r_enu_flu


def _quaternions_from_attitude(heading, pitch, roll) -> np.ndarray:
    """ENU/FLU orientation quaternions (x, y, z, w) of NED/FRD heading, pitch, roll (rad)."""
    r_ned_frd = Rotation.from_euler("ZYX", np.column_stack([heading, pitch, roll])).as_matrix()
    r_enu_flu = _ENU_NED @ r_ned_frd @ _FLU_FRD
    return Rotation.from_matrix(r_enu_flu).as_quat()


# -- reading ------------------------------------------------------------------------------


class _Bag:
    """The messages of the mapped topics, deserialized, with their stamps in ns."""

    def __init__(self, path: Path, store):
        from rosbags.highlevel import AnyReader

        self.path = path
        self.name = path.name
        self.reader = AnyReader([path], default_typestore=store)

    def __enter__(self):
        try:
            self.reader.open()
        except Exception as error:  # rosbags raises its own types for unreadable bags
            raise ValueError(f"{self.name}: not a readable ROS 1 or ROS 2 bag ({error})") from None
        return self

    def __exit__(self, *exc):
        self.reader.close()

    def read(self, topic: str, types: tuple[str, ...], *, section: str):
        """[(header stamp or bag time in ns, bag time in ns, message)] of ``topic``."""
        connections = [c for c in self.reader.connections if c.topic == topic]
        if not connections:
            topics = sorted({c.topic for c in self.reader.connections})
            raise ValueError(
                f"map [{section}] topic '{topic}': not in {self.name} (its topics: "
                f"{', '.join(topics) or 'none'})"
            )
        for c in connections:
            if c.msgtype not in types:
                raise ValueError(
                    f"{self.name} topic '{topic}': message type {c.msgtype}, but [{section}] "
                    f"reads {' or '.join(types)}"
                )
        out = []
        for c, bag_ns, raw in self.reader.messages(connections=connections):
            msg = self.reader.deserialize(raw, c.msgtype)
            header = getattr(msg, "header", None)
            stamp = bag_ns if header is None else header.stamp.sec * 10**9 + header.stamp.nanosec
            out.append((int(stamp), int(bag_ns), msg))
        return connections[0].msgtype, out


def _seconds(stamps_ns, start_ns: int) -> np.ndarray:
    return np.array([(s - start_ns) / 1e9 for s in stamps_ns], dtype=float)


def _sorted(rows: list, origins: list[str]) -> tuple[list, list[str]]:
    order = sorted(range(len(rows)), key=lambda i: rows[i][0])  # stable: bag order at ties
    return [rows[i] for i in order], [origins[i] for i in order]


def _origin_text(bag: str, topic: str, k: int, stamp_ns: int) -> str:
    return f"{bag} topic '{topic}' message {k} (stamp {stamp_ns // 10**9}.{stamp_ns % 10**9:09d})"


def _check_section(name: str, section, source: str) -> Mapping:
    if not isinstance(section, Mapping):
        raise ValueError(f"{source} [{name}]: must be a table with a 'topic'")
    unknown = sorted(set(section) - _SECTIONS[name])
    if unknown:
        raise ValueError(
            f"{source} [{name}]: unknown key '{unknown[0]}' (known: {sorted(_SECTIONS[name])})"
        )
    if not isinstance(section.get("topic"), str):
        raise ValueError(f"{source} [{name}]: key 'topic' (a string) is missing")
    return section


def _read_map(map_path: Path) -> dict:
    try:
        document = tomllib.loads(map_path.read_bytes().decode("utf-8-sig"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"{map_path.name}: {error}") from None
    known = {"meta", "sensors", "casts", *_SECTIONS}
    unknown = sorted(set(document) - known)
    if unknown:
        raise ValueError(
            f"{map_path.name}: unknown table [{unknown[0]}] (known: {', '.join(sorted(known))})"
        )
    return document


def _ins(bag: _Bag, section: Mapping, start_ns: int):
    topic = section["topic"]
    msgtype, rows = bag.read(topic, (_ODOMETRY, *_TWISTS), section="ins")
    origins = [_origin_text(bag.name, topic, k, s) for k, (s, _, _) in enumerate(rows)]
    rows, origins = _sorted(rows, origins)
    default_frame = "body" if msgtype == _ODOMETRY else "enu"
    frame = section.get("velocity_frame", default_frame)
    if frame not in ("enu", "body"):
        raise ValueError(f"map [ins] velocity_frame: value '{frame}' is not 'enu' or 'body'")
    stamps = [s for s, _, _ in rows]
    if msgtype == _ODOMETRY:
        if "attitude_topic" in section:
            raise ValueError("map [ins] attitude_topic: Odometry carries its own orientation")
        q = [m.pose.pose.orientation for _, _, m in rows]
        v = [m.twist.twist.linear for _, _, m in rows]
        quats = np.array([[o.x, o.y, o.z, o.w] for o in q]).reshape(-1, 4)
    else:
        v = [(m.twist.twist if hasattr(m.twist, "twist") else m.twist).linear for _, _, m in rows]
        if "attitude_topic" not in section:
            raise ValueError(
                f"map [ins]: topic '{topic}' is a {msgtype.split('/')[-1]}, which has no "
                "attitude: give attitude_topic (sensor_msgs/msg/Imu)"
            )
        quats = _imu_at(bag, section["attitude_topic"], stamps)
    velocity = np.array([[w.x, w.y, w.z] for w in v], dtype=float).reshape(-1, 3)
    norms = np.linalg.norm(quats, axis=1)
    bad = np.flatnonzero(~(np.abs(norms - 1.0) < 1e-3))
    if bad.size:
        raise ValueError(
            f"{origins[bad[0]]}: orientation quaternion has norm {norms[bad[0]]:.6g}, not 1"
        )
    heading, pitch, roll, r_enu_flu = _attitude_from_quaternions(quats)
    if frame == "body":
        velocity = np.einsum("nij,nj->ni", r_enu_flu, velocity)
    table = InsTable(
        time_s=_seconds(stamps, start_ns),
        velocity_east_mps=velocity[:, 0],
        velocity_north_mps=velocity[:, 1],
        velocity_down_mps=-velocity[:, 2],
        heading_rad=heading,
        pitch_rad=pitch,
        roll_rad=roll,
    )
    return table, origins


def _imu_at(bag: _Bag, topic: str, stamps: list[int]) -> np.ndarray:
    """Imu orientations at ``stamps``: the same stamp, else slerp between the two around it."""
    _, rows = bag.read(topic, (_IMU,), section="ins attitude_topic")
    rows.sort(key=lambda r: r[0])
    imu_ns = np.array([s for s, _, _ in rows], dtype=np.int64)
    if not len(stamps):
        return np.zeros((0, 4))
    if not imu_ns.size:
        raise ValueError(f"{bag.name} topic '{topic}': no messages for the INS attitude")
    q = np.array([[m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w]
                  for _, _, m in rows])  # fmt: skip
    want = np.array(stamps, dtype=np.int64)
    outside = np.flatnonzero((want < imu_ns[0]) | (want > imu_ns[-1]))
    if outside.size:
        s = int(want[outside[0]])
        raise ValueError(
            f"{bag.name} topic '{topic}': no attitude around the velocity stamp "
            f"{s // 10**9}.{s % 10**9:09d} (Imu stamps span {imu_ns[0]}..{imu_ns[-1]} ns)"
        )
    from scipy.spatial.transform import Slerp

    exact = np.searchsorted(imu_ns, want)
    hit = imu_ns[np.minimum(exact, imu_ns.size - 1)] == want
    out = np.empty((want.size, 4))
    out[hit] = q[exact[hit]]
    if (~hit).any():
        unique, first = np.unique(imu_ns, return_index=True)
        slerp = Slerp((unique - unique[0]) / 1e9, Rotation.from_quat(q[first]))
        out[~hit] = slerp((want[~hit] - unique[0]) / 1e9).as_quat()
    return out


def _scalar_series(bag: _Bag, section: Mapping, name: str, start_ns: int):
    """(time_s, value, origins) of the depth or sound speed topic."""
    topic = section["topic"]
    types = (_PRESSURE, _ODOMETRY, *_FLOATS) if name == "depth" else (_SOUND_SPEED, *_FLOATS)
    msgtype, rows = bag.read(topic, types, section=name)
    origins = [_origin_text(bag.name, topic, k, s) for k, (s, _, _) in enumerate(rows)]
    rows, origins = _sorted(rows, origins)
    messages = [m for _, _, m in rows]
    if msgtype == _PRESSURE:
        c = {k: float(section.get(k, v)) for k, v in PRESSURE_DEFAULTS.items()}
        pressure = np.array([m.fluid_pressure for m in messages], dtype=float)
        values = (pressure - c["atmospheric_pressure_pa"]) / (
            c["water_density_kgm3"] * c["gravity_mps2"]
        )
    elif msgtype == _ODOMETRY:
        values = -np.array([m.pose.pose.position.z for m in messages], dtype=float)
    elif msgtype == _SOUND_SPEED:
        values = np.array([m.speed_mps for m in messages], dtype=float)
    else:
        values = np.array([m.data for m in messages], dtype=float)
    return _seconds([s for s, _, _ in rows], start_ns), values, origins


def _navfix(bag: _Bag, section: Mapping, meta: Mapping, start_ns: int):
    topic = section["topic"]
    _, rows = bag.read(topic, (_NAVSATFIX,), section="navfix")
    origins = [_origin_text(bag.name, topic, k, s) for k, (s, _, _) in enumerate(rows)]
    rows, origins = _sorted(rows, origins)
    kept = [i for i, (_, _, m) in enumerate(rows) if m.status.status >= 0]
    if len(kept) < len(rows):
        log.warning(
            "%s topic '%s': %d NavSatFix messages without a fix (status < 0) dropped",
            bag.name,
            topic,
            len(rows) - len(kept),
        )
    rows, origins = [rows[i] for i in kept], [origins[i] for i in kept]
    sigma = []
    for (_, _, m), where in zip(rows, origins, strict=True):
        if m.position_covariance_type == 0:  # COVARIANCE_TYPE_UNKNOWN
            if "sigma_m" not in section:
                raise ValueError(f"{where}: position covariance unknown; give map [navfix] sigma_m")
            sigma.append(float(section["sigma_m"]))
        else:
            cov = m.position_covariance
            sigma.append(math.sqrt(0.5 * (float(cov[0]) + float(cov[4]))))
    lat = np.array([m.latitude for _, _, m in rows], dtype=float)
    lon = np.array([m.longitude for _, _, m in rows], dtype=float)
    east, north = local_position(meta, lat, lon, source=f"{bag.name} topic '{topic}'")
    table = NavFixTable(
        time_s=_seconds([s for s, _, _ in rows], start_ns),
        east_m=east,
        north_m=north,
        sigma_m=sigma,
    )
    return table, origins


def _sonar_detections(msg, where: str) -> dict[str, np.ndarray]:
    """Good beams of a SonarDetections: two-way time, tx and rx angles (float64)."""
    n = len(msg.two_way_travel_times)
    fields = {"tx_angles": msg.tx_angles, "rx_angles": msg.rx_angles, "flags": msg.flags}
    for name, values in fields.items():
        if len(values) != n:
            raise ValueError(f"{where}: {name} has {len(values)} entries, two_way_travel_times {n}")
    delays = np.asarray(msg.tx_delays, dtype=float)
    if delays.size and np.any(delays != 0.0):
        raise ValueError(
            f"{where}: tx_delays {delays[delays != 0.0][0]!r} s: the log has one transmit "
            "time per ping (non-zero transmit delays are not supported)"
        )
    good = np.array([f.flag == 0 for f in msg.flags], dtype=bool)
    return {
        "two_way_time_s": np.asarray(msg.two_way_travel_times, dtype=float)[good],
        "tx": np.asarray(msg.tx_angles, dtype=float)[good],
        "rx": np.asarray(msg.rx_angles, dtype=float)[good],
    }


def _fls(bag: _Bag, section: Mapping, sensors: Mapping, start_ns: int):
    topic = section["topic"]
    msgtype, rows = bag.read(topic, (_FLS_PING, _SONAR_DETECTIONS), section="fls")
    origins = [_origin_text(bag.name, topic, k, s) for k, (s, _, _) in enumerate(rows)]
    rows, origins = _sorted(rows, origins)
    stamps = [s for s, _, _ in rows]
    det: dict[str, list] = {k: [] for k in DetectionTable.COLUMNS}
    fan: dict[str, list] = {k: [] for k in FanTable.COLUMNS}
    det_origin, fan_origin = [], []
    if msgtype == _FLS_PING:
        if "fan_topic" in section:
            raise ValueError("map [fls] fan_topic: an FlsPing carries its own fan")
        for k, ((_, _, m), where) in enumerate(zip(rows, origins, strict=True)):
            n = len(m.two_way_time_s)
            for name in ("two_way_time_s", "elevation_rad", "bearing_rad", "sigma_time_s",
                         "sigma_elevation_rad", "sigma_bearing_rad", "detection_id"):  # fmt: skip
                values = getattr(m, name)
                if len(values) != n:
                    raise ValueError(f"{where}: {name} has {len(values)} entries, expected {n}")
                det[name].append(np.asarray(values))
            det["ping_index"].append(np.full(n, k))
            det_origin += [f"{where} arrival {j}" for j in range(n)]
            n_fan = len(m.fan_two_way_time_s)
            for name in ("two_way_time_s", "elevation_rad", "bearing_rad"):
                values = getattr(m, "fan_" + name)
                if len(values) != n_fan:
                    raise ValueError(
                        f"{where}: fan_{name} has {len(values)} entries, expected {n_fan}"
                    )
                fan[name].append(np.asarray(values))
            fan["ping_index"].append(np.full(n_fan, k))
            fan_origin += [f"{where} fan cell {j}" for j in range(n_fan)]
    else:
        sign = section.get("elevation_sign")
        if sign not in (1, -1, 1.0, -1.0):
            raise ValueError(
                "map [fls] elevation_sign: SonarDetections has no elevation; give "
                "elevation_sign = 1 (elevation = +tx_angles, positive up) or -1"
            )
        fls_meta = sensors.get("fls", {})
        sigmas = {}
        for key in ("sigma_time_s", "sigma_elevation_rad", "sigma_bearing_rad"):
            value = section.get(key, fls_meta.get(key))
            if not isinstance(value, int | float) or not value > 0:
                raise ValueError(
                    f"map [fls] {key}: SonarDetections carries no sigmas; give a positive "
                    f"{key} in [fls] or [sensors.fls] (got {value!r})"
                )
            sigmas[key] = float(value)
        for k, ((_, _, m), where) in enumerate(zip(rows, origins, strict=True)):
            beams = _sonar_detections(m, where)
            n = beams["two_way_time_s"].size
            det["ping_index"].append(np.full(n, k))
            det["two_way_time_s"].append(beams["two_way_time_s"])
            det["elevation_rad"].append(float(sign) * beams["tx"])
            det["bearing_rad"].append(beams["rx"])
            for key, value in sigmas.items():
                det[key].append(np.full(n, value))
            det["detection_id"].append(np.full(n, -1))
            det_origin += [f"{where} beam {j}" for j in range(n)]
        if "fan_topic" in section:
            fan_topic = section["fan_topic"]
            _, fan_rows = bag.read(fan_topic, (_SONAR_DETECTIONS,), section="fls fan_topic")
            ping_of = {s: k for k, s in enumerate(stamps)}
            placed = []
            for j, (s, _, m) in enumerate(fan_rows):
                where = _origin_text(bag.name, fan_topic, j, s)
                if s not in ping_of:
                    raise ValueError(f"{where}: no ping of topic '{topic}' has this stamp")
                placed.append((ping_of[s], j, m, where))
            for k, _, m, where in sorted(placed, key=lambda p: (p[0], p[1])):
                beams = _sonar_detections(m, where)
                n = beams["two_way_time_s"].size
                fan["ping_index"].append(np.full(n, k))
                fan["two_way_time_s"].append(beams["two_way_time_s"])
                fan["elevation_rad"].append(float(sign) * beams["tx"])
                fan["bearing_rad"].append(beams["rx"])
                fan_origin += [f"{where} beam {i}" for i in range(n)]

    def joined(columns, cls):
        return cls(**{k: np.concatenate(v) if v else [] for k, v in columns.items()})

    pings = PingTable(time_s=_seconds(stamps, start_ns))
    return (
        (pings, origins),
        (joined(det, DetectionTable), det_origin),
        (joined(fan, FanTable), fan_origin),
    )


def _read(bag_path, map_path) -> tuple[MissionLog, dict[str, list[str]]]:
    bag_path, map_path = Path(bag_path), Path(map_path)
    if not bag_path.exists():
        raise ValueError(f"{bag_path}: no such bag (a ROS 1 .bag file or a ROS 2 bag folder)")
    document = _read_map(map_path)
    meta, sensors = read_metadata(document, source=map_path.name)
    sections = {
        name: _check_section(name, document[name], map_path.name)
        for name in _SECTIONS
        if name in document
    }
    tables = {}
    origins: dict[str, list[str]] = {}
    with _Bag(bag_path, typestore(2)) as bag:
        if "start_time_utc" in meta:
            start = start_of(meta, source=map_path.name)
        else:
            start = np.datetime64(bag.reader.start_time, "ns")
            meta["start_time_utc"] = str(start) + "Z"
            log.info("%s: start_time_utc from the bag's first message: %s", bag.name, start)
        start_ns = int(start.astype(np.int64))
        if "ins" in sections:
            tables["ins"], origins["ins"] = _ins(bag, sections["ins"], start_ns)
        for name, cls, column in (
            ("depth", DepthTable, "depth_m"),
            ("velocimeter", VelocimeterTable, "speed_mps"),
        ):
            if name in sections:
                time_s, values, origins[name] = _scalar_series(bag, sections[name], name, start_ns)
                tables[name] = cls(time_s=time_s, **{column: values})
        if "navfix" in sections:
            if "origin_latitude_deg" not in meta:
                _set_origin_from_first_fix(bag, sections["navfix"], meta)
            tables["navfix"], origins["navfix"] = _navfix(bag, sections["navfix"], meta, start_ns)
        if "fls" in sections:
            pings, det, fan = _fls(bag, sections["fls"], sensors, start_ns)
            (tables["pings"], origins["pings"]) = pings
            (tables["detections"], origins["detections"]) = det
            (tables["fan"], origins["fan"]) = fan
    casts = document.get("casts", [])
    if casts:
        columns, nodes = casts_from_files(
            casts, meta=meta, base=map_path.parent, source=map_path.name
        )
        tables["casts"], tables["cast_nodes"] = CastTable(**columns), CastNodeTable(**nodes)
        origins["casts"] = [f"{map_path.name} [[casts]] entry {k}" for k in range(len(casts))]
        origins["cast_nodes"] = [
            f"{map_path.name} [[casts]] entry {k}" for k in tables["cast_nodes"].cast_index
        ]
    empty = {
        "ins": InsTable, "depth": DepthTable, "velocimeter": VelocimeterTable,
        "navfix": NavFixTable, "pings": PingTable, "detections": DetectionTable,
        "fan": FanTable, "casts": CastTable, "cast_nodes": CastNodeTable,
    }  # fmt: skip
    for name, cls in empty.items():
        if name not in tables:
            tables[name] = cls.empty()
            log.info("%s: no topic for table '%s': empty", map_path.name, name)
    return MissionLog(meta=meta, sensors=sensors, **tables), origins


def _set_origin_from_first_fix(bag: _Bag, section: Mapping, meta: dict) -> None:
    _, rows = bag.read(section["topic"], (_NAVSATFIX,), section="navfix")
    fixes = sorted((s, m) for s, _, m in rows if m.status.status >= 0)
    if not fixes:
        raise ValueError(
            f"{bag.name} topic '{section['topic']}': no fix to put the origin at; give "
            "origin_latitude_deg and origin_longitude_deg in the map's [meta]"
        )
    meta["origin_latitude_deg"] = float(fixes[0][1].latitude)
    meta["origin_longitude_deg"] = float(fixes[0][1].longitude)
    log.info("%s: local frame origin at the first fix", bag.name)


def read_rosbag(bag_path, map_path) -> MissionLog:
    """The mission log that a bag and its map describe (not yet validated: :func:`import_rosbag`).

    Raises
    ------
    ValueError
        Naming the map key, or the bag, topic and message: a topic missing
        from the bag or of another message type, arrays of unequal length,
        a fix without covariance or sigma, attitude missing around a
        velocity, a fan message of no ping.
    """
    return _read(bag_path, map_path)[0]


def import_rosbag(bag_path, map_path, out) -> Path:
    """Read a bag with its map and write the mission log at ``out``; returns ``out``."""
    log_, origins = _read(bag_path, map_path)

    def origin(table: str, row: int) -> str | None:
        places = origins.get(table, [])
        return places[row] if row < len(places) else None

    return write_converted(log_, out, origin=origin)


# -- writing -------------------------------------------------------------------------------


def _stamp(store, start_ns: int, time_s: float, frame: str):
    ns = start_ns + round(float(time_s) * 1e9)
    time = store.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    header_type = store.types["std_msgs/msg/Header"]
    extra = {"seq": 0} if "seq" in header_type.__dataclass_fields__ else {}
    return ns, header_type(stamp=time, frame_id=frame, **extra)


def write_rosbag(
    log_: MissionLog,
    bag_path,
    map_path,
    *,
    ros: int = 2,
    ins: str = "odometry",
    fls: str = "graphslam_msgs",
) -> tuple[Path, Path]:
    """Write ``log_``'s measurements as a bag, with the map that reads it back and its cast files.

    Parameters
    ----------
    log_ : MissionLog
        Needs ``meta`` ``start_time_utc`` and the origin when it has fixes.
    bag_path : path
        ROS 1: a ``.bag`` file; ROS 2: a bag folder (sqlite3). Must not exist.
    map_path : path
        The map (TOML) to write; cast files go to ``casts/`` beside it.
    ros : {1, 2}
    ins : {"odometry", "twist+imu"}
        INS as ``nav_msgs/Odometry`` (body-frame twist) or as ENU
        ``TwistStamped`` plus ``sensor_msgs/Imu``.
    fls : {"graphslam_msgs", "marine_acoustic_msgs"}
        Pings as ``FlsPing``, or as ``SonarDetections`` (float32; track
        labels and per-row sigmas are lost: the map takes the first row's).

    Returns
    -------
    (bag_path, map_path)
    """
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import Writer as Writer2

    bag_path, map_path = Path(bag_path), Path(map_path)
    store = typestore(ros)
    meta = dict(log_.meta)
    start_ns = int(start_of(meta, source="log meta").astype(np.int64))
    messages: list[tuple[str, str, int, object]] = []  # topic, type, bag time ns, message
    topics: dict[str, dict] = {}
    T = store.types

    def vector(x, y, z):
        return T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

    def quaternion(q):
        return T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])

    def add(topic, msgtype, ns, msg):
        messages.append((topic, msgtype, ns, msg))

    zero6 = np.zeros(36)
    if len(log_.ins):
        t = log_.ins
        quats = _quaternions_from_attitude(t.heading_rad, t.pitch_rad, t.roll_rad)
        v_enu = np.column_stack([t.velocity_east_mps, t.velocity_north_mps, -t.velocity_down_mps])
        if ins == "odometry":
            r = Rotation.from_quat(quats).as_matrix()
            v_body = np.einsum("nji,nj->ni", r, v_enu)  # R^T v
            for k in range(len(t)):
                ns, header = _stamp(store, start_ns, t.time_s[k], "odom")
                pose = T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                    orientation=quaternion(quats[k]),
                )
                twist = T["geometry_msgs/msg/Twist"](
                    linear=vector(*v_body[k]), angular=vector(0, 0, 0)
                )
                msg = T[_ODOMETRY](
                    header=header,
                    child_frame_id="base_link",
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=zero6),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=zero6),
                )
                add("/ins/odometry", _ODOMETRY, ns, msg)
            topics["ins"] = {"topic": "/ins/odometry", "velocity_frame": "body"}
        elif ins == "twist+imu":
            zero9 = np.zeros(9)
            for k in range(len(t)):
                ns, header = _stamp(store, start_ns, t.time_s[k], "odom")
                twist = T["geometry_msgs/msg/Twist"](
                    linear=vector(*v_enu[k]), angular=vector(0, 0, 0)
                )
                add("/ins/velocity", _TWISTS[0], ns,
                    T[_TWISTS[0]](header=header, twist=twist))  # fmt: skip
                ns, header = _stamp(store, start_ns, t.time_s[k], "base_link")
                imu = T[_IMU](
                    header=header,
                    orientation=quaternion(quats[k]),
                    orientation_covariance=zero9,
                    angular_velocity=vector(0, 0, 0),
                    angular_velocity_covariance=zero9,
                    linear_acceleration=vector(0, 0, 0),
                    linear_acceleration_covariance=zero9,
                )
                add("/ins/imu", _IMU, ns, imu)
            topics["ins"] = {
                "topic": "/ins/velocity",
                "velocity_frame": "enu",
                "attitude_topic": "/ins/imu",
            }
        else:
            raise ValueError(f"write_rosbag: ins = {ins!r} is not 'odometry' or 'twist+imu'")
    if len(log_.depth):
        c = PRESSURE_DEFAULTS
        for time_s, depth in zip(log_.depth.time_s, log_.depth.depth_m, strict=True):
            ns, header = _stamp(store, start_ns, time_s, "pressure")
            p = c["atmospheric_pressure_pa"] + c["water_density_kgm3"] * c["gravity_mps2"] * depth
            add("/depth/pressure", _PRESSURE, ns,
                T[_PRESSURE](header=header, fluid_pressure=float(p), variance=0.0))  # fmt: skip
        topics["depth"] = {"topic": "/depth/pressure", **PRESSURE_DEFAULTS}
    if len(log_.velocimeter):
        v = log_.velocimeter
        for time_s, speed in zip(v.time_s, v.speed_mps, strict=True):
            ns, header = _stamp(store, start_ns, time_s, "velocimeter")
            add("/sound_speed", _SOUND_SPEED, ns,
                T[_SOUND_SPEED](header=header, speed_mps=float(speed)))  # fmt: skip
        topics["velocimeter"] = {"topic": "/sound_speed"}
    if len(log_.navfix):
        f = log_.navfix
        lat, lon = geodetic_from_local(
            f.east_m,
            f.north_m,
            origin_latitude_deg=meta["origin_latitude_deg"],
            origin_longitude_deg=meta["origin_longitude_deg"],
        )
        for k in range(len(f)):
            ns, header = _stamp(store, start_ns, f.time_s[k], "gps")
            s2 = float(f.sigma_m[k]) ** 2
            msg = T[_NAVSATFIX](
                header=header,
                status=T["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
                latitude=float(lat[k]),
                longitude=float(lon[k]),
                altitude=0.0,
                position_covariance=np.array([s2, 0, 0, 0, s2, 0, 0, 0, s2], dtype=float),
                position_covariance_type=2,  # COVARIANCE_TYPE_DIAGONAL_KNOWN
            )
            add("/gps/fix", _NAVSATFIX, ns, msg)
        topics["navfix"] = {"topic": "/gps/fix"}
    if len(log_.pings):
        _write_pings(log_, store, start_ns, fls, add, topics)
    map_path.parent.mkdir(parents=True, exist_ok=True)
    casts = _write_cast_files(log_, map_path)

    if ros == 1:
        writer = Writer1(bag_path)
    else:
        writer = Writer2(bag_path, version=9)
    messages.sort(key=lambda m: m[2])  # stable: the order above at equal times
    with writer:
        connections = {}
        for topic, msgtype, ns, msg in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            data = (
                store.serialize_ros1(msg, msgtype)
                if ros == 1
                else store.serialize_cdr(msg, msgtype)
            )
            writer.write(connections[topic], ns, data)

    document: dict[str, Mapping] = {"meta": meta}
    document.update({f"sensors.{name}": dict(v) for name, v in log_.sensors.items()})
    document.update(topics)
    text = toml_document(
        document,
        header=f"Map of {bag_path.name} (written by write_rosbag; docs/import.md)",
        arrays={"casts": casts},
    )
    map_path.write_text(text, encoding="utf-8")
    return bag_path, map_path


def _write_pings(log_, store, start_ns, fls, add, topics) -> None:
    T = store.types
    det, fan = log_.detections, log_.fan
    det_rows = np.searchsorted(det.ping_index, np.arange(len(log_.pings) + 1))
    fan_rows = np.searchsorted(fan.ping_index, np.arange(len(log_.pings) + 1))
    if fls == "graphslam_msgs":
        for k, time_s in enumerate(log_.pings.time_s):
            ns, header = _stamp(store, start_ns, time_s, "fls")
            d = slice(det_rows[k], det_rows[k + 1])
            f = slice(fan_rows[k], fan_rows[k + 1])
            msg = T[_FLS_PING](
                header=header,
                two_way_time_s=det.two_way_time_s[d].copy(),
                elevation_rad=det.elevation_rad[d].copy(),
                bearing_rad=det.bearing_rad[d].copy(),
                sigma_time_s=det.sigma_time_s[d].copy(),
                sigma_elevation_rad=det.sigma_elevation_rad[d].copy(),
                sigma_bearing_rad=det.sigma_bearing_rad[d].copy(),
                detection_id=det.detection_id[d].copy(),
                fan_two_way_time_s=fan.two_way_time_s[f].copy(),
                fan_elevation_rad=fan.elevation_rad[f].copy(),
                fan_bearing_rad=fan.bearing_rad[f].copy(),
            )
            add("/fls/pings", _FLS_PING, ns, msg)
        topics["fls"] = {"topic": "/fls/pings"}
        return
    if fls != "marine_acoustic_msgs":
        raise ValueError(
            f"write_rosbag: fls = {fls!r} is not 'graphslam_msgs' or 'marine_acoustic_msgs'"
        )
    flag = T["marine_acoustic_msgs/msg/DetectionFlag"]
    info = T["marine_acoustic_msgs/msg/PingInfo"](
        frequency=0.0, sound_speed=0.0, tx_beamwidths=np.zeros(0, np.float32),
        rx_beamwidths=np.zeros(0, np.float32),
    )  # fmt: skip

    def detections(header, tw, el, br):
        n = len(tw)
        return T[_SONAR_DETECTIONS](
            header=header,
            ping_info=info,
            flags=[flag(flag=0) for _ in range(n)],
            two_way_travel_times=np.asarray(tw, np.float32),
            tx_delays=np.zeros(n, np.float32),
            intensities=np.zeros(n, np.float32),
            tx_angles=np.asarray(el, np.float32),
            rx_angles=np.asarray(br, np.float32),
        )

    for k, time_s in enumerate(log_.pings.time_s):
        ns, header = _stamp(store, start_ns, time_s, "fls")
        d = slice(det_rows[k], det_rows[k + 1])
        f = slice(fan_rows[k], fan_rows[k + 1])
        add(
            "/fls/detections",
            _SONAR_DETECTIONS,
            ns,
            detections(header, det.two_way_time_s[d], det.elevation_rad[d], det.bearing_rad[d]),
        )
        add(
            "/fls/bottom",
            _SONAR_DETECTIONS,
            ns,
            detections(header, fan.two_way_time_s[f], fan.elevation_rad[f], fan.bearing_rad[f]),
        )
        # fmt: skip
    topics["fls"] = {"topic": "/fls/detections", "fan_topic": "/fls/bottom", "elevation_sign": 1}
    if len(det):
        topics["fls"].update(
            sigma_time_s=float(det.sigma_time_s[0]),
            sigma_elevation_rad=float(det.sigma_elevation_rad[0]),
            sigma_bearing_rad=float(det.sigma_bearing_rad[0]),
        )


def _write_cast_files(log_: MissionLog, map_path: Path) -> list[dict]:
    """Each cast as ``casts/cast_NNN.csv`` beside the map; the ``[[casts]]`` entries."""
    entries = []
    if not len(log_.casts):
        return entries
    folder = map_path.parent / "casts"
    folder.mkdir(exist_ok=True)
    nodes = log_.cast_nodes
    for i in range(len(log_.casts)):
        rows = nodes.cast_index == i
        name = f"cast_{i:03d}.csv"
        lines = ["depth_m,speed_mps"] + [
            f"{z!r},{c!r}" for z, c in zip(nodes.depth_m[rows].tolist(),
                                           nodes.speed_mps[rows].tolist(), strict=True)
        ]  # fmt: skip
        (folder / name).write_text("\n".join(lines) + "\n", encoding="utf-8")
        entries.append(
            {
                "file": f"casts/{name}",
                "group": str(log_.casts.group[i]),
                "east_m": float(log_.casts.east_m[i]),
                "north_m": float(log_.casts.north_m[i]),
                "time_s": float(log_.casts.time_s[i]),
            }
        )
    return entries
