"""Entry point of the `flatport` command. Each sub-command lives in its own module exposing
`add_parser(subparsers)` (registers its name, help and options, and sets `func`) and is listed below."""

import argparse
import importlib
import sys

# One module per sub-command, in the order `flatport --help` lists them.
_COMMAND_MODULES = (
    "flatport.cli.demo",
    "flatport.cli.calibrate",
    "flatport.cli.calibrate_in_air",
    "flatport.cli.triangulate",
    "flatport.cli.match",
    "flatport.cli.dense",
)


def build_parser():
    parser = argparse.ArgumentParser(
        prog="flatport",
        description="Exact flat-port refraction for underwater cameras.",
        epilog="Compiled kernels are kept in JAX's persistent compilation cache, by default in "
        "$XDG_CACHE_HOME/flatport/jax (~/.cache/flatport/jax); FLATPORT_CACHE_DIR=DIR moves it, "
        "FLATPORT_CACHE_DIR=off or --no-compile-cache turns it off.",
    )
    parser.add_argument(
        "--no-compile-cache",
        action="store_true",
        help="compile every kernel afresh instead of loading it from the persistent compilation cache",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMAND_MODULES:
        importlib.import_module(name).add_parser(sub)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    if not args.no_compile_cache:
        import flatport

        flatport.enable_compilation_cache()
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as err:
        print(f"flatport {args.command}: error: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
