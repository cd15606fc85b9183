"""The one exception hierarchy of the product.

    PlannerError
    ├── ScenarioError       a scenario file or value is wrong (names the field and value)
    ├── PlanFileError       a plan file cannot be read or breaks the contract
    ├── SolverError         a convex solve failed or the problem is infeasible
    ├── OutputError         a result file cannot be written where asked
    └── ExtraMissingError   an optional part (plots, the cvxpy reference) is not installed

    PlannerWarning          (a UserWarning) a value is legal but likely not what was meant
    └── ScenarioWarning     e.g. a T too short to reach every user

`mavlink_bridge` and `sim` derive their own errors (mission files, link time-outs) from
`PlannerError` so the command lines catch one type and print ``ErrorType: message``.
"""


class PlannerError(Exception):
    """Base class of every error the product raises on purpose."""


class ScenarioError(PlannerError, ValueError):
    """A scenario, airframe or channel value is invalid."""


class PlanFileError(PlannerError, ValueError):
    """A plan file is malformed or of an unknown version."""


class SolverError(PlannerError, RuntimeError):
    """A convex sub-problem could not be solved to the required accuracy."""


class OutputError(PlannerError, OSError):
    """A result file cannot be written (missing folder, no permission, disk full)."""


class ExtraMissingError(PlannerError, ImportError):
    """An optional dependency is not installed; the message says which extra brings it."""


def require_extra(module: str, extra: str, what: str):
    """Import and return `module`, or raise ExtraMissingError saying `pip install 'uav-ee-planner[extra]'`."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise ExtraMissingError(f"{what} needs {module.split('.')[0]}, which is not installed: "
                                f"pip install 'uav-ee-planner[{extra}]'") from None


def pyplot():
    """matplotlib.pyplot on the Agg backend (files only, no screen), or ExtraMissingError naming [plots]."""
    matplotlib = require_extra("matplotlib", "plots", "drawing figures")
    matplotlib.use("Agg")
    return require_extra("matplotlib.pyplot", "plots", "drawing figures")


class PlannerWarning(UserWarning):
    """Base class of the product's warnings: the input works, but probably not as its author meant."""


class ScenarioWarning(PlannerWarning):
    """A scenario is solvable but odd (the UAV cannot reach every user within T)."""


def show_warnings_as_lines(stream=None) -> None:
    """Print the product's warnings as one line ``warning: message`` (for the command lines)."""
    import sys
    import warnings

    default = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, PlannerWarning):
            print(f"warning: {message}", file=stream or sys.stderr)
        else:
            default(message, category, filename, lineno, file, line)

    warnings.showwarning = show
