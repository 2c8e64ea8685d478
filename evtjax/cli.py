"""`evtjax` command line: one subcommand per job, all in the object frame, mm and degrees.

argparse only: each subcommand is a module of `evtjax.commands` with `add(sub)`, which declares
its flags, and `run(args)`, which does the work (heavy imports happen inside `run`, so
`evtjax --help` is quick).
Every number is checked where it is parsed (finite, in the range the README documents, the flag's
own name and unit in the message) and every path before any work starts, so a user's mistake
prints one line and exits with status 2, before anything is simulated or compiled.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys


def _use_all_host_cores() -> None:
    # XLA on a CPU runs about one core per device. Batches that split over the devices (MJX
    # rollouts, the quasi-static engine) use every core only when XLA makes one device per core,
    # which it does only when asked before JAX starts; the commands below import JAX.
    if "jax" not in sys.modules and "xla_force_host_platform_device_count" not in os.environ.get(
        "XLA_FLAGS", ""
    ):
        flags = os.environ.get("XLA_FLAGS", "")
        count = os.cpu_count() or 1
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={count}".strip()


_use_all_host_cores()

from evtjax.commands import COMMANDS  # noqa: E402 - after XLA is told the device count
from evtjax.errors import EvtjaxError  # noqa: E402


class CommandLineError(Exception):
    """A flag argparse refused; the message is the whole line to print."""


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (the usage is one `--help` away) raised, not exited, so
    `main` returns 2 for them like for every other mistake."""

    def error(self, message):
        raise CommandLineError(f"{self.prog}: error: {message} (see {self.prog} --help)")


_NEGATIVE_VALUE = re.compile(r"-(\d|\.\d|inf|nan)", re.IGNORECASE)


def join_negative_values(argv: list[str]) -> list[str]:
    """`--flag -60,0` → `--flag=-60,0` for every `--flag` (values only: never after `--`)."""
    out: list[str] = []
    for i, token in enumerate(argv):
        if token == "--":
            return out + argv[i:]
        previous = out[-1] if out else ""
        if _NEGATIVE_VALUE.match(token) and previous.startswith("--") and "=" not in previous:
            out[-1] = f"{previous}={token}"
        else:
            out.append(token)
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="evtjax",
        description="How often do the Extended Voting Theorems and the modified ZMTEP hold?",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"evtjax.commands.{name}").add(sub)
    return parser


def _os_error_line(err: OSError) -> str:
    """An OSError no check caught (a disk filling up, a file vanishing): still one line that
    names the path."""
    where = err.filename if err.filename is not None else "file system"
    return f"{where}: {err.strerror or err}"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = parser.parse_args(join_negative_values(argv))
    except CommandLineError as err:
        print(err, file=sys.stderr)
        return 2
    try:
        args.run(args)
    except EvtjaxError as err:
        print(f"evtjax {args.command}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"evtjax {args.command}: error: {_os_error_line(err)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"evtjax {args.command}: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
