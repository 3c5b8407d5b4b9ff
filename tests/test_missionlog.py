"""Mission log file format: exact round trip, deterministic bytes, truth kept apart, validation.

Every error test damages one thing in a file the writer produced (with h5py,
or by rewriting the groups with xarray) and checks that the message names the
file, the table, the row and the field.
"""

from __future__ import annotations

import dataclasses
import re
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import xarray as xr

from graphslam.missionlog import (
    FORMAT_VERSION,
    MEASUREMENT_TABLES,
    AssociationTruth,
    CastNodeTable,
    CastTable,
    ContactTruth,
    DepthTable,
    DetectionTable,
    FanTable,
    InsTable,
    MissionLog,
    NavFixTable,
    PingTable,
    TrackTruth,
    Truth,
    VelocimeterTable,
    read_log,
    write_log,
)

DOC = Path(__file__).resolve().parents[1] / "docs" / "mission_log.md"

N_PINGS = 5
SSP_DEPTH_M = np.array([0.0, 20.0, 50.0, 100.0, 250.0])


def make_log(seed: int = 11, *, with_truth: bool = True) -> MissionLog:
    """A small simulated-looking log: 5 pings, multipath, fan cells, 4 casts in 2 groups, truth."""
    rng = np.random.default_rng(seed)
    t_ins = np.arange(0.0, 10.0, 0.5)
    n_ins = t_ins.size
    ins = InsTable(
        time_s=t_ins,
        velocity_east_mps=1.5 + 0.01 * rng.standard_normal(n_ins),
        velocity_north_mps=0.2 + 0.01 * rng.standard_normal(n_ins),
        velocity_down_mps=0.001 * rng.standard_normal(n_ins),
        heading_rad=np.full(n_ins, 1.4) + 0.001 * rng.standard_normal(n_ins),
        pitch_rad=0.01 * rng.standard_normal(n_ins),
        roll_rad=0.01 * rng.standard_normal(n_ins),
    )
    t_depth = np.arange(0.0, 10.0, 1.0)
    depth = DepthTable(time_s=t_depth, depth_m=60.0 + 0.1 * rng.standard_normal(t_depth.size))
    velocimeter = VelocimeterTable(
        time_s=t_depth, speed_mps=1508.0 + 0.05 * rng.standard_normal(t_depth.size)
    )
    navfix = NavFixTable(
        time_s=np.array([0.0, 0.0, 9.5]),  # two fixes at the same time: non-decreasing is enough
        east_m=np.array([0.0, 0.3, 14.1]),
        north_m=np.array([0.0, -0.2, 1.9]),
        sigma_m=np.array([2.0, 5.0, 2.0]),
    )
    t_ping = np.sort(rng.uniform(0.0, 10.0, N_PINGS))
    pings = PingTable(time_s=t_ping)
    # per ping: contact 1 on two branches (multipath), contact 2 once, ping 3 a false alarm
    ping_index, contact, branch, det_id = [], [], [], []
    for k in range(N_PINGS):
        for c, b in ((1, "direct"), (1, "turning-1"), (2, "direct")):
            ping_index.append(k)
            contact.append(c)
            branch.append(b)
            det_id.append(10 + c)
        if k == 3:
            ping_index.append(k)
            contact.append(-1)
            branch.append("")
            det_id.append(-1)
    n_det = len(ping_index)
    detections = DetectionTable(
        ping_index=ping_index,
        two_way_time_s=rng.uniform(1.0, 2.5, n_det),
        elevation_rad=rng.uniform(-0.5, 0.2, n_det),
        bearing_rad=rng.uniform(-0.4, 0.4, n_det),
        sigma_time_s=np.full(n_det, 1e-4),
        sigma_elevation_rad=np.full(n_det, np.deg2rad(0.5)),
        sigma_bearing_rad=np.full(n_det, np.deg2rad(0.3)),
        detection_id=det_id,
    )
    cells = 3
    n_fan = N_PINGS * cells
    fan = FanTable(
        ping_index=np.repeat(np.arange(N_PINGS), cells),
        two_way_time_s=rng.uniform(0.5, 2.5, n_fan),
        elevation_rad=rng.uniform(-0.5, -0.1, n_fan),
        bearing_rad=np.tile([-0.3, 0.0, 0.3], N_PINGS),
    )
    casts = CastTable(
        time_s=np.array([-86400.0 * 30, 5.0, -3600.0, 2.0]),  # catalogue: any time order
        east_m=rng.uniform(-5e3, 5e3, 4),
        north_m=rng.uniform(-5e3, 5e3, 4),
        group=["shelf", "shelf", "slope Ø", "slope Ø"],
    )
    node_depth = np.array([0.0, 30.0, 80.0, 200.0])
    cast_index = np.repeat(np.arange(4), node_depth.size)
    cast_nodes = CastNodeTable(
        cast_index=cast_index,
        depth_m=np.tile(node_depth, 4),
        speed_mps=1500.0 + rng.uniform(-5.0, 5.0, cast_index.size),
    )
    meta = {
        "origin_latitude_deg": 43.0125,
        "origin_longitude_deg": 9.85,
        "start_time_utc": "2024-06-01T08:00:00Z",
        "scenario": "unit-test",
        "seed": seed,
        "description": "synthetic log for the format tests (Ø, µ: non-ASCII on purpose)",
    }
    sensors = {
        "fls": {"sigma_time_s": 1e-4, "max_range_m": 2000.0, "n_beams": 256, "model": "test"},
        "ins": {"velocity_bias_sigma_mps": 0.02},
        "depth": {"sigma_m": 0.1},
    }
    truth = None
    if with_truth:
        ssp_truth = 1500.0 + rng.uniform(-3.0, 3.0, (N_PINGS, SSP_DEPTH_M.size))
        ssp_truth[2:, -1] = np.nan  # the simulator's "profile ends above this depth"
        truth = Truth(
            track=TrackTruth(
                time_s=t_ping,
                east_m=1.5 * t_ping,
                north_m=0.2 * t_ping,
                depth_m=np.full(N_PINGS, 60.0),
                heading_rad=np.full(N_PINGS, 1.4),
                bias_east_mps=np.full(N_PINGS, 0.01),
                bias_north_mps=np.full(N_PINGS, -0.005),
            ),
            contacts=ContactTruth(
                contact_id=[1, 2],
                east_m=[1800.0, 1900.0],
                north_m=[50.0, -120.0],
                depth_m=[207.6, 198.0],
            ),
            association=AssociationTruth(contact_id=contact, branch=branch),
            ssp_depth_m=SSP_DEPTH_M,
            ssp_speed_mps=ssp_truth,
            fan_east_m=rng.uniform(0.0, 2000.0, n_fan),
            fan_north_m=rng.uniform(-500.0, 500.0, n_fan),
            fan_depth_m=rng.uniform(150.0, 250.0, n_fan),
        )
    return MissionLog(
        meta=meta,
        sensors=sensors,
        ins=ins,
        depth=depth,
        velocimeter=velocimeter,
        navfix=navfix,
        pings=pings,
        detections=detections,
        fan=fan,
        casts=casts,
        cast_nodes=cast_nodes,
        truth=truth,
    )


def empty_log(*, with_truth: bool) -> MissionLog:
    truth = None
    if with_truth:
        truth = Truth(
            track=TrackTruth.empty(),
            contacts=ContactTruth.empty(),
            association=AssociationTruth.empty(),
            ssp_depth_m=SSP_DEPTH_M,
            ssp_speed_mps=np.zeros((0, SSP_DEPTH_M.size)),
        )
    return MissionLog(
        meta={"scenario": "empty"},
        sensors={},
        truth=truth,
        **{name: cls.empty() for name, cls in MEASUREMENT_TABLES.items()},
    )


# -- comparison helpers ----------------------------------------------------------


def assert_same_column(a: np.ndarray, b: np.ndarray, what: str) -> None:
    assert a.dtype.kind == b.dtype.kind, what
    assert a.shape == b.shape, what
    if a.dtype.kind == "U":
        assert a.tolist() == b.tolist(), what
    else:
        assert a.dtype == b.dtype, what
        assert a.tobytes() == b.tobytes(), what  # bit for bit, -0.0 and all


def assert_same_mapping(a, b, what: str) -> None:
    assert set(a) == set(b), what
    for key in a:
        if hasattr(a[key], "keys"):
            assert_same_mapping(a[key], b[key], f"{what}[{key}]")
        else:
            assert type(a[key]) is type(b[key]), f"{what}[{key}]: {a[key]!r} vs {b[key]!r}"
            assert a[key] == b[key], f"{what}[{key}]"


def assert_same_log(a: MissionLog, b: MissionLog) -> None:
    assert_same_mapping(a.meta, b.meta, "meta")
    assert_same_mapping(a.sensors, b.sensors, "sensors")
    for name, table in a.tables().items():
        for field, values in table.columns().items():
            assert_same_column(values, getattr(b, name).columns()[field], f"{name}.{field}")
    assert (a.truth is None) == (b.truth is None)
    if a.truth is not None:
        for part in ("track", "contacts", "association"):
            for field, values in getattr(a.truth, part).columns().items():
                other = getattr(b.truth, part).columns()[field]
                assert_same_column(values, other, f"truth.{part}.{field}")
        for name in ("ssp_depth_m", "ssp_speed_mps", "fan_east_m", "fan_north_m", "fan_depth_m"):
            assert_same_column(getattr(a.truth, name), getattr(b.truth, name), f"truth.{name}")


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> bytes:
    """The bytes of ``make_log()`` written once (writing costs ~0.3 s of library overhead)."""
    return write_log(make_log(), tmp_path_factory.mktemp("pristine") / "mission.nc").read_bytes()


@pytest.fixture
def log_file(tmp_path, pristine) -> Path:
    """A fresh copy of the written ``make_log()``, for one test to damage."""
    path = tmp_path / "mission.nc"
    path.write_bytes(pristine)
    return path


def mutate(path: Path, change) -> Path:
    """Apply ``change(h5py.File)`` to the file in place."""
    with h5py.File(path, "r+") as f:
        change(f)
    return path


def set_values(group: str, field: str, index, value):
    def change(f):
        data = f[group][field][...]
        data[index] = value
        f[group][field][...] = data

    return change


def set_attr(obj: str, key: str, value):
    def change(f):
        f[obj].attrs[key] = value

    return change


def replace_dataset(group: str, field: str, transform):
    """A hand-made variant: the variable replaced by ``transform(values)``, same attributes."""

    def change(f):
        old = f[group][field]
        text = h5py.check_string_dtype(old.dtype) is not None
        values = old.asstr()[...] if text else old[...]
        attrs = {k: v for k, v in old.attrs.items() if not k.isupper() and not k.startswith("_")}
        data = np.asarray(transform(values))
        if data.dtype.kind in "OU":
            data = data.astype(object)
        del f[group][field]
        new = f[group].create_dataset(
            field, data=data, dtype=h5py.string_dtype() if data.dtype.kind == "O" else None
        )
        new.attrs.update(attrs)

    return change


def message(path: Path, table: str, field: str, row: int | None = None) -> str:
    """A regex: file, table, row and field in the order the messages use."""
    row_part = f" row {row}" if row is not None else ""
    return re.escape(f"{path}: table '{table}'{row_part} field '{field}'")


# -- round trip and determinism ---------------------------------------------------


@pytest.mark.parametrize(
    ("build", "with_truth"),
    [
        pytest.param(lambda: make_log(), True, id="full-with-truth"),
        pytest.param(lambda: make_log(with_truth=False), True, id="full-no-truth"),
        pytest.param(lambda: empty_log(with_truth=False), True, id="empty"),
        pytest.param(lambda: empty_log(with_truth=True), True, id="empty-with-truth"),
        pytest.param(lambda: make_log(), False, id="full-default-reader"),
    ],
)
def test_round_trip_is_exact(tmp_path, build, with_truth):
    log = build()
    back = read_log(write_log(log, tmp_path / "log.nc"), with_truth=with_truth)
    assert_same_log(log if with_truth else log.without_truth(), back)


def test_round_trip_keeps_sizes_and_types(log_file):
    log = make_log()
    back = read_log(log_file, with_truth=True)
    assert len(back.detections) == len(log.detections) == 16
    assert len(back.fan) == 15
    assert back.truth.ssp_speed_mps.shape == (N_PINGS, SSP_DEPTH_M.size)
    assert back.detections.ping_index.dtype == np.int64
    assert back.ins.time_s.dtype == np.float64
    assert back.casts.group.tolist() == ["shelf", "shelf", "slope Ø", "slope Ø"]
    assert back.truth.association.branch.tolist()[:3] == ["direct", "turning-1", "direct"]
    assert isinstance(back.meta["seed"], int)
    assert isinstance(back.meta["origin_latitude_deg"], float)
    assert isinstance(back.sensors["fls"]["n_beams"], int)
    assert back.meta["description"] == log.meta["description"]
    # the cast catalogue is out of time order on purpose and stays so
    assert back.casts.time_s.tolist() == log.casts.time_s.tolist()
    assert len(back.cast_profiles()) == 4


def test_same_log_gives_identical_bytes(tmp_path):
    first = write_log(make_log(), tmp_path / "a.nc")
    time.sleep(1.1)  # HDF5 object timestamps have 1 s resolution
    second = write_log(make_log(), tmp_path / "b.nc")
    assert first.read_bytes() == second.read_bytes()
    # a log read back and written again is the same file too
    third = write_log(read_log(first, with_truth=True), tmp_path / "c.nc")
    assert first.read_bytes() == third.read_bytes()
    # without truth: the same file minus the truth tree, and deterministic as well
    fourth = write_log(make_log().without_truth(), tmp_path / "d.nc")
    fifth = write_log(read_log(first), tmp_path / "e.nc")
    assert fourth.read_bytes() == fifth.read_bytes()
    assert len(fourth.read_bytes()) < len(first.read_bytes())


def test_no_object_stores_a_timestamp(log_file):
    times = {}

    def visit(name, obj):
        info = h5py.h5o.get_info(obj.id)
        times[name] = (info.atime, info.mtime, info.ctime, info.btime)

    with h5py.File(log_file, "r") as f:
        visit("/", f)
        f.visititems(visit)
    assert len(times) > 30
    assert {name for name, t in times.items() if any(t)} == set()


def test_write_replaces_an_existing_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "log.nc"
    path.write_text("old content")
    write_log(make_log(), path)
    assert read_log(path).meta["scenario"] == "unit-test"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.nc"]


# -- truth kept apart ----------------------------------------------------------------


def test_default_reader_drops_truth_and_without_truth_drops_it(log_file):
    log = make_log()
    assert log.truth is not None
    assert log.without_truth().truth is None
    assert_same_log(log.without_truth(), read_log(log_file))
    assert read_log(log_file).truth is None
    assert read_log(log_file, with_truth=True).truth is not None


def test_default_reader_never_touches_the_truth_group(log_file):
    def damage_truth(f):
        f["truth/track/east_m"].attrs["units"] = "km"
        del f["truth/ssp/speed_mps"]

    mutate(log_file, damage_truth)
    log = read_log(log_file)
    assert log.truth is None
    assert len(log.detections) == 16
    with pytest.raises(ValueError, match=message(log_file, "truth/track", "east_m")) as info:
        read_log(log_file, with_truth=True)
    assert "units 'km', expected 'm'" in str(info.value)


def test_default_reader_reads_a_log_whose_truth_is_gone_or_garbage(log_file, pristine):
    mutate(log_file, lambda f: f["truth"].__delitem__("contacts"))
    assert len(read_log(log_file).fan) == 15
    with pytest.raises(
        ValueError, match=re.escape(f"{log_file}: table 'truth/contacts': group '/truth/contacts'")
    ):
        read_log(log_file, with_truth=True)

    log_file.write_bytes(pristine)

    def garbage(f):
        del f["truth"]
        f["truth"] = np.frombuffer(b"not a truth tree", dtype=np.uint8)

    mutate(log_file, garbage)
    assert len(read_log(log_file).fan) == 15
    with pytest.raises(ValueError, match=re.escape(f"{log_file}: '/truth' is not a group")):
        read_log(log_file, with_truth=True)


def test_with_truth_on_a_file_without_truth_gives_none(tmp_path):
    path = write_log(make_log(with_truth=False), tmp_path / "real.nc")
    with h5py.File(path, "r") as f:
        assert "truth" not in f
    assert read_log(path, with_truth=True).truth is None


@pytest.mark.parametrize(
    ("change", "table", "field", "row", "detail"),
    [
        pytest.param(
            set_values("truth/association", "contact_id", 4, 7),
            "truth/association",
            "contact_id",
            4,
            "neither -1 nor a contact_id",
            id="unknown-contact",
        ),
        pytest.param(
            set_values("truth/contacts", "contact_id", 1, 1),
            "truth/contacts",
            "contact_id",
            1,
            "must be unique",
            id="duplicate-contact",
        ),
        pytest.param(
            set_values("truth/track", "time_s", 2, -1.0),
            "truth/track",
            "time_s",
            2,
            "non-decreasing",
            id="track-time-backwards",
        ),
        pytest.param(
            set_values("truth/ssp", "speed_mps", (3, 2), np.inf),
            "truth/ssp",
            "speed_mps",
            3,
            "value inf (depth index 2) is not finite",
            id="ssp-inf",
        ),
        pytest.param(
            set_values("truth/ssp", "depth_m", 2, 20.0),
            "truth/ssp",
            "depth_m",
            2,
            "strictly increasing",
            id="ssp-grid",
        ),
        pytest.param(
            set_values("truth/fan", "depth_m", 14, np.inf),
            "truth/fan",
            "depth_m",
            14,
            "value inf is not finite",
            id="fan-inf",
        ),
    ],
)
def test_truth_errors_name_the_truth_table(log_file, change, table, field, row, detail):
    mutate(log_file, change)
    read_log(log_file)  # estimators are not affected
    with pytest.raises(ValueError, match=message(log_file, table, field, row)) as info:
        read_log(log_file, with_truth=True)
    assert detail in str(info.value)


def test_truth_row_counts_must_match_the_measurements(log_file, pristine):
    for field in AssociationTruth.COLUMNS:
        mutate(log_file, replace_dataset("truth/association", field, lambda v: v[:1]))
    read_log(log_file)
    with pytest.raises(ValueError, match=message(log_file, "truth/association", "contact_id")) as e:
        read_log(log_file, with_truth=True)
    assert "has 1 rows, expected 16 (one per row of table 'detections')" in str(e.value)

    log_file.write_bytes(pristine)
    mutate(log_file, replace_dataset("truth/ssp", "speed_mps", lambda v: v[:-1]))
    with pytest.raises(ValueError, match=message(log_file, "truth/ssp", "speed_mps")) as e:
        read_log(log_file, with_truth=True)
    assert "has shape (4, 5), expected (5, 5)" in str(e.value)


# -- readable by other tools ------------------------------------------------------


def test_plain_xarray_opens_a_group_with_units(log_file):
    log = make_log()
    with xr.open_dataset(log_file, group="ins", engine="h5netcdf") as ds:
        assert ds.sizes["sample"] == len(log.ins)
        for field, (unit, _) in InsTable.COLUMNS.items():
            assert ds[field].attrs["units"] == unit
            assert ds[field].attrs["long_name"]
        np.testing.assert_array_equal(ds["velocity_east_mps"].values, log.ins.velocity_east_mps)
    with xr.open_dataset(log_file, group="cast_nodes", engine="h5netcdf") as ds:
        assert ds["depth_m"].attrs["positive"] == "down"
        assert ds["speed_mps"].attrs["standard_name"] == "speed_of_sound_in_sea_water"
        assert ds["cast_index"].attrs["units"] == "1"
    with xr.open_dataset(log_file, engine="h5netcdf") as root:
        assert root.attrs["format"] == "graphslam-mission-log"
        assert root.attrs["format_version"] == FORMAT_VERSION
        assert root.attrs["Conventions"].startswith("CF-")
        assert root.attrs["scenario"] == "unit-test"
    with xr.open_dataset(log_file, group="truth/ssp", engine="h5netcdf") as ds:
        assert ds["speed_mps"].dims == ("ping", "depth")


def test_netcdf_c_library_reads_the_file(tmp_path, log_file):
    netCDF4 = pytest.importorskip("netCDF4")
    empty = write_log(empty_log(with_truth=True), tmp_path / "empty.nc")
    with netCDF4.Dataset(log_file) as ds:
        assert set(MEASUREMENT_TABLES) | {"sensors", "truth"} == set(ds.groups)
        det = ds["detections"]
        assert det["elevation_rad"].units == "rad"
        assert len(det.dimensions["arrival"]) == 16
        np.testing.assert_array_equal(det["ping_index"][:], make_log().detections.ping_index)
        assert ds["sensors"]["fls"].getncattr("n_beams") == 256
    with netCDF4.Dataset(empty) as ds:
        assert len(ds["fan"].dimensions["cell"]) == 0
        assert ds["truth"]["ssp"]["speed_mps"].shape == (0, SSP_DEPTH_M.size)


# -- reader errors ----------------------------------------------------------------


def test_not_a_netcdf_file(tmp_path):
    path = tmp_path / "notes.nc"
    path.write_text("depth_m,speed_mps\n0,1500\n")
    with pytest.raises(ValueError, match=re.escape(f"{path}: not a NetCDF-4/HDF5 file")):
        read_log(path)


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.nc"):
        read_log(tmp_path / "nope.nc")


def test_hdf5_file_that_is_not_a_mission_log(tmp_path):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f["x"] = np.arange(3)
    with pytest.raises(ValueError, match=re.escape(f"{path}: not a graphslam mission log")):
        read_log(path)


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        pytest.param(
            set_attr("/", "format_version", "2.0"),
            "unknown version 2.0 (this reader knows 1.1)",
            id="version-2.0",
        ),
        pytest.param(
            set_attr("/", "format_version", "one"),
            "unknown version one (this reader knows 1.1)",
            id="version-garbage",
        ),
        pytest.param(
            lambda f: f.attrs.__delitem__("format_version"),
            "root attribute 'format_version' is missing",
            id="version-missing",
        ),
        pytest.param(
            lambda f: f.attrs.__delitem__("format"),
            "not a graphslam mission log (root attribute 'format' is missing)",
            id="format-missing",
        ),
        pytest.param(
            set_attr("/", "format", "someone-elses-log"),
            "root attribute 'format' is 'someone-elses-log'",
            id="format-other",
        ),
    ],
)
def test_format_and_version(log_file, change, expected):
    mutate(log_file, change)
    with pytest.raises(ValueError, match=re.escape(f"{log_file}: ") + ".*" + re.escape(expected)):
        read_log(log_file)


def test_newer_minor_version_is_read(log_file, caplog):
    def add_future_content(f):
        f.attrs["format_version"] = "1.7"
        f["ins"].create_dataset("temperature_degc", data=np.zeros(20))
        f.create_group("products")

    mutate(log_file, add_future_content)
    with caplog.at_level("INFO", logger="graphslam.missionlog.io"):
        log = read_log(log_file)
    assert_same_log(make_log().without_truth(), log)
    assert "newer than 1.1" in caplog.text


def test_missing_group(log_file):
    mutate(log_file, lambda f: f.__delitem__("fan"))
    with pytest.raises(ValueError, match=re.escape(f"{log_file}: table 'fan': group '/fan'")):
        read_log(log_file)


def test_missing_sensors_group(log_file):
    mutate(log_file, lambda f: f.__delitem__("sensors"))
    with pytest.raises(ValueError, match=re.escape(f"{log_file}: group '/sensors' is missing")):
        read_log(log_file)


def test_missing_variable(log_file):
    mutate(log_file, lambda f: f["ins"].__delitem__("pitch_rad"))
    with pytest.raises(ValueError, match=message(log_file, "ins", "pitch_rad") + ": variable is"):
        read_log(log_file)


@pytest.mark.parametrize(
    ("group", "field", "units", "expected"),
    [
        pytest.param("depth", "depth_m", "km", "units 'km', expected 'm'", id="depth-km"),
        pytest.param("pings", "time_s", "ms", "units 'ms', expected 's'", id="time-ms"),
        pytest.param(
            "velocimeter", "speed_mps", "m/s", "units 'm/s', expected 'm s-1'", id="speed-m/s"
        ),
        pytest.param("detections", "elevation_rad", "degree", "expected 'rad'", id="elevation-deg"),
        pytest.param("casts", "group", "1", "units '1', expected no units", id="text-with-unit"),
    ],
)
def test_wrong_units(log_file, group, field, units, expected):
    mutate(log_file, set_attr(f"{group}/{field}", "units", units))
    with pytest.raises(ValueError, match=message(log_file, group, field)) as info:
        read_log(log_file)
    assert expected in str(info.value)


def test_missing_units(log_file):
    mutate(log_file, lambda f: f["navfix/sigma_m"].attrs.__delitem__("units"))
    with pytest.raises(ValueError, match=message(log_file, "navfix", "sigma_m")) as info:
        read_log(log_file)
    assert "units attribute is missing, expected 'm'" in str(info.value)


def test_depth_positive_up_is_refused(log_file):
    mutate(log_file, set_attr("depth/depth_m", "positive", "up"))
    with pytest.raises(ValueError, match=message(log_file, "depth", "depth_m")):
        read_log(log_file)


@pytest.mark.parametrize(
    ("group", "field", "row", "value", "expected"),
    [
        pytest.param("ins", "velocity_north_mps", 7, np.nan, "value nan is not finite", id="nan"),
        pytest.param("detections", "bearing_rad", 5, np.inf, "value inf is not finite", id="inf"),
        pytest.param("casts", "east_m", 2, -np.inf, "value -inf is not finite", id="cast-inf"),
        pytest.param(
            "ins", "time_s", 4, 0.25, "value 0.25 is before the previous row's 1.5", id="ins-time"
        ),
        pytest.param("depth", "time_s", 9, 3.0, "non-decreasing", id="depth-time"),
        pytest.param("velocimeter", "time_s", 1, -1.0, "non-decreasing", id="velocimeter-time"),
        pytest.param("navfix", "time_s", 2, -0.5, "non-decreasing", id="navfix-time"),
        pytest.param("pings", "time_s", 4, -1.0, "non-decreasing", id="pings-time"),
        pytest.param(
            "detections",
            "elevation_rad",
            12,
            2.1,
            "value 2.1 is outside [-pi/2, pi/2]",
            id="elevation",
        ),
        pytest.param(
            "fan", "elevation_rad", 3, -1.6, "value -1.6 is outside [-pi/2, pi/2]", id="fan-elev"
        ),
        pytest.param(
            "detections", "two_way_time_s", 0, -0.1, "value -0.1 is negative", id="negative-time"
        ),
        pytest.param("fan", "two_way_time_s", 14, -2.0, "is negative", id="fan-negative-time"),
        pytest.param("navfix", "sigma_m", 1, 0.0, "value 0.0 is not > 0", id="sigma-zero"),
        pytest.param(
            "detections", "sigma_bearing_rad", 9, -1e-3, "is not > 0", id="sigma-negative"
        ),
        pytest.param("detections", "sigma_time_s", 15, 0.0, "is not > 0", id="sigma-time"),
        pytest.param(
            "detections",
            "ping_index",
            15,
            5,
            "value 5 is outside [0, 5) (the 'pings' table has 5 rows)",
            id="ping-index-range",
        ),
        pytest.param("fan", "ping_index", 0, -1, "is outside [0, 5)", id="fan-ping-index-range"),
        pytest.param(
            "detections",
            "ping_index",
            4,
            0,
            "value 0 is less than the previous row's 1 (ping_index must be non-decreasing)",
            id="ping-index-order",
        ),
        pytest.param("fan", "ping_index", 6, 0, "non-decreasing", id="fan-ping-index-order"),
        pytest.param(
            "cast_nodes",
            "cast_index",
            3,
            4,
            "value 4 is outside [0, 4) (the 'casts' table has 4 rows)",
            id="cast-index-range",
        ),
        pytest.param(
            "cast_nodes",
            "depth_m",
            6,
            20.0,
            "value 20.0 does not increase from 30.0 (row 5, same cast 1)",
            id="node-depth-order",
        ),
        pytest.param(
            "cast_nodes", "depth_m", 9, 0.0, "strictly increasing", id="node-depth-repeat"
        ),
    ],
)
def test_bad_value(log_file, group, field, row, value, expected):
    mutate(log_file, set_values(group, field, row, value))
    with pytest.raises(ValueError, match=message(log_file, group, field, row)) as info:
        read_log(log_file)
    assert expected in str(info.value)


def test_repeated_times_and_interleaved_cast_nodes_are_accepted(log_file):
    mutate(log_file, set_values("pings", "time_s", 1, make_log().pings.time_s[0]))
    # nodes of casts 0 and 1 interleaved: each cast's depths still increase in file order
    order = np.r_[0, 4, 1, 5, 2, 6, 3, 7, 8:16]
    for field in CastNodeTable.COLUMNS:
        mutate(log_file, replace_dataset("cast_nodes", field, lambda v: v[order]))
    log = read_log(log_file)
    assert log.pings.time_s[1] == log.pings.time_s[0]
    profiles = log.cast_profiles()
    np.testing.assert_array_equal(profiles[1].depth_m, [0.0, 30.0, 80.0, 200.0])
    np.testing.assert_array_equal(profiles[1].speed_mps, make_log().cast_nodes.speed_mps[4:8])


def test_cast_with_too_few_nodes(log_file):
    mutate(log_file, set_values("cast_nodes", "cast_index", slice(4, 8), 0))  # cast 1 -> 0 nodes
    with pytest.raises(ValueError, match="cast_nodes.*row 4 field 'depth_m'"):
        read_log(log_file)  # its nodes join cast 0 and break its depth order first
    # now deepen them so that cast 0 is a valid 8-node cast and cast 1 has none
    mutate(log_file, set_values("cast_nodes", "depth_m", slice(4, 8), [300.0, 400.0, 500.0, 600.0]))
    with pytest.raises(
        ValueError, match=re.escape(f"{log_file}: table 'casts' row 1: has 0 nodes")
    ):
        read_log(log_file)


def test_column_length_mismatch(log_file):
    mutate(log_file, replace_dataset("ins", "pitch_rad", lambda v: v[:-1]))
    with pytest.raises(ValueError, match=message(log_file, "ins", "pitch_rad")) as info:
        read_log(log_file)
    assert "has 19 rows, expected 20 like field 'time_s'" in str(info.value)


@pytest.mark.parametrize(
    ("group", "field", "dtype", "expected"),
    [
        pytest.param("detections", "ping_index", "float64", "expected an integer", id="int-float"),
        pytest.param("fan", "ping_index", "uint64", "fits in int64", id="uint64"),
        pytest.param("ins", "time_s", "int64", "expected a float type", id="float-int"),
        pytest.param("pings", "time_s", "S8", "expected a float type", id="float-text"),
        pytest.param("casts", "group", "int64", "expected text", id="text-int"),
    ],
)
def test_wrong_storage_type(log_file, group, field, dtype, expected):
    def retype(values):
        return np.zeros(values.shape, dtype=dtype)

    mutate(log_file, replace_dataset(group, field, retype))
    with pytest.raises(ValueError, match=message(log_file, group, field)) as info:
        read_log(log_file)
    assert f"stored as {np.dtype(dtype)}" in str(info.value)
    assert expected in str(info.value)


def test_lower_precision_storage_is_read_as_float64_and_int64(log_file):
    mutate(log_file, replace_dataset("fan", "bearing_rad", lambda v: v.astype(np.float32)))
    mutate(log_file, replace_dataset("fan", "ping_index", lambda v: v.astype(np.int16)))
    fan = read_log(log_file).fan
    assert fan.bearing_rad.dtype == np.float64
    assert fan.ping_index.dtype == np.int64
    np.testing.assert_array_equal(fan.ping_index, make_log().fan.ping_index)


def test_two_dimensional_column_is_refused(log_file):
    mutate(log_file, replace_dataset("pings", "time_s", lambda v: np.stack([v, v], axis=1)))
    with pytest.raises(ValueError, match=message(log_file, "pings", "time_s") + ": has shape"):
        read_log(log_file)


# -- writer checks ----------------------------------------------------------------


def test_writer_refuses_a_log_the_reader_would_refuse(tmp_path):
    log = make_log()
    bad_detections = DetectionTable(
        **{**log.detections.columns(), "ping_index": log.detections.ping_index + 1}
    )
    bad = dataclasses.replace(log, detections=bad_detections)
    path = tmp_path / "bad.nc"
    with pytest.raises(ValueError, match=message(path, "detections", "ping_index", 13)):
        write_log(bad, path)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("meta", "sensors", "error", "expected"),
    [
        pytest.param({"flag": True}, {}, TypeError, "meta key 'flag'", id="bool"),
        pytest.param({"v": [1, 2]}, {}, TypeError, "not a number or a string", id="list"),
        pytest.param({"format": "x"}, {}, ValueError, "reserved", id="reserved"),
        pytest.param({"_hidden": 1}, {}, ValueError, "not a valid attribute name", id="underscore"),
        pytest.param({"big": 2**64}, {}, ValueError, "does not fit in int64", id="int-range"),
        pytest.param({}, {"a/b": {}}, ValueError, "sensor name 'a/b'", id="sensor-name"),
        pytest.param({}, {"fls": 3.0}, TypeError, "sensors['fls']", id="sensor-not-mapping"),
        pytest.param(
            {}, {"fls": {"nested": {"x": 1}}}, TypeError, "sensors['fls'] key", id="nested"
        ),
    ],
)
def test_writer_refuses_metadata_that_would_not_round_trip(
    tmp_path, meta, sensors, error, expected
):
    log = empty_log(with_truth=False)
    bad = MissionLog(meta=meta, sensors=sensors, **log.tables())
    path = tmp_path / "bad.nc"
    with pytest.raises(error, match=re.escape(expected)):
        write_log(bad, path)
    assert not path.exists()


# -- documentation matches the code -------------------------------------------------


def test_documentation_lists_every_variable_with_its_unit():
    text = DOC.read_text(encoding="utf-8")
    tables = {**{n: c.COLUMNS for n, c in MEASUREMENT_TABLES.items()}}
    tables |= {
        "truth/track": TrackTruth.COLUMNS,
        "truth/contacts": ContactTruth.COLUMNS,
        "truth/association": AssociationTruth.COLUMNS,
        "truth/fan": {"east_m": ("m", "f"), "north_m": ("m", "f"), "depth_m": ("m", "f")},
        "truth/ssp": {"depth_m": ("m", "f"), "speed_mps": ("m s-1", "f")},
    }
    for name, columns in tables.items():
        heading = re.search(rf"^### `/{re.escape(name)}`.*?(?=^### |\Z)", text, re.M | re.S)
        assert heading, f"no section for /{name}"
        rows = re.findall(r"^\| `(\w+)` \| ([^|]*?) \|", heading.group(0), re.M)
        documented = {field: unit.strip().strip("`") for field, unit in rows}
        expected = {field: unit or "-" for field, (unit, _) in columns.items()}
        assert documented == expected, name


def test_documented_conversion_example_runs(tmp_path, monkeypatch):
    text = DOC.read_text(encoding="utf-8")
    section = text[text.index("## Converting a real recorded data set") :]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(code, str(DOC), "exec"), namespace)
    back = namespace["back"]
    assert back.truth is None
    assert (len(back.ins), len(back.pings), len(back.detections), len(back.casts)) == (60, 6, 4, 2)
    assert back.detections.ping_index.tolist() == [0, 0, 2, 4]
    np.testing.assert_allclose(back.detections.elevation_rad[0], -np.deg2rad(6.1), rtol=1e-15)
    # 0.00011 deg of longitude at 43.0125 N: 12.2317 m * cos(43.0125 deg) = 8.9437 m east;
    # 0.00012 deg of latitude: 13.3434 m north (mean Earth radius 6371008.8 m)
    np.testing.assert_allclose(back.navfix.east_m, [8.9437], atol=1e-4)
    np.testing.assert_allclose(back.navfix.north_m, [13.3434], atol=1e-4)
    assert (tmp_path / "sea_trial_run4.nc").is_file()
