"""The one exception hierarchy of the product.

    PlannerError
    ├── ScenarioError       a scenario file or value is wrong (names the field and value)
    ├── PlanFileError       a plan file cannot be read or breaks the contract
    ├── SolverError         a convex solve failed or the problem is infeasible
    └── OutputError         a result file cannot be written where asked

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
