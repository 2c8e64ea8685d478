"""The files a command reads or writes, checked before any work starts: input files readable and
regular, study directories existing, figure and output names in writable folders."""

from __future__ import annotations

from pathlib import Path

from evtjax.errors import EvtjaxError


def readable_file(path: Path, what: str = "file") -> Path:
    """An existing, readable regular file; EvtjaxError naming it otherwise. The kind is checked
    before the file is opened: opening a FIFO blocks until someone writes to it."""
    from evtjax.user_files import regular_file

    regular_file(path, what)
    try:
        with open(path, "rb") as f:
            f.read(1)
    except OSError as err:
        raise EvtjaxError(f"{path}: cannot read the {what} ({err.strerror or err})") from None
    return path


def existing_dirs(paths, what: str = "study directory") -> None:
    """Each path an existing directory (the store's own first check, made here before the store
    imports JAX, so a mistyped directory is one quick line)."""
    from evtjax.user_files import check_existing_dir

    for path in paths:
        check_existing_dir(path, what)


FIGURE_SUFFIXES = (".png", ".svg", ".pdf")


def png_path(path: Path, flag: str) -> Path:
    """Where a --plot figure goes: FILE.png, FILE.svg or FILE.pdf as given (the suffix picks the
    format), FILE without a suffix gets .png; its folder is created and must be writable. The
    caller prints the returned path, the one written."""
    from evtjax.study.store import check_writable, ensure_dir

    expected = "a .png, .svg or .pdf file name"
    if path.name in ("", ".", ".."):  # "", "/", "dir/..": no file name to write
        raise EvtjaxError(f"{flag}: expected {expected}, got {str(path)!r}")
    if path.suffix == "":
        path = path.with_name(path.name + ".png")
    elif path.suffix.lower() not in FIGURE_SUFFIXES:
        raise EvtjaxError(f"{flag}: expected {expected}, got {str(path)!r}")
    if path.is_dir():
        raise EvtjaxError(f"{path}: is a directory, expected a figure file name ({flag})")
    folder = ensure_dir(path.parent if str(path.parent) else Path("."), "directory")
    check_writable(folder)
    return path


def output_file(path: Path, flag: str) -> Path:
    """A file a command will write: a name (not "", "/" or a directory) in a writable folder."""
    from evtjax.study.store import check_writable

    if path.name in ("", ".", "..") or path.is_dir():
        raise EvtjaxError(f"{flag}: expected a file name to write, got {str(path)!r}")
    check_writable(path.parent if str(path.parent) else Path("."))
    return path
