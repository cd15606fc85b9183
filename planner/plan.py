"""The plan file: the contract between `planner`, `mavlink_bridge` and `sim`.

A plan is JSON (``"format": "uav-ee-plan"``, ``"version": 1``) holding:

- ``scenario``: the resolved scenario (airframe, channel, scenario tables, as in the TOML file);
- ``model``: the power model the trajectory was optimised for (``gpecm``, ``zeng``, ``pecm-ht``);
- ``dt_s``, ``altitude_m``, ``start_m``, ``users_m`` ([[x, y], ...], m, east/north of the origin);
- ``positions_m``: q[0..N], N + 1 points [x, y] in m (x east, y north), q[0] = q[N];
- ``velocities_mps``: v[n] = (q[n+1] - q[n]) / dt, N entries;
- ``schedule``: N entries, the user index served in slot n (communicating from q[n]), or -1;
- ``power_w``: N entries, exact GPECM power of each slot; ``power_components_w`` with
  ``blade``, ``induced``, ``parasite`` and ``kappa`` per slot;
- ``summary``: ``ee_bits_per_joule``, ``min_user_bits``, ``user_bits``, ``energy_j``,
  ``flight_time_s``, ``ao_iterations``, ``solve_seconds``, ``n_slots``, ``converged``.

Energies and EE are always the exact GPECM ones, whatever model shaped the trajectory.
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from planner.channel import user_bits
from planner.errors import OutputError, PlanFileError, ScenarioError, ScenarioWarning
from planner.files import decode_text, read_bytes
from planner.params import Scenario, scenario_from_dict
from planner.power import PowerBreakdown, slot_kinematics, slot_power

PLAN_FORMAT = "uav-ee-plan"
PLAN_VERSION = 1


@dataclass
class Plan:
    """A trajectory q[0..N] and a schedule over N slots, with their exact evaluation."""

    scenario: Scenario
    model: str
    positions_m: np.ndarray  # (N+1, 2)
    schedule: np.ndarray  # (N,), int, -1 for idle
    ao_iterations: int = 0
    solve_seconds: float = 0.0
    converged: bool = True
    history: list[dict[str, float]] = field(default_factory=list)
    stats: dict[str, float] = field(default_factory=dict)  # solver counters, not saved

    @property
    def dt_s(self) -> float:
        return self.scenario.slot_s

    # A plan is not changed after it is made, so its evaluation is computed once.
    @cached_property
    def power(self) -> PowerBreakdown:
        """Exact GPECM power of each slot."""
        return slot_power(self.scenario.airframe, self.positions_m, self.dt_s, "gpecm")

    @property
    def velocities_mps(self) -> np.ndarray:
        return slot_kinematics(self.positions_m, self.dt_s)[0]

    @property
    def accelerations_mps2(self) -> np.ndarray:
        return slot_kinematics(self.positions_m, self.dt_s)[1]

    @cached_property
    def user_bits(self) -> np.ndarray:
        return user_bits(self.scenario, self.positions_m, self.schedule)

    @property
    def energy_j(self) -> float:
        return float(np.sum(self.power.total_w) * self.dt_s)

    @property
    def ee_bits_per_joule(self) -> float:
        """Bits of the worst-served user per joule of exact GPECM propulsion energy."""
        return float(np.min(self.user_bits) / self.energy_j)

    def summary(self) -> dict[str, Any]:
        bits = self.user_bits
        return {
            "model": self.model,
            "ee_bits_per_joule": self.ee_bits_per_joule,
            "min_user_bits": float(np.min(bits)),
            "user_bits": [float(b) for b in bits],
            "energy_j": self.energy_j,
            "mean_power_w": float(np.mean(self.power.total_w)),
            "flight_time_s": float(len(self.schedule) * self.dt_s),
            "n_slots": int(len(self.schedule)),
            "ao_iterations": int(self.ao_iterations),
            "solve_seconds": float(self.solve_seconds),
            "converged": bool(self.converged),
        }

    def to_dict(self) -> dict[str, Any]:
        p = self.power
        return {
            "format": PLAN_FORMAT,
            "version": PLAN_VERSION,
            "model": self.model,
            "scenario": self.scenario.to_dict(),
            "dt_s": self.dt_s,
            "altitude_m": self.scenario.altitude_m,
            "start_m": list(self.scenario.start_m),
            "users_m": [list(u) for u in self.scenario.users_m],
            "positions_m": np.asarray(self.positions_m).tolist(),
            "velocities_mps": self.velocities_mps.tolist(),
            "schedule": [int(k) for k in self.schedule],
            "power_w": p.total_w.tolist(),
            "power_components_w": {"blade": p.blade_w.tolist(), "induced": p.induced_w.tolist(),
                                   "parasite": p.parasite_w.tolist(), "kappa": p.kappa.tolist()},
            "summary": self.summary(),
            "history": self.history,
        }


def write_atomic(path: str | Path, text: str) -> None:
    """Write `text` to `path` through a temporary file in the same folder and a rename."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({exc.strerror})") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; the result is an ordinary file
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
        raise


def save_plan(plan: Plan, path: str | Path) -> None:
    write_atomic(path, json.dumps(plan.to_dict(), indent=1, allow_nan=False))


def plan_from_dict(data: dict[str, Any], source: str = "plan") -> Plan:
    """Rebuild a Plan from its JSON form, checking the contract."""
    if not isinstance(data, dict) or data.get("format") != PLAN_FORMAT:
        raise PlanFileError(f"{source}: format: expected {PLAN_FORMAT!r}, got {data.get('format') if isinstance(data, dict) else data!r}")
    if data.get("version") != PLAN_VERSION:
        raise PlanFileError(f"{source}: version: expected {PLAN_VERSION}, got {data.get('version')!r}")
    try:
        with warnings.catch_warnings():  # the plan is solved: its scenario's warnings were given then
            warnings.simplefilter("ignore", ScenarioWarning)
            scenario = scenario_from_dict(data["scenario"])
    except ScenarioError as exc:
        raise PlanFileError(f"{source}: scenario.{exc}") from None
    except KeyError:
        raise PlanFileError(f"{source}: scenario: missing") from None
    try:
        q = np.asarray(data["positions_m"], dtype=float)
        sched = np.asarray(data["schedule"], dtype=int)
    except KeyError as exc:
        raise PlanFileError(f"{source}: {exc.args[0]}: missing") from None
    except (TypeError, ValueError) as exc:
        raise PlanFileError(f"{source}: positions_m/schedule: not numeric ({exc})") from None
    n = scenario.n_slots
    if q.shape != (n + 1, 2) or not np.all(np.isfinite(q)):
        raise PlanFileError(f"{source}: positions_m: expected {n + 1} finite [x, y] points, got shape {q.shape}")
    if sched.shape != (n,) or np.any(sched < -1) or np.any(sched >= len(scenario.users_m)):
        raise PlanFileError(f"{source}: schedule: expected {n} user indices in -1..{len(scenario.users_m) - 1}")
    s = data.get("summary", {})
    return Plan(scenario, str(data.get("model", "gpecm")), q, sched,
                ao_iterations=int(s.get("ao_iterations", 0)), solve_seconds=float(s.get("solve_seconds", 0.0)),
                converged=bool(s.get("converged", True)), history=list(data.get("history", [])))


def load_plan(path: str | Path) -> Plan:
    return read_plan(path)[1]


def read_plan(path: str | Path) -> tuple[bytes, Plan]:
    """The plan file's bytes, as read (for attaching to a log), and the plan they hold."""
    path = Path(path)
    label = f"plan file {path}"
    raw = read_bytes(path, PlanFileError, label)
    try:
        data = json.loads(decode_text(raw, PlanFileError, label))
    except json.JSONDecodeError as exc:
        raise PlanFileError(f"{label}: not valid JSON ({exc})") from None
    return raw, plan_from_dict(data, source=str(path.name))
