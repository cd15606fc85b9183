"""`planner`: solve, compare, figures, and the commands other packages register. A thin shell over the library.

The packages that own a command register it in the entry-point group ``uav_ee_planner.commands``
(pyproject.toml): each entry point names a `Command`. `mavlink_bridge` provides ``export`` and
``upload``, so `planner` never imports the MAVLink side; the shell only finds what is installed.
A command's arguments are added only when that command runs, and heavy modules are imported
only where they are used, so ``planner --help`` starts in well under a second.

Errors the product raises on purpose print as one line ``ErrorType: message`` and exit 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from planner.errors import OutputError, PlannerError, ScenarioError, show_warnings_as_lines

if TYPE_CHECKING:  # the annotations only: planner.params imports numpy
    from planner.params import Scenario

SCHEMES = ("gpecm", "zeng", "pecm-ht")
#: The entry-point group in which packages register their `planner` commands.
COMMAND_GROUP = "uav_ee_planner.commands"


@dataclass(frozen=True)
class Command:
    """A `planner` sub-command: its name and one-line help, how to add its arguments, how to run it.

    add_arguments(parser) is called only when the command is the one being run (or its help is
    asked for); run(args) returns the exit code and may raise PlannerError, which the shell prints.
    """

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


def _progress(entry: dict) -> None:
    print(f"  {entry['phase']:6s} iter {entry['iteration']:3d}  EE(SCA) {entry['ee_surrogate_bits_per_joule']:9.2f}"
          f"  EE(exact, rounded) {entry['ee_exact_bits_per_joule']:9.2f} bit/J", file=sys.stderr)


def _scenario(args) -> Scenario:
    from planner.params import load_scenario

    scenario = load_scenario(getattr(args, "scenario", None))
    if getattr(args, "T", None) is not None:
        scenario = scenario.with_duration(args.T)
    return scenario


def _parse_durations(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",")]  # an empty entry fails here too
    except ValueError:
        raise ScenarioError(f"--T: expected comma-separated seconds, got {text!r}") from None


def solve_plan(scenario: Scenario, model: str, quiet: bool = False):
    from planner.optimiser import solve

    if not quiet:
        print(f"solving {model} for T = {scenario.duration_s:g} s, N = {scenario.n_slots} slots, "
              f"K = {len(scenario.users_m)} users", file=sys.stderr)
    kw = {} if model == "pecm-ht" else {"progress": None if quiet else _progress}
    return solve(scenario, model, **kw)


def cmd_solve(args) -> int:
    from planner.plan import save_plan

    if args.out and not Path(args.out).parent.is_dir():
        raise OutputError(f"--out: folder {str(Path(args.out).parent)!r} does not exist")
    plan = solve_plan(_scenario(args), args.model, quiet=args.quiet)
    if args.out:
        save_plan(plan, args.out)
    s = plan.summary()
    if args.json:
        print(json.dumps(s, indent=1, allow_nan=False))
    else:
        rows = [("model", s["model"]), ("EE", f"{s['ee_bits_per_joule']:.2f} bit/J"),
                ("worst-user bits", f"{s['min_user_bits']:.4e}"), ("energy", f"{s['energy_j']:.1f} J"),
                ("mean power", f"{s['mean_power_w']:.1f} W"), ("flight time", f"{s['flight_time_s']:g} s"),
                ("AO iterations", str(s["ao_iterations"])), ("converged", str(s["converged"])),
                ("solve time", f"{s['solve_seconds']:.2f} s")]
        if args.out:
            rows.append(("plan", args.out))
        for k, v in rows:
            print(f"{k:16s} {v}")
    return 0


def compare(scenario: Scenario, durations: list[float], quiet: bool = True) -> list[dict]:
    """EE, energy, worst-user bits and smoothness of the three schemes for each T."""
    from planner.metrics import smoothness

    rows = []
    sweep = [scenario.with_duration(t) for t in durations]  # every T checked before any solve
    for sc in sweep:
        for scheme in SCHEMES:
            plan = solve_plan(sc, scheme, quiet=quiet)
            s = plan.summary()
            rows.append({"T_s": sc.duration_s, "scheme": scheme, "ee_bits_per_joule": s["ee_bits_per_joule"],
                         "energy_j": s["energy_j"], "min_user_bits": s["min_user_bits"],
                         "mean_power_w": s["mean_power_w"], **smoothness(plan.positions_m, sc.slot_s),
                         "solve_seconds": s["solve_seconds"]})
    return rows


def cmd_compare(args) -> int:
    from planner.params import load_scenario

    scenario = load_scenario(args.scenario)
    rows = compare(scenario, _parse_durations(args.T), quiet=args.quiet)
    if args.json:
        print(json.dumps(rows, indent=1, allow_nan=False))
        return 0
    print(f"{'T (s)':>6} {'scheme':8} {'EE (bit/J)':>11} {'energy (J)':>11} {'worst user (Mbit)':>18} "
          f"{'mean P (W)':>10} {'mean |a|':>9} {'max |a|':>8} {'start':>6} {'end stop':>8} {'turns>90':>8}")
    for r in rows:
        print(f"{r['T_s']:6g} {r['scheme']:8} {r['ee_bits_per_joule']:11.1f} {r['energy_j']:11.0f} "
              f"{r['min_user_bits'] / 1e6:18.2f} {r['mean_power_w']:10.1f} {r['mean_accel_mps2']:9.2f} "
              f"{r['max_accel_mps2']:8.1f} {r['start_mps2']:6.1f} {r['final_stop_mps2']:8.1f} {r['sharp_turns']:8d}")
    return 0


def cmd_figures(args) -> int:
    from planner.figures import make_figures
    from planner.params import load_scenario

    paths = make_figures(load_scenario(args.scenario), Path(args.out), _parse_durations(args.T),
                         progress=lambda msg: print(msg, file=sys.stderr))
    for p in paths:
        print(p)
    return 0


SCENARIO_HELP = "scenario: a built-in name (paper, stock-multicopter) or a TOML file (default: paper)"


def _solve_arguments(s: argparse.ArgumentParser) -> None:
    s.add_argument("--scenario", help=SCENARIO_HELP)
    s.add_argument("--T", type=float, help="mission duration in s (overrides the scenario)")
    s.add_argument("--model", choices=SCHEMES, default="gpecm")
    s.add_argument("--out", help="write the plan JSON here")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    s.add_argument("--quiet", action="store_true", help="no progress on stderr")


def _compare_arguments(c: argparse.ArgumentParser) -> None:
    c.add_argument("--scenario", help=SCENARIO_HELP)
    c.add_argument("--T", default="100,150,200,250", help="comma-separated durations, s")
    c.add_argument("--json", action="store_true")
    c.add_argument("--quiet", action="store_true", default=True, help=argparse.SUPPRESS)


def _figures_arguments(f: argparse.ArgumentParser) -> None:
    f.add_argument("--scenario", help=SCENARIO_HELP)
    f.add_argument("--out", default="figs")
    f.add_argument("--T", default="100,150,200,250", help="durations of the EE-vs-T figure, s")


BUILT_IN = (
    Command("solve", "optimise trajectory and schedule; write a plan", _solve_arguments, cmd_solve),
    Command("compare", "GPECM vs Zeng vs PECM-HT for several T", _compare_arguments, cmd_compare),
    Command("figures", "the paper's three figures as PNG (needs matplotlib: pip install 'uav-ee-planner[plots]')",
            _figures_arguments, cmd_figures),
)


def _unavailable(name: str, exc: Exception) -> Command:
    """A registered command whose package cannot be imported: it says why when run."""
    def run(args) -> int:
        raise PlannerError(f"planner {name}: not available ({type(exc).__name__}: {exc})")
    return Command(name, f"(not available: {type(exc).__name__})", lambda p: None, run)


def commands() -> list[Command]:
    """The built-in commands, then those registered in COMMAND_GROUP, by name."""
    from importlib.metadata import entry_points

    found = {c.name: c for c in BUILT_IN}
    for ep in sorted(entry_points(group=COMMAND_GROUP), key=lambda e: e.name):
        if ep.name in found:
            continue
        try:
            cmd = ep.load()
        except Exception as exc:  # a broken plug-in must not take the other commands down
            cmd = _unavailable(ep.name, exc)
        found[ep.name] = cmd
    return list(found.values())


class ArgumentParser(argparse.ArgumentParser):
    """argparse, but a bad option is one line (``prog: error: ... (see prog --help)``), exit 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _chosen(argv: list[str]) -> str | None:
    """The sub-command named on the command line: the first word that is not an option."""
    return next((a for a in argv if not a.startswith("-")), None)


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser; only the command named in `argv` gets its arguments (all of them when argv is None)."""
    p = ArgumentParser(prog="planner", description="Energy-efficient UAV trajectory and schedule (GPECM).")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = _chosen(argv) if argv is not None else None
    for cmd in commands():
        sp = sub.add_parser(cmd.name, help=cmd.help, description=cmd.help)
        if argv is None or cmd.name == chosen:
            cmd.add_arguments(sp)
        sp.set_defaults(func=cmd.run)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    show_warnings_as_lines()
    args = build_parser(argv).parse_args(argv)
    try:
        return args.func(args)
    except PlannerError as exc:
        print(f"{type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
