"""`sim`: the replay simulator's command line. Replay, review and stream are not built yet."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sim", description="Kinematic replay of exported missions "
                                     "(replay, review, stream: not available in this version).")
    parser.parse_args(argv)
    print("sim: no simulator commands in this version yet; missions come from 'planner export'", file=sys.stderr)
    return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
