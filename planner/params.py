"""Parameters as data: airframe, channel and scenario, loaded from TOML and validated.

Units: metres, seconds, newtons, watts, kilograms; decibels where a field name says so.
Derived quantities (P0, Pi, v0, m, S_FP, U_tip) are properties computed from the airframe,
never copied numbers (Zeng, Xu and Zhang 2019, eqs. (12), (13) and Table I).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

try:  # Python 3.11+
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

import numpy as np

from planner.errors import ScenarioError, ScenarioWarning
from planner.files import read_text

#: The scenario used when none is given: the paper's (Section V), a built-in one.
DEFAULT_SCENARIO = "paper"
#: The package whose ``NAME.toml`` files are the built-in scenarios (the repository's missions/).
SCENARIO_PACKAGE = "planner.missions"


@dataclass(frozen=True)
class Airframe:
    """Rotary-wing airframe, defaults from Zeng 2019 Table I (W = 20 N there)."""

    weight_n: float = 20.0  # W, aircraft weight
    air_density_kgpm3: float = 1.225  # rho
    rotor_radius_m: float = 0.4  # R
    disc_area_m2: float = 0.503  # A
    blade_angular_velocity_radps: float = 300.0  # Omega
    rotor_solidity: float = 0.05  # s
    fuselage_drag_ratio: float = 0.6  # d0
    profile_drag_coefficient: float = 0.012  # delta
    induced_power_correction: float = 0.1  # k
    gravity_mps2: float = 9.80665  # g, to turn W into the mass m

    @property
    def tip_speed_mps(self) -> float:
        """U_tip = Omega R, m/s."""
        return self.blade_angular_velocity_radps * self.rotor_radius_m

    @property
    def blade_power_w(self) -> float:
        """P0 = (delta/8) rho s A Omega^3 R^3, blade profile power in hover, W."""
        return (self.profile_drag_coefficient / 8.0 * self.air_density_kgpm3 * self.rotor_solidity
                * self.disc_area_m2 * self.blade_angular_velocity_radps ** 3 * self.rotor_radius_m ** 3)

    @property
    def induced_power_w(self) -> float:
        """Pi = (1 + k) W^1.5 / sqrt(2 rho A), induced power in hover, W."""
        return ((1.0 + self.induced_power_correction) * self.weight_n ** 1.5
                / math.sqrt(2.0 * self.air_density_kgpm3 * self.disc_area_m2))

    @property
    def hover_induced_velocity_mps(self) -> float:
        """v0 = sqrt(W / (2 rho A)), mean rotor induced velocity in hover, m/s."""
        return math.sqrt(self.weight_n / (2.0 * self.air_density_kgpm3 * self.disc_area_m2))

    @property
    def mass_kg(self) -> float:
        """m = W / g, kg."""
        return self.weight_n / self.gravity_mps2

    @property
    def flat_plate_area_m2(self) -> float:
        """S_FP = d0 s A, fuselage equivalent flat-plate area, m^2."""
        return self.fuselage_drag_ratio * self.rotor_solidity * self.disc_area_m2

    @property
    def parasite_coefficient(self) -> float:
        """The factor of |v|^3 in the parasite power, 0.5 d0 rho s A, W s^3/m^3."""
        return 0.5 * self.fuselage_drag_ratio * self.air_density_kgpm3 * self.rotor_solidity * self.disc_area_m2

    @property
    def hover_power_w(self) -> float:
        """P0 + Pi, W."""
        return self.blade_power_w + self.induced_power_w


def db_to_linear(db: float) -> float:
    return 10.0 ** (db / 10.0)


@dataclass(frozen=True)
class Channel:
    """Free-space line-of-sight link from the UAV to the ground users."""

    tx_power_dbm: float = 20.0
    ref_gain_db: float = -60.0  # rho0, power gain at 1 m
    noise_power_dbm: float = -90.0  # sigma^2
    bandwidth_hz: float = 1.0e6  # B

    @property
    def reference_snr(self) -> float:
        """gamma0 = P_tx rho0 / sigma^2 (linear), the SNR at 1 m; times m^2."""
        return db_to_linear(self.tx_power_dbm + self.ref_gain_db - self.noise_power_dbm)


@dataclass(frozen=True)
class Scenario:
    """What the UAV must do: serve `users_m` from altitude H within T, starting and ending at `start_m`."""

    altitude_m: float
    duration_s: float
    slot_s: float
    max_speed_mps: float
    users_m: tuple[tuple[float, float], ...]
    start_m: tuple[float, float] = (0.0, 0.0)
    max_accel_mps2: float | None = None  # horizontal acceleration limit; None: unlimited
    #: The autopilot's limits, when the plan is to be flown as it is (None: unlimited):
    #: the jerk |a[n+1] - a[n]| / dt (ArduCopter's WPNAV_JERK), m/s^3, and the acceleration
    #: across the direction of travel in turns (WPNAV_ACCEL_C), m/s^2.
    max_jerk_mps3: float | None = None
    max_corner_accel_mps2: float | None = None
    epsilon: float = 1.0e-4  # relative EE change that ends the alternating loop
    airframe: Airframe = field(default_factory=Airframe)
    channel: Channel = field(default_factory=Channel)

    @property
    def n_slots(self) -> int:
        return int(round(self.duration_s / self.slot_s))

    @property
    def users(self) -> np.ndarray:
        """Ground users' horizontal positions, shape (K, 2), m."""
        return np.asarray(self.users_m, dtype=float)

    @property
    def start(self) -> np.ndarray:
        return np.asarray(self.start_m, dtype=float)

    def with_duration(self, duration_s: float) -> "Scenario":
        """The same scenario flown over another T (validated again)."""
        return validate(dataclasses.replace(self, duration_s=float(duration_s)))

    def to_dict(self) -> dict[str, Any]:
        """The resolved scenario as the nested tables of the TOML file (None fields dropped)."""
        sc = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
              if f.name not in ("airframe", "channel")}
        sc["users_m"] = [list(u) for u in self.users_m]
        sc["start_m"] = list(self.start_m)
        for key in ("max_accel_mps2", "max_jerk_mps3", "max_corner_accel_mps2"):
            if sc[key] is None:
                del sc[key]
        return {"airframe": dataclasses.asdict(self.airframe),
                "channel": dataclasses.asdict(self.channel), "scenario": sc}


def shortest_tour_m(start: np.ndarray, users: np.ndarray) -> tuple[float, list[int]]:
    """Length (m) and user order of the shortest closed tour start -> users -> start.

    Exhaustive for up to 8 users, nearest neighbour with 2-opt beyond that.
    """
    import itertools

    k = len(users)
    pts = np.vstack([start, users])
    d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1)

    def length(order):
        idx = [0] + [i + 1 for i in order] + [0]
        return float(sum(d[a, b] for a, b in zip(idx, idx[1:])))

    if k <= 8:
        best = min(itertools.permutations(range(k)), key=length)
        return length(best), list(best)
    order, left = [], set(range(k))
    here = 0
    while left:
        nxt = min(left, key=lambda i: d[here, i + 1])
        order.append(nxt)
        left.remove(nxt)
        here = nxt + 1
    improved = True
    while improved:
        improved = False
        for i in range(k - 1):
            for j in range(i + 1, k):
                cand = order[:i] + order[i:j + 1][::-1] + order[j + 1:]
                if length(cand) < length(order) - 1e-9:
                    order, improved = cand, True
    return length(order), order


def _finite_positive(section: str, name: str, value: Any, allow_zero: bool = False) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ScenarioError(f"{section}.{name}: expected a number, got {value!r}") from None
    if isinstance(value, bool) or not math.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
        raise ScenarioError(f"{section}.{name}: must be a finite {'non-negative' if allow_zero else 'positive'} "
                            f"number, got {value!r}")
    return x


def _finite(section: str, name: str, value: Any) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ScenarioError(f"{section}.{name}: expected a number, got {value!r}") from None
    if isinstance(value, bool) or not math.isfinite(x):
        raise ScenarioError(f"{section}.{name}: must be a finite number, got {value!r}")
    return x


def _point(section: str, name: str, value: Any) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ScenarioError(f"{section}.{name}: expected [x, y] in metres, got {value!r}")
    return (_finite(section, name, value[0]), _finite(section, name, value[1]))


def _build(cls, section: str, table: dict[str, Any], checks) -> Any:
    names = {f.name for f in dataclasses.fields(cls)} - {"airframe", "channel"}
    unknown = sorted(set(table) - names)
    if unknown:
        raise ScenarioError(f"{section}.{unknown[0]}: unknown key (known: {', '.join(sorted(names))})")
    values = {}
    for key, value in table.items():
        values[key] = checks(key, value)
    return values


def airframe_from_dict(table: dict[str, Any]) -> Airframe:
    values = _build(Airframe, "airframe", table, lambda k, v: _finite_positive("airframe", k, v))
    return Airframe(**values)


def channel_from_dict(table: dict[str, Any]) -> Channel:
    def check(k, v):
        return _finite_positive("channel", k, v) if k == "bandwidth_hz" else _finite("channel", k, v)
    return Channel(**_build(Channel, "channel", table, check))


def scenario_from_dict(data: dict[str, Any]) -> Scenario:
    """Build and validate a Scenario from the nested tables of a scenario file."""
    unknown = sorted(set(data) - {"airframe", "channel", "scenario"})
    if unknown:
        key = unknown[0]
        home = next((t for t, cls in (("scenario", Scenario), ("airframe", Airframe), ("channel", Channel))
                     if key in {f.name for f in dataclasses.fields(cls)}), None)
        if home is not None:
            raise ScenarioError(f"{key}: belongs in the [{home}] table, not at the top of the file")
        raise ScenarioError(f"{key}: unknown table (known: airframe, channel, scenario)")
    for name in ("airframe", "channel", "scenario"):
        if name in data and not isinstance(data[name], dict):
            raise ScenarioError(f"{name}: expected a table, got {data[name]!r}")
    if "scenario" not in data:
        raise ScenarioError("scenario: missing table")
    table = dict(data["scenario"])
    required = ("altitude_m", "duration_s", "slot_s", "max_speed_mps", "users_m")
    for key in required:
        if key not in table:
            raise ScenarioError(f"scenario.{key}: missing")

    def check(k, v):
        if k == "users_m":
            if not isinstance(v, (list, tuple)):
                raise ScenarioError(f"scenario.users_m: expected a list of [x, y], got {v!r}")
            return tuple(_point("scenario", f"users_m[{i}]", u) for i, u in enumerate(v))
        if k == "start_m":
            return _point("scenario", k, v)
        return _finite_positive("scenario", k, v)

    values = _build(Scenario, "scenario", table, check)
    scenario = Scenario(airframe=airframe_from_dict(data.get("airframe", {})),
                        channel=channel_from_dict(data.get("channel", {})), **values)
    return validate(scenario)


#: Most slots a scenario may have: 5.5 hours at 1 s slots, beyond any multicopter's endurance.
#: One SCA step at 20,000 slots took 11 s and 0.64 GB on a 2-core machine (minutes for a whole
#: solve); without a cap a mistyped T runs the machine out of memory.
MAX_SLOTS = 20_000


def validate(s: Scenario) -> Scenario:
    """Check the relations between fields; raise ScenarioError naming the field and value."""
    for name in ("altitude_m", "duration_s", "slot_s", "max_speed_mps", "epsilon"):
        _finite_positive("scenario", name, getattr(s, name))
    for name in ("max_accel_mps2", "max_jerk_mps3", "max_corner_accel_mps2"):
        if getattr(s, name) is not None:
            _finite_positive("scenario", name, getattr(s, name))
    if len(s.users_m) < 2:
        raise ScenarioError(f"scenario.users_m: needs at least 2 users, got {len(s.users_m)}")
    ratio = s.duration_s / s.slot_s
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 3:
        raise ScenarioError(f"scenario.slot_s: {s.slot_s!r} must divide duration_s {s.duration_s!r} "
                            f"into at least 3 whole slots")
    if round(ratio) > MAX_SLOTS:
        raise ScenarioError(f"scenario.duration_s: {s.duration_s!r} s in slots of {s.slot_s!r} s is "
                            f"{round(ratio)} slots, more than the {MAX_SLOTS} the planner takes")
    if s.epsilon >= 1:
        raise ScenarioError(f"scenario.epsilon: must be below 1, got {s.epsilon!r}")
    _warn_if_unreachable(s)
    return s


def shortest_reaching_duration_s(s: Scenario) -> float:
    """The shortest T (s) in which the UAV can fly over every user and back, at rest at both ends.

    The shortest tour at max_speed_mps; with an acceleration limit, plus the speed-up from the
    hover and the final stop (Vmax / a_max in all). A lower bound: corners at the users are
    flown at full speed.
    """
    tour, _ = shortest_tour_m(s.start, s.users)
    extra = s.max_speed_mps / s.max_accel_mps2 if s.max_accel_mps2 else 0.0
    return tour / s.max_speed_mps + extra


def _warn_if_unreachable(s: Scenario) -> None:
    """Warn (ScenarioWarning) when T is too short to fly over every user.

    Nothing is refused for it: users are served from afar, and hovering over the start is
    always a feasible trajectory, so every scenario that passes the field checks is solvable.
    """
    need = shortest_reaching_duration_s(s)
    if s.duration_s < need:
        warnings.warn(ScenarioWarning(
            f"scenario.duration_s: {s.duration_s:g} s is too short to fly over every user and back at "
            f"max_speed_mps {s.max_speed_mps:g}"
            + (f" and max_accel_mps2 {s.max_accel_mps2:g}" if s.max_accel_mps2 else "")
            + f"; the plan serves some users from afar (T >= {math.ceil(need):g} s reaches every user)"),
            stacklevel=3)


def builtin_scenarios() -> list[str]:
    """Names of the built-in scenarios (the installed ``missions/*.toml``), sorted."""
    from importlib.resources import files

    return sorted(p.name[:-5] for p in files(SCENARIO_PACKAGE).iterdir() if p.name.endswith(".toml"))


def builtin_scenario_text(name: str) -> str:
    """The TOML text of the built-in scenario `name`; ScenarioError naming the known ones otherwise."""
    from importlib.resources import files

    if name not in builtin_scenarios():
        raise ScenarioError(f"scenario {name!r}: no such built-in scenario (built-in: {', '.join(builtin_scenarios())}; "
                            f"write ./{name} for a file)")
    return (files(SCENARIO_PACKAGE) / f"{name}.toml").read_text(encoding="utf-8")


def _is_name(source: str) -> bool:
    """A bare word (no folder, no suffix) names a built-in scenario; anything else is a file."""
    return bool(source) and not any(c in source for c in "/\\.")


@dataclass(frozen=True)
class ScenarioSource:
    """A scenario as read: its name (the built-in's ``NAME.toml`` or the file's name), the bytes
    read (for attaching to a log byte for byte), what it was (``built-in`` or ``file``), and the
    validated Scenario."""

    name: str
    data: bytes
    kind: str
    scenario: Scenario


def read_scenario(source: str | Path | None = None) -> ScenarioSource:
    """Read a scenario: None (the paper's), a built-in name (`builtin_scenarios`), or a TOML file path.

    A bare word such as ``paper`` or ``stock-multicopter`` is a built-in name, whatever the
    working folder holds; ``./paper`` or ``paper.toml`` is a file.
    """
    if source is None:
        source = DEFAULT_SCENARIO
    if isinstance(source, str) and _is_name(source):
        name, kind, label, text = f"{source}.toml", "built-in", f"built-in scenario {source}", builtin_scenario_text(source)
    else:
        path = Path(source)
        name, kind, label = path.name, "file", path.name
        text = read_text(path, ScenarioError, f"scenario file {path}")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{label}: not valid TOML ({exc})") from None
    try:
        scenario = scenario_from_dict(data)
    except ScenarioError as exc:
        raise ScenarioError(f"{label}: {exc}") from None
    return ScenarioSource(name, text.encode("utf-8"), kind, scenario)


def load_scenario(source: str | Path | None = None) -> Scenario:
    """The scenario `source` names (see read_scenario): None for the paper's, a built-in name, or a file."""
    return read_scenario(source).scenario
