"""The ``gcs-alloc`` command line: sub-commands parse their flags and call the library.

Exit status: 0 success, 2 a user's mistake (bad input or config, said in one line on stderr).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gcs_alloc import __version__
from gcs_alloc.alloc.policies import DEFAULT_POLICY, POLICIES


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gcs-alloc",
        description="Uncertainty-aware task allocation for a MAVLink drone fleet.",
    )
    parser.add_argument("--version", action="version", version=f"gcs-alloc {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    solve = sub.add_parser("solve", help="decide allocations for scenarios given as JSON")
    solve.add_argument("--input", required=True, metavar="FILE",
                       help="a .json scenario (or list), a .jsonl file (one per line), or - (stdin)")
    solve.add_argument("--policy", choices=POLICIES, default=None,
                       help=f"override each scenario's policy (default: the scenario's, else "
                            f"{DEFAULT_POLICY})")

    paper = sub.add_parser("paper", help="reproduce the paper's scenarios and measure the policies")
    paper.add_argument("--samples", type=int, default=100_000,
                       help="Monte Carlo samples of the true positions (default 100000)")
    paper.add_argument("--seed", type=int, default=0)
    paper.add_argument("--out", type=Path, default=Path("logs/paper-scenarios.png"),
                       help="PNG figure to write (default logs/paper-scenarios.png)")
    paper.add_argument("--no-figure", action="store_true", help="skip the figure")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "solve":
        from gcs_alloc.cli.solve import run_solve

        return run_solve(args.input, args.policy, sys.stdout, sys.stderr)
    if args.command == "paper":
        from gcs_alloc.cli.paper import run_paper

        if args.samples < 1:
            sys.stderr.write("gcs-alloc paper: --samples must be at least 1\n")
            return 2
        return run_paper(args.samples, args.seed, None if args.no_figure else args.out, sys.stdout)
    raise AssertionError(f"unhandled command {args.command}")


if __name__ == "__main__":
    sys.exit(main())
