"""``qg`` entry point. A user's mistake (QGInputError) prints one line and exits 2, with no traceback."""

from __future__ import annotations

import argparse
import importlib
import sys

from qg_dist import __version__
from qg_dist.errors import QGInputError

# subcommand name -> module under qg_dist.cli providing add_parser(subparsers) and run(args) -> int | None
SUBCOMMANDS = ["synth", "render", "tile", "query", "select", "serve", "eval", "demo", "submit"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="qg", description="Find objects in 3D Gaussian Splatting scenes by text.")
    p.add_argument("--version", action="version", version=f"qg-dist {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in SUBCOMMANDS:
        importlib.import_module(f"qg_dist.cli.{name}").add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        rc = args.run(args)
    except QGInputError as exc:
        print(f"qg {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"qg {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
