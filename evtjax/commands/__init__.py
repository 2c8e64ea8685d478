"""The subcommands of `evtjax`, one module each: `add(sub)` declares its flags, `run(args)`
turns them into typed configs, calls the library and prints. Nothing below this package sees an
argparse Namespace, and the library never prints."""

COMMANDS = (
    "objects",
    "estimate",
    "run",
    "report",
    "merge",
    "replay",
    "push",
    "translate",
    "calibrate",
    "bench",
    "train",
    "cache",
)
# (commands.flags, commands.files and commands.trial_flags are shared helpers, not subcommands.)
