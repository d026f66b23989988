"""The `ssrl` command: thin sub-commands over the experiment layer."""

from __future__ import annotations

import argparse
import sys

from ssrl._mujoco_gl import default_headless_backend


def _demo(args: argparse.Namespace) -> int:
    from ssrl.experiments.demo import run_demo

    run_demo(seed=args.seed)
    return 0


def _bench(args: argparse.Namespace) -> int:
    from ssrl.bench import run_benchmarks

    run_benchmarks(args.only or None, args.json)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ssrl", description="Situation-Sensitive Reinforcement Learning on a shared cart."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("demo", help="the Leader with a copying, idle and straight partner")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_demo)

    p = sub.add_parser("bench", help="costs against raw physics, side by side")
    p.add_argument("--only", nargs="*", help="benchmark rows to run (default: all)")
    p.add_argument("--json", help="also write the rows to this JSON file")
    p.set_defaults(func=_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    default_headless_backend()
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, FileExistsError) as e:
        print(f"ssrl {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
