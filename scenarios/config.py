"""Scenario files: TOML descriptions of a world, a trajectory and the sensors, validated.

A scenario file has a ``[scenario]`` table (name, description, default
seed), a ``[world]`` table (``kind`` plus that world's options), a
``[trajectory]`` table (``kind`` plus the builder's options) and optional
``[sensors.ins]``, ``[sensors.depth]``, ``[sensors.velocimeter]``,
``[sensors.navfix]``, ``[sensors.fls]`` tables. Every key must be a
parameter of the object it configures: an unknown key, a wrong type or a
bad value is a ``ValueError`` naming the file, the table and the key.
Angles and along-track distances may be written in the units people use:
a key with ``_deg`` (``heading_deg``, ``turn_rate_deg_s``) sets the
parameter with ``_rad`` in its place (converted), one with ``_nmi`` the
parameter with ``_m``. Trajectories on the transit may start at ``start_along_nmi`` and
``start_cross_m`` instead of east/north. Presets ship as TOML files in
``scenarios/presets/``. Simulation itself is :mod:`graphslam.scenarios.simulate`'s.
"""

from __future__ import annotations

import dataclasses
import inspect
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np

from graphslam.acoustics import SoundSpeedProfile
from graphslam.missionlog import MissionLog
from graphslam.scenarios import sensors, trajectory
from graphslam.scenarios.blake_plateau import BlakePlateauConfig, BlakePlateauWorld
from graphslam.scenarios.simulate import simulate_mission
from graphslam.scenarios.transit import SabTransitConfig, SabTransitWorld
from graphslam.scenarios.world import UniformWorld, World
from graphslam.toml_io import toml_dumps
from graphslam.units import NAUTICAL_MILE_M

PRESET_DIR = Path(__file__).with_name("presets")

TRAJECTORIES: Mapping[str, Callable] = MappingProxyType(
    {
        "straight": trajectory.straight,
        "constant-turn": trajectory.constant_turn,
        "lawnmower": trajectory.lawnmower,
        "revisit-loop": trajectory.revisit_loop,
    }
)
SENSORS: Mapping[str, type] = MappingProxyType(
    {
        "ins": sensors.InsModel,
        "depth": sensors.DepthSensorModel,
        "velocimeter": sensors.VelocimeterModel,
        "navfix": sensors.NavFixModel,
        "fls": sensors.FlsModel,
    }
)
WORLDS: Mapping[str, type] = MappingProxyType(
    {"sab-transit": SabTransitConfig, "blake-plateau": BlakePlateauConfig, "uniform": None}
)
_UNIFORM_KEYS = ("depth_m", "speed_mps", "seabed_m", "contacts_east_m", "contacts_north_m")


def _parameters(target) -> dict[str, inspect.Parameter | dataclasses.Field]:
    if dataclasses.is_dataclass(target):
        return {f.name: f for f in dataclasses.fields(target) if f.init}
    sig = inspect.signature(target)
    return {
        name: p
        for name, p in sig.parameters.items()
        if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)
    }


def _freeze(value):
    """TOML arrays -> tuples (recursively) so options are hashable plain records."""
    if isinstance(value, list):
        return tuple(_freeze(v) for v in value)
    return value


def _convert(where: str, key: str, value, known) -> tuple[str, object]:
    """Map a file key to a parameter name and value (unit suffixes, types)."""
    if key in known:
        return key, _freeze(value)
    for unit, target, scale in (("_deg", "_rad", np.pi / 180.0), ("_nmi", "_m", NAUTICAL_MILE_M)):
        # The unit may end the key or precede a rate: heading_deg, turn_rate_deg_s.
        for candidate in (
            key[: -len(unit)] + target if key.endswith(unit) else None,
            key.replace(unit + "_", target + "_", 1),
        ):
            if candidate and candidate != key and candidate in known:
                return candidate, _scale(where, key, value, scale)
    raise ValueError(f"{where}: unknown key '{key}' (known: {', '.join(sorted(known))})")


def _scale(where: str, key: str, value, scale: float):
    if isinstance(value, bool) or not isinstance(value, int | float | list):
        raise ValueError(
            f"{where}: key '{key}' must be a number or a list of numbers, got {value!r}"
        )
    if isinstance(value, list):
        return tuple(_scale(where, key, v, scale) for v in value)
    return float(value) * scale


def _options(where: str, table: Mapping, target, *, skip=()) -> dict:
    if not isinstance(table, Mapping):
        raise ValueError(f"{where}: must be a table, got {table!r}")
    known = _parameters(target)
    out = {}
    for key, value in table.items():
        if key in skip:
            continue
        name, converted = _convert(where, key, value, known)
        out[name] = converted
    return out


@dataclass(frozen=True, kw_only=True, eq=False)
class Scenario:
    """A validated scenario: what to build and simulate, as plain options."""

    name: str
    description: str
    source: str
    default_seed: int
    world_kind: str
    world_options: Mapping
    trajectory_kind: str
    trajectory_options: Mapping
    start_along_m: float | None = None
    start_cross_m: float = 0.0
    sensor_options: Mapping = field(default_factory=dict)

    def build_world(self, rng: np.random.Generator) -> World:
        """Draw the world from ``rng``."""
        try:
            if self.world_kind == "sab-transit":
                return SabTransitWorld.build(rng, **self.world_options)
            if self.world_kind == "blake-plateau":
                return BlakePlateauWorld.build(rng, **self.world_options)
            opts = dict(self.world_options)
            profile = SoundSpeedProfile(
                depth_m=opts["depth_m"],
                speed_mps=opts["speed_mps"],
                source=f"{self.source} [world]",
            )
            contacts = np.column_stack(
                [opts.get("contacts_east_m", ()), opts.get("contacts_north_m", ())]
            )
            return UniformWorld(
                profile=profile, seabed_m=float(opts["seabed_m"]), contact_positions=contacts
            )
        except (TypeError, ValueError, KeyError, ArithmeticError) as exc:
            raise ValueError(f"{self.source}: [world] {exc}") from exc

    def build_trajectory(self, world: World) -> trajectory.Trajectory:
        opts = dict(self.trajectory_options)
        if self.start_along_m is not None:
            if not hasattr(world, "position_at"):
                raise ValueError(
                    f"{self.source}: [trajectory] start_along_nmi needs a transit world, "
                    f"not '{self.world_kind}'"
                )
            east, north = world.position_at(self.start_along_m, self.start_cross_m)
            opts["start_east_m"], opts["start_north_m"] = float(east), float(north)
        try:
            return TRAJECTORIES[self.trajectory_kind](**opts)
        except (TypeError, ValueError, ArithmeticError) as exc:
            raise ValueError(f"{self.source}: [trajectory] {exc}") from exc

    def build_sensors(self) -> dict:
        out = {}
        for name, cls in SENSORS.items():
            try:
                out[name] = cls(**dict(self.sensor_options.get(name, {})))
            except (TypeError, ValueError, ArithmeticError) as exc:
                raise ValueError(f"{self.source}: [sensors.{name}] {exc}") from exc
        return out

    def world_for(self, seed: int | None = None) -> World:
        """The world :meth:`simulate` draws for ``seed`` (the same draw, rebuilt)."""
        seed = self.default_seed if seed is None else int(seed)
        world_ss, _ = np.random.SeedSequence(seed).spawn(2)
        return self.build_world(np.random.default_rng(world_ss))

    def simulate(self, seed: int | None = None) -> MissionLog:
        """Build world, trajectory and sensors and simulate; same seed, same log."""
        seed = self.default_seed if seed is None else int(seed)
        _, sensor_ss = np.random.SeedSequence(seed).spawn(2)
        world = self.world_for(seed)
        track = self.build_trajectory(world)
        models = self.build_sensors()
        return simulate_mission(
            world,
            track,
            ins=models["ins"],
            depth_sensor=models["depth"],
            velocimeter=models["velocimeter"],
            navfix=models["navfix"],
            fls=models["fls"],
            rng=np.random.default_rng(sensor_ss),
            scenario_name=self.name,
            meta={"seed": seed, "description": self.description, "scenario_source": self.source},
        )


def parse_scenario(text: str, *, source: str = "<string>") -> Scenario:
    """Validate a scenario written in TOML (see the module docstring)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{source}: not valid TOML: {exc}") from exc
    unknown = set(doc) - {"scenario", "world", "trajectory", "sensors"}
    if unknown:
        raise ValueError(
            f"{source}: unknown table(s) {sorted(unknown)} "
            "(known: scenario, world, trajectory, sensors)"
        )
    head = doc.get("scenario", {})
    if not isinstance(head, Mapping):
        raise ValueError(f"{source}: [scenario] must be a table, got {head!r}")
    extra = set(head) - {"name", "description", "seed"}
    if extra:
        raise ValueError(
            f"{source}: [scenario] unknown key '{sorted(extra)[0]}' "
            "(known: description, name, seed)"
        )
    name = head.get("name", Path(source).stem)
    seed = head.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ValueError(
            f"{source}: [scenario] key 'seed' must be a non-negative integer, got {seed!r}"
        )
    world = doc.get("world")
    if not isinstance(world, Mapping) or "kind" not in world:
        raise ValueError(
            f"{source}: [world] table with a 'kind' key is required (kinds: {', '.join(WORLDS)})"
        )
    kind = world["kind"]
    if not isinstance(kind, str) or kind not in WORLDS:
        raise ValueError(
            f"{source}: [world] key 'kind' = {kind!r} is unknown (kinds: {', '.join(WORLDS)})"
        )
    where = f"{source}: [world]"
    if WORLDS[kind] is None:
        extra = set(world) - {"kind", *_UNIFORM_KEYS}
        if extra:
            raise ValueError(
                f"{where} unknown key '{sorted(extra)[0]}' (known: {', '.join(_UNIFORM_KEYS)})"
            )
        world_options = {k: _freeze(v) for k, v in world.items() if k != "kind"}
    else:
        world_options = _options(where, world, WORLDS[kind], skip=("kind",))
    traj = doc.get("trajectory")
    if not isinstance(traj, Mapping) or "kind" not in traj:
        raise ValueError(
            f"{source}: [trajectory] table with a 'kind' key is required "
            f"(kinds: {', '.join(TRAJECTORIES)})"
        )
    tkind = traj["kind"]
    if not isinstance(tkind, str) or tkind not in TRAJECTORIES:
        raise ValueError(
            f"{source}: [trajectory] key 'kind' = {tkind!r} is unknown "
            f"(kinds: {', '.join(TRAJECTORIES)})"
        )
    skip = ("kind", "start_along_nmi", "start_cross_m")
    traj_options = _options(f"{source}: [trajectory]", traj, TRAJECTORIES[tkind], skip=skip)
    start_along = traj.get("start_along_nmi")
    if start_along is not None:
        start_along = _scale(
            f"{source}: [trajectory]", "start_along_nmi", start_along, NAUTICAL_MILE_M
        )
    start_cross = _scale(
        f"{source}: [trajectory]", "start_cross_m", traj.get("start_cross_m", 0.0), 1.0
    )
    sensor_tables = doc.get("sensors", {})
    if not isinstance(sensor_tables, Mapping):
        raise ValueError(f"{source}: [sensors] must be a table")
    unknown = set(sensor_tables) - set(SENSORS)
    if unknown:
        raise ValueError(
            f"{source}: unknown sensor table [sensors.{sorted(unknown)[0]}] "
            f"(known: {', '.join(SENSORS)})"
        )
    sensor_options = {
        name: MappingProxyType(_options(f"{source}: [sensors.{name}]", table, SENSORS[name]))
        for name, table in sensor_tables.items()
    }
    scenario = Scenario(
        name=str(name),
        description=str(head.get("description", "")),
        source=source,
        default_seed=seed,
        world_kind=kind,
        world_options=MappingProxyType(world_options),
        trajectory_kind=tkind,
        trajectory_options=MappingProxyType(traj_options),
        start_along_m=start_along,
        start_cross_m=start_cross,
        sensor_options=MappingProxyType(sensor_options),
    )
    # Values are checked by the constructors themselves; do it now, not mid-run.
    scenario.build_sensors()
    if kind in ("sab-transit", "blake-plateau"):
        try:
            WORLDS[kind](**world_options)
        except (TypeError, ValueError, ArithmeticError) as exc:
            raise ValueError(f"{source}: [world] {exc}") from exc
    return scenario


def list_presets() -> list[tuple[str, str]]:
    """(name, description) of every shipped preset, sorted by name."""
    out = []
    for path in sorted(PRESET_DIR.glob("*.toml")):
        sc = parse_scenario(path.read_text(encoding="utf-8"), source=path.name)
        out.append((path.stem, sc.description))
    return out


def load_scenario(name_or_path) -> Scenario:
    """A preset by name (see :func:`list_presets`) or a TOML file by path."""
    path = Path(name_or_path)
    if path.suffix != ".toml" and not path.exists():
        preset = PRESET_DIR / f"{name_or_path}.toml"
        if not preset.exists():
            names = ", ".join(n for n, _ in list_presets())
            raise ValueError(f"unknown scenario '{name_or_path}' (presets: {names})")
        path = preset
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"{path}: cannot read scenario file: {exc.strerror}") from exc
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise ValueError(
            f"{path} line {line}: not UTF-8 text (byte {data[exc.start]:#04x} at offset "
            f"{exc.start}); TOML files must be UTF-8"
        ) from None
    return parse_scenario(text, source=str(path.name if path.parent == PRESET_DIR else path))


# ---------------------------------------------------------------------------
# scenarios with some keys replaced (studies, notebooks)
# ---------------------------------------------------------------------------


def merge_tables(base: dict, override: Mapping, where: str) -> dict:
    """``base`` with the keys of ``override`` replaced, table by table."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, Mapping):
            current = out.get(key, {})
            if not isinstance(current, Mapping):
                raise ValueError(f"{where}: '{key}' is a value in the scenario, not a table")
            out[key] = merge_tables(dict(current), value, f"{where}.{key}")
        else:
            out[key] = value
    return out


def scenario_text(name: str, override: Mapping, base_dir: Path, where: str) -> tuple[str, str]:
    """(label, TOML text with overrides) of a preset name or a scenario file."""
    path = Path(name)
    if not path.is_absolute():
        path = base_dir / path
    if not (path.suffix == ".toml" and path.exists()):
        path = PRESET_DIR / f"{name}.toml"
        if not path.exists():
            try:
                load_scenario(name)  # its message lists the presets
            except ValueError as exc:
                raise ValueError(f"{where}: {exc}") from exc
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{where}: cannot read scenario '{name}' ({path}): {exc}") from exc
    return path.stem, toml_dumps(merge_tables(doc, override, where))


def scenario_with_overrides(name: str, overrides: Mapping | None = None, *, base_dir=None):
    """A preset or scenario file with some keys replaced, validated like any scenario file.

    Parameters
    ----------
    name : str
        Preset name or path of a scenario TOML file (relative to ``base_dir``,
        default the working directory).
    overrides : mapping, optional
        Tables of keys merged into the file, e.g.
        ``{"trajectory": {"duration_s": 9.0}}``.

    Returns
    -------
    Scenario

    Examples
    --------
    >>> sc = scenario_with_overrides("seed-4.1-nav-correction", {"trajectory": {"duration_s": 9.0}})
    >>> sc.trajectory_options["duration_s"]
    9.0
    """
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    label, text = scenario_text(name, overrides or {}, base, f"scenario '{name}'")
    return parse_scenario(text, source=f"{label}.toml with overrides")
