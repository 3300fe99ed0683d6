"""The `select2plan` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _demo(args: argparse.Namespace) -> int:
    from select2plan import _retrieval_demo

    _retrieval_demo.run(Path(args.out), n=args.frames, dim=args.dim, k=args.k,
                        lambda_=args.lambda_, seed=args.seed)
    return 0


def _unit_interval(text: str) -> float:
    """argparse type: a float in [0, 1]."""
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


def _positive_int(text: str) -> int:
    """argparse type: an int >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for tests and docs)."""
    p = argparse.ArgumentParser(prog="select2plan", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="retrieval demo: plain top-k vs exact MMR on a synthetic "
                       "memory, with timings and a picture")
    d.add_argument("--out", default="demo-out", help="output folder (default: demo-out)")
    d.add_argument("--frames", type=_positive_int, default=200_000,
                   help="memory size (default: 200000)")
    d.add_argument("--dim", type=_positive_int, default=768,
                   help="embedding dimension (default: 768)")
    d.add_argument("--k", type=_positive_int, default=10,
                   help="examples to pick (default: 10, as the paper)")
    d.add_argument("--lambda", dest="lambda_", type=_unit_interval, default=0.5,
                   help="MMR relevance weight in [0, 1] (default: 0.5)")
    d.add_argument("--seed", type=int, default=0)
    d.set_defaults(func=_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `select2plan` script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ValueError as e:
        print(f"select2plan: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
