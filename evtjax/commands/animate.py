"""--animate FILE.gif of `push`, `estimate` and `translate`: the flags, the checks made before
anything runs (the file name, then the engine), and the write."""

from __future__ import annotations

import sys
from pathlib import Path

from evtjax.commands.flags import count

FRAMES = 60  # evtjax.animation.MAX_FRAMES (not imported: --help stays without numpy)


def add_animate_flags(p, what: str) -> None:
    """--animate FILE.gif and --animate-frames N; `what` is what the animation shows."""
    p.add_argument(
        "--animate",
        type=Path,
        metavar="FILE.gif",
        help=f"draw {what} as an animation (.gif; .mp4 where matplotlib finds ffmpeg), in an "
        "existing folder",
    )
    p.add_argument(
        "--animate-frames",
        type=count("animation frames", 2, 600),
        default=FRAMES,
        help=f"about how many frames --animate draws, 2-600 (default {FRAMES})",
    )


def animate_path(args) -> Path | None:
    """The checked --animate file (None without the flag): refused in one line, before any
    simulation, when the folder is missing or the suffix is not .gif (or .mp4 with ffmpeg)."""
    if args.animate is None:
        return None
    from evtjax.animation import animation_path

    return animation_path(args.animate)


def check_engine(path: Path | None, engine: str | None) -> None:
    """With --animate, refuses (before the run) an engine whose pushes cannot be drawn."""
    if path is not None:
        from evtjax.animation import check_engine as check

        check(engine)


def write(path: Path, picture: tuple) -> None:
    """Draws picture = (stage, clips) into path and says where."""
    from evtjax.animation import write_animation

    print(f"wrote {write_animation(path, *picture)}", file=sys.stderr)
