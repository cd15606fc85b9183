"""Start-up: what a user waits for, from typing a command to its end, in fresh processes.

    python benchmarks/bench_startup.py [--runs 7]

Runs each command --runs times as a new process (the way a user meets it: interpreter start,
imports, work, exit) and prints every run's wall time and the median, side by side with the
in-process solve time, so the share that is start-up is visible:

- ``planner --help`` and ``sim --help``: nothing but start-up (targets: under 0.3 s);
- ``planner export --mission out.waypoints``: the whole main job on the paper scenario, in an
  empty temporary folder (target: under 1.0 s on a 2-core machine);
- the same solve in this process (``planner.optimiser.solve``, best of --runs), for reference.

The first run of each command is done once more before timing, so the file cache is warm for
all (the runs are cold processes, not a cold disk).
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGETS_S = {"planner --help": 0.3, "sim --help": 0.3, "planner export --mission out.waypoints": 1.0}


def _tool(name: str) -> str:
    """The console script beside this interpreter (the venv's), else the one on PATH."""
    here = Path(sys.executable).with_name(name)
    found = str(here) if here.exists() else shutil.which(name)
    if not found:
        raise SystemExit(f"{name}: not installed (pip install -e .)")
    return found


def time_command(argv: list[str], cwd: Path, runs: int) -> list[float]:
    """Wall times (s) of `runs` fresh processes of argv, after one untimed warm-up."""
    times = []
    for i in range(runs + 1):
        t0 = time.perf_counter()
        r = subprocess.run(argv, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, timeout=300)
        elapsed = time.perf_counter() - t0
        if r.returncode != 0:
            raise SystemExit(f"{' '.join(argv)}: exit {r.returncode}: {r.stderr.strip()}")
        if i:
            times.append(elapsed)
    return times


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7, help="timed runs of each command (default 7)")
    args = ap.parse_args()
    planner, sim = _tool("planner"), _tool("sim")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        cases = [("planner --help", [planner, "--help"]), ("sim --help", [sim, "--help"]),
                 ("planner export --mission out.waypoints", [planner, "export", "--mission", "out.waypoints", "--quiet"])]
        medians = {}
        for label, argv in cases:
            times = time_command(argv, work, args.runs)
            medians[label] = statistics.median(times)
            runs = "  ".join(f"{t:.3f}" for t in times)
            verdict = "meets" if medians[label] < TARGETS_S[label] else "MISSES"
            print(f"{label:40s} median {medians[label]:.3f} s  ({verdict} the {TARGETS_S[label]:g} s target)")
            print(f"{'':40s} runs   {runs}")
    from planner.optimiser import solve
    from planner.params import load_scenario

    scenario = load_scenario()
    solve(scenario, "gpecm")  # warm
    best = min(solve(scenario, "gpecm").solve_seconds for _ in range(args.runs))
    export = medians["planner export --mission out.waypoints"]
    print(f"{'paper solve in this process (best)':40s}        {best:.3f} s  "
          f"(start-up, imports and export are {export - best:.3f} s of the export's median)")
    return 0 if all(medians[k] < TARGETS_S[k] for k in TARGETS_S) else 1


if __name__ == "__main__":
    sys.exit(main())
