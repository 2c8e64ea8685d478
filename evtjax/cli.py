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
import contextlib
import importlib
import os
import re
import signal
import sys
from typing import NoReturn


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

import evtjax  # noqa: E402
from evtjax.commands import COMMANDS  # noqa: E402 - after XLA is told the device count
from evtjax.errors import EvtjaxError  # noqa: E402


class CommandLineError(Exception):
    """A flag argparse refused; the message is the whole line to print."""


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (the usage is one `--help` away) raised, not exited, so
    `main` returns 2 for them like for every other mistake."""

    def error(self, message) -> NoReturn:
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
    parser.add_argument("--version", action="version", version=f"evtjax {evtjax.__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"evtjax.commands.{name}").add(sub)
    _add_cache_flags(parser)
    return parser


def _add_cache_flags(parser: argparse.ArgumentParser) -> None:
    """--no-cache and --cache-stats on every command that does work (the leaves of the tree)."""
    actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not actions:
        parser.add_argument(
            "--no-cache",
            action="store_true",
            help="compile from scratch, without the persistent compilation cache "
            "(also EVTJAX_CACHE_DIR=off; see evtjax cache info)",
        )
        parser.add_argument(
            "--cache-stats",
            action="store_true",
            help="at the end, print the compilation cache's hits and misses on stderr",
        )
    for action in actions:
        for child in dict.fromkeys(action.choices.values()):
            _add_cache_flags(child)


def _compile_notice(cached: bool):
    def notice(what: str) -> None:
        tail = "once; later runs reuse it" if cached else "again: the compilation cache is off"
        line = f"evtjax: compiling {what}, {tail}"
        if "tqdm" in sys.modules:  # a progress bar may be drawn: the line goes above it
            from tqdm import tqdm

            tqdm.write(line, file=sys.stderr)
        else:
            print(line, file=sys.stderr, flush=True)

    return notice


def _os_error_line(err: OSError) -> str:
    """An OSError no check caught (a disk filling up, a file vanishing): still one line that
    names the path."""
    where = err.filename if err.filename is not None else "file system"
    return f"{where}: {err.strerror or err}"


def _exit_interrupted(signum, frame) -> None:
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(130)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = parser.parse_args(join_negative_values(argv))
    except CommandLineError as err:
        print(err, file=sys.stderr)
        return 2
    from evtjax import compile_cache

    chosen = compile_cache.settings(args.no_cache)
    if args.command != "cache":  # which only reads and removes folders
        chosen = compile_cache.enable(chosen)
    compile_cache.notice_fn = _compile_notice(chosen.directory is not None)
    counts = compile_cache.count_hits() if args.cache_stats else None
    try:
        args.run(args)
    except EvtjaxError as err:
        print(f"evtjax {args.command}: error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # The reader left (`evtjax push ... | head`): nothing more to say, as cat and grep do.
        # stdout goes to /dev/null so that the interpreter's last flush does not fail again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as err:
        print(f"evtjax {args.command}: error: {_os_error_line(err)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"evtjax {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        if counts is not None:
            where = chosen.directory or "off"
            print(
                f"evtjax: compilation cache {where}: {counts.hits} hits, {counts.misses} misses",
                file=sys.stderr,
            )
    return 0


def entry() -> None:
    """The `evtjax` command: main, then the exit. Once the work is over (or refused), a Ctrl-C
    would interrupt JAX's and Python's exit handlers with a traceback, so from then on it ends
    the process quietly, with status 130."""
    status = main()
    signal.signal(signal.SIGINT, _exit_interrupted)
    sys.exit(status)


if __name__ == "__main__":
    entry()
