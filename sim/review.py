"""Review a flight log: the summary a user wants, recomputed from the logged messages, and plots.

Everything is read with mcap's indexed (seeking) reader; a file without its summary (a crash
mid-write) is refused. Units: s, m, J, W, bits; EE in bits per joule over the mission phase
(what a plan models: from reaching the first waypoint to leaving the last).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader

from sim import schemas as S
from sim.errors import LogFileError


def read_log(path: str | Path) -> dict[str, Any]:
    """Metadata, attachments' names and per-step arrays of a `sim replay` log."""
    path = Path(path)
    try:
        f = open(path, "rb")
    except FileNotFoundError:
        raise LogFileError(f"{path}: not found") from None
    except OSError as exc:
        raise LogFileError(f"{path}: cannot open ({exc.strerror})") from None
    with f:
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
        except Exception as exc:  # mcap raises its own types for a damaged file
            raise LogFileError(f"{path}: not a readable MCAP file ({exc})") from None
        if summary is None or not summary.chunk_indexes:
            raise LogFileError(f"{path}: no summary or chunk index (unfinished file)")
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        if S.METADATA_RUN not in meta:
            raise LogFileError(f"{path}: no {S.METADATA_RUN} metadata (not written by sim replay)")
        attachments = [a.name for a in reader.iter_attachments()]
        power, state, links = [], [], []
        sink = {S.TOPIC_POWER: power, S.TOPIC_STATE: state, S.TOPIC_LINKS: links}
        for _, channel, message in reader.iter_messages(topics=list(sink), log_time_order=True):
            sink[channel.topic].append(json.loads(message.data))
    n = min(len(power), len(state), len(links))  # an interrupted step may be partly written
    power, state, links = power[:n], state[:n], links[:n]
    comp = ("blade_w", "induced_w", "parasite_w", "climb_w")
    return {
        "metadata": meta, "attachments": attachments, "n": n,
        "dt_s": float(meta[S.METADATA_RUN]["dt_s"]),
        "x": np.array([s["position"]["x"] for s in state]), "y": np.array([s["position"]["y"] for s in state]),
        "z": np.array([s["position"]["altitude_rel_m"] for s in state]),
        "phase": np.array([s["phase"] for s in state]),
        "total_w": np.array([p["total_w"] for p in power]),
        "components": {c: np.array([p["components"][c] for p in power]) for c in comp},
        "snr_db": np.array([[u["snr_db"] for u in m["users"]] for m in links]),
        "rate_bps": np.array([[u["rate_bps"] for u in m["users"]] for m in links]),
        "scheduled": np.array([m["scheduled_user"] for m in links], dtype=int),
        "users_m": json.loads(meta[S.METADATA_RUN].get("users_m", "[]")),
    }


def read_telemetry(path: str | Path, plan=None, scenario=None, mission=None) -> dict[str, Any]:
    """A real flight's telemetry log (.tlog) as read_log's dict: the logged track evaluated as a replay is.

    The track (sim.tlog) from arming to disarming is resampled at 20 Hz; its power comes from the
    logged velocity and acceleration (GPECM, planner.power), each user's rate from the logged
    positions, and the schedule from `plan` (mapped by progress along the path) or, with only
    `scenario`, the best schedule for the flown path. `mission` (the one flown) places the
    mission phase at its first and last path waypoints exactly; without it the phase is found
    from the plan's altitude. Users, airframe and link: `scenario`, else the plan's, else the paper's.
    """
    from sim.replay import evaluate
    from sim.tlog import read_tlog, to_flight

    track = read_tlog(path)
    flight = to_flight(track, mission=mission, plan=plan)
    if mission is None:
        from mavlink_bridge.mission import Mission

        mission = Mission(track.home, ())
    r = evaluate(flight, mission, plan, scenario, "logged")
    res = {k: v for k, v in r.results.items()}
    meta = {S.METADATA_RUN: {"status": "logged", "source": Path(path).name, "dt_s": str(flight.dt_s)},
            S.METADATA_RESULTS: {k: str(v) for k, v in res.items() if isinstance(v, (int, float))}}
    phases = np.array(["takeoff", "mission", "return", "landing"])[flight.phase]
    return {
        "metadata": meta, "attachments": [], "n": flight.n_steps, "dt_s": flight.dt_s,
        "x": flight.position_m[:, 0], "y": flight.position_m[:, 1], "z": flight.position_m[:, 2],
        "phase": phases, "total_w": r.total_w,
        "components": {"blade_w": r.power.blade_w, "induced_w": r.power.induced_w, "parasite_w": r.power.parasite_w,
                       "climb_w": r.climb_w},
        "snr_db": r.snr_db, "rate_bps": r.rate_bps, "scheduled": r.scheduled,
        "users_m": [list(u) for u in r.scenario.users_m], "results": res,
    }


def summarise_log(log: dict[str, Any]) -> dict[str, Any]:
    """Flight time, distance, energy, power, bits per user, EE flown vs planned, take-off and landing costs."""
    dt, n = log["dt_s"], log["n"]
    total = log["total_w"]
    mission = log["phase"] == "mission"
    takeoff = log["phase"] == "takeoff"
    landing = np.isin(log["phase"], ["return", "landing"])
    k = log["rate_bps"].shape[1] if n else 0
    served = log["scheduled"][:, None] == np.arange(k)[None, :]
    bits = np.sum(log["rate_bps"] * served, axis=0) * dt if n else np.zeros(0)
    e_mission = float(np.sum(total[mission])) * dt
    results = log["metadata"].get(S.METADATA_RESULTS, {})
    planned = results.get("ee_planned_bits_per_joule")
    ee_flown = float(np.min(bits)) / e_mission if e_mission > 0 and k else 0.0
    out = {
        "status": log["metadata"][S.METADATA_RUN].get("status", ""),
        "n_steps": n, "dt_s": dt,
        "flight_time_s": n * dt,
        "distance_m": float(np.sum(np.hypot(np.diff(log["x"]), np.diff(log["y"])))),
        "energy_j": float(np.sum(total)) * dt,
        "mean_power_w": float(np.mean(total)) if n else 0.0,
        "peak_power_w": float(np.max(total, initial=0.0)),
        "user_bits": [float(b) for b in bits],
        "min_user_bits": float(np.min(bits)) if k else 0.0,
        "mission_time_s": float(np.sum(mission)) * dt,
        "mission_energy_j": e_mission,
        "ee_flown_bits_per_joule": ee_flown,
        "ee_planned_bits_per_joule": float(planned) if planned else None,
        "takeoff_time_s": float(np.sum(takeoff)) * dt,
        "takeoff_energy_j": float(np.sum(total[takeoff])) * dt,
        "landing_time_s": float(np.sum(landing)) * dt,
        "landing_energy_j": float(np.sum(total[landing])) * dt,
        "attachments": log["attachments"],
    }
    if out["ee_planned_bits_per_joule"]:
        out["ee_flown_vs_planned"] = ee_flown / out["ee_planned_bits_per_joule"] - 1.0
    return out


def format_summary(s: dict[str, Any]) -> str:
    rows = [
        ("status", s["status"]),
        ("flight time", f"{s['flight_time_s']:.2f} s ({s['n_steps']} steps of {s['dt_s']:g} s)"),
        ("distance", f"{s['distance_m']:.1f} m"),
        ("energy", f"{s['energy_j']:.0f} J"),
        ("mean / peak power", f"{s['mean_power_w']:.1f} / {s['peak_power_w']:.1f} W"),
        ("bits per user", ", ".join(f"{b / 1e6:.2f}" for b in s["user_bits"]) + " Mbit"),
        ("worst-user bits", f"{s['min_user_bits'] / 1e6:.3f} Mbit"),
        ("mission", f"{s['mission_time_s']:.2f} s, {s['mission_energy_j']:.0f} J"),
        ("EE flown (mission)", f"{s['ee_flown_bits_per_joule']:.1f} bit/J"),
    ]
    if s["ee_planned_bits_per_joule"]:
        rows.append(("EE planned", f"{s['ee_planned_bits_per_joule']:.1f} bit/J "
                                   f"(flown {100 * s['ee_flown_vs_planned']:+.2f} %)"))
    if s.get("path_phase_s") is not None:
        rows.append(("path phase", f"{s['path_phase_s']:.2f} s (first to last path waypoint)"))
    if s.get("max_deviation_m") is not None:
        rows.append(("deviation", f"{s['max_deviation_m']:.2f} m (largest distance between track and plan)"))
    rows += [("take-off", f"{s['takeoff_time_s']:.2f} s, {s['takeoff_energy_j']:.0f} J"),
             ("return and landing", f"{s['landing_time_s']:.2f} s, {s['landing_energy_j']:.0f} J")]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def make_plots(log: dict[str, Any], folder: str | Path) -> list[Path]:
    """track.png (local map, users, scheduled user coloured), power.png (power and its parts), snr.png."""
    from planner.errors import pyplot

    plt = pyplot()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    t = np.arange(log["n"]) * log["dt_s"]
    users = np.asarray(log["users_m"], dtype=float).reshape(-1, 2)
    colours = plt.get_cmap("tab10")
    paths = []

    fig, ax = plt.subplots(figsize=(7, 7))
    ax.plot(log["x"], log["y"], color="0.8", lw=1, zorder=1)
    for k in range(-1, len(users)):
        sel = log["scheduled"] == k
        ax.scatter(log["x"][sel], log["y"][sel], s=2, color="0.5" if k < 0 else colours(k),
                   label="no user" if k < 0 else f"serving user {k}", zorder=2)
    for k, (ux, uy) in enumerate(users):
        ax.scatter([ux], [uy], marker="^", s=120, color=colours(k), edgecolor="k", zorder=3)
        ax.annotate(f"user {k}", (ux, uy), textcoords="offset points", xytext=(6, 6))
    ax.scatter([0], [0], marker="s", s=80, color="k", label="home", zorder=3)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title("Flown track, coloured by the user served")
    legend = ax.legend(loc="best", fontsize=8)
    for handle in legend.legend_handles:  # the track dots are tiny: show every key at one size
        handle.set_sizes([30])
    paths.append(folder / "track.png")
    fig.savefig(paths[-1], dpi=120, bbox_inches="tight")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.plot(t, log["total_w"], color="k", lw=1.5, label="total")
    for name, values in log["components"].items():
        ax.plot(t, values, lw=1, label=name.replace("_w", ""))
    _shade_phases(ax, t, log["phase"])
    ax.set_xlabel("time (s)")
    ax.set_ylabel("power (W)")
    ax.set_title("Propulsion power and its components")
    ax.legend(loc="upper right", fontsize=8)
    paths.append(folder / "power.png")
    fig.savefig(paths[-1], dpi=120, bbox_inches="tight")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(9, 4.5))
    for k in range(log["snr_db"].shape[1] if log["n"] else 0):
        ax.plot(t, log["snr_db"][:, k], color=colours(k), lw=1, label=f"user {k}")
        served = log["scheduled"] == k
        ax.scatter(t[served][::25], log["snr_db"][served, k][::25], s=4, color=colours(k))
    _shade_phases(ax, t, log["phase"])
    ax.set_xlabel("time (s)")
    ax.set_ylabel("SNR (dB)")
    ax.set_title("SNR per user (dots: while served)")
    ax.legend(loc="lower right", fontsize=8)
    paths.append(folder / "snr.png")
    fig.savefig(paths[-1], dpi=120, bbox_inches="tight")
    plt.close(fig)
    return paths


def _shade_phases(ax, t: np.ndarray, phase: np.ndarray) -> None:
    """Grey background outside the mission phase (take-off, return, landing)."""
    outside = phase != "mission"
    if not np.any(outside):
        return
    edges = np.flatnonzero(np.diff(np.concatenate([[0], outside.astype(int), [0]])))
    for lo, hi in zip(edges[::2], edges[1::2]):
        ax.axvspan(t[lo], t[min(hi, len(t) - 1)], color="0.92", zorder=0)
