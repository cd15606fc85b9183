"""The paper's three figures (Fig. 2-4): trajectories, instantaneous power, EE against T."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from planner.errors import pyplot
from planner.params import Scenario

_STYLE = {"gpecm": ("GPECM", "tab:blue"), "zeng": ("Zeng PECM (under GPECM)", "tab:red"),
          "pecm-ht": ("PECM-HT", "tab:green")}


def _finish(fig, ax, xlabel: str, ylabel: str, title: str, path: Path) -> Path:
    """Label, grid and legend the axes, then write the figure atomically and close it."""
    plt = pyplot()

    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=120, bbox_inches="tight")
    tmp.replace(path)
    plt.close(fig)
    return path


def make_figures(scenario: Scenario, out: Path, durations: list[float],
                 progress: Callable[[str], None] = lambda m: None) -> list[Path]:
    """Solve the three schemes at the scenario's T and at each of `durations`; write three PNGs."""
    plt = pyplot()  # before any solve: without matplotlib, say so at once

    from planner.optimiser import solve

    sweep = [scenario.with_duration(t) for t in durations]  # every T checked before any solve
    out.mkdir(parents=True, exist_ok=True)
    progress(f"solving the three schemes at T = {scenario.duration_s:g} s")
    plans = {s: solve(scenario, s) for s in _STYLE}
    paths = []

    fig, ax = plt.subplots(figsize=(6, 6))
    for s, plan in plans.items():
        label, colour = _STYLE[s]
        q = plan.positions_m
        ax.plot(q[:, 0], q[:, 1], ".-", ms=3, lw=1, color=colour, label=f"{label}: {plan.ee_bits_per_joule:.0f} bit/J")
    u = scenario.users
    ax.plot(u[:, 0], u[:, 1], "k^", ms=9, label="ground users")
    ax.plot(*scenario.start, "ks", ms=7, label="start / end")
    ax.set_aspect("equal")
    paths.append(_finish(fig, ax, "x (m, east)", "y (m, north)", f"Trajectories, T = {scenario.duration_s:g} s",
                         out / "fig2_trajectories.png"))

    fig, ax = plt.subplots(figsize=(7, 4))
    for s, plan in plans.items():
        label, colour = _STYLE[s]
        t = np.arange(len(plan.schedule)) * scenario.slot_s
        ax.plot(t, plan.power.total_w, color=colour, lw=1, label=label)
    paths.append(_finish(fig, ax, "time (s)", "propulsion power, exact GPECM (W)",
                         "Instantaneous propulsion power", out / "fig3_power.png"))

    ee = {s: [] for s in _STYLE}
    for sc in sweep:
        if sc == scenario:  # the figures' own T: already solved
            for s in _STYLE:
                ee[s].append(plans[s].ee_bits_per_joule)
            continue
        progress(f"solving the three schemes at T = {sc.duration_s:g} s")
        for s in _STYLE:
            ee[s].append(solve(sc, s).ee_bits_per_joule)
    fig, ax = plt.subplots(figsize=(6, 4))
    for s, values in ee.items():
        label, colour = _STYLE[s]
        ax.plot(durations, values, "o-", color=colour, label=label)
    paths.append(_finish(fig, ax, "T (s)", "energy efficiency (bit/J)", "EE against mission duration",
                         out / "fig4_ee_vs_T.png"))
    return paths
