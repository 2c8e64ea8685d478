"""The one exception type a user can cause, and how its messages read."""

from __future__ import annotations


class EvtjaxError(Exception):
    """Bad input from a user: an asset, a study file, a command-line value.

    The message names where the input came from, the field, and what was expected, so the
    command line can print it on one line without a traceback.
    """


def input_error(source: object, field: str, expected: str, got: object = None) -> EvtjaxError:
    """Builds `EvtjaxError("<source>: <field>: expected <expected>, got <got>")`."""
    got_text = "" if got is None else f", got {got!r}"
    return EvtjaxError(f"{source}: {field}: expected {expected}{got_text}")
