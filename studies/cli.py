"""eabs: simulate, synthesise, reproduce and verify the fuzzy fault-tolerant anti-skid brake.

Run "eabs COMMAND --help" for the options of one command.
"""
from __future__ import annotations

import argparse
import importlib
import sys

#: Sub-command modules; each defines ``register(subparsers)`` and sets ``func`` on its parser.
COMMANDS = ("model", "simulate", "synth", "reproduce", "montecarlo", "tune", "verify", "bench")


def package_version() -> str:
    """Installed version of the eabs-jax distribution (else the one in pyproject.toml)."""
    try:
        from importlib.metadata import version

        return version("eabs-jax")
    except Exception:  # noqa: BLE001 - not installed: read the source tree's pyproject
        import tomllib
        from pathlib import Path

        pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
        return tomllib.loads(pyproject.read_text())["project"]["version"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="eabs", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}",
                        help="print the package version and exit")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        importlib.import_module(f"studies.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)  # float64 at the entry point, never at import
    from studies.compilation_cache import enable_compilation_cache
    from studies.validation import check_args

    enable_compilation_cache()  # a second invocation of the same study loads its programs

    args = build_parser().parse_args(argv)
    from studies import progress

    quiet = getattr(args, "quiet", False) or getattr(args, "no_progress", False)
    try:
        from studies.compilation_cache import check_cache_folders

        check_cache_folders()
        check_args(args)  # every command's inputs, before any long work
        with progress.command(args.command, enabled=not quiet):
            return int(args.func(args) or 0)
    except ValueError as err:  # bad input: a clear message, no traceback
        print(f"eabs {args.command}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # a file that cannot be read or written: name it
        where = err.filename or "a file"
        print(f"eabs {args.command}: error: {where}: {err.strerror or err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
