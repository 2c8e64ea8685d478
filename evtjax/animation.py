"""Animations of simulated pushes, drawn top-down in the world frame (O at the object's canonical
pose), in mm: the outline moving over its start pose, the true CoM and its trace, the finger(s)
as circles of their radius on their commanded lines, the contact normal and the friction cone
at first contact, and a title with the engine, the rotation so far and the time. `evtjax push`
draws one push, `evtjax estimate` each push with the CoM region and estimate after it (one
group of frames per push), `evtjax translate` the plan's jaw pushes with the goal tolerances.

`push` keeps the trajectory of the push it runs (sim.push.push(n_frames=K)); `estimate` and
`translate` simulate their pushes again with it kept, with the same inputs and engine, so the
same outcomes. GIF through matplotlib's PillowWriter; .mp4 where matplotlib finds ffmpeg.
matplotlib is imported only when a file is written, and `animation_path` checks a name without
it (or JAX) before anything runs.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from evtjax.errors import EvtjaxError

if TYPE_CHECKING:
    from evtjax.objects import ObjectSpec

SUFFIXES = (".gif", ".mp4")
MAX_FRAMES = 60  # a push in 60 frames at 100 dpi: a GIF of a few hundred kB
DPI = 100
FPS = 15
FIGSIZE = (5.0, 5.0)  # inches: 500 x 500 pixels at DPI
CONE_LENGTH = 15e-3  # m, the drawn normal and friction-cone edges
NO_SIMULATION = "--animate: the {} engine simulates no push to draw; use --engine mujoco"


# ---------------------------------------------------------------------------------------------
# Checks made before anything is simulated (no matplotlib, no JAX)


def animation_path(path: Path, flag: str = "--animate") -> Path:
    """`path` if an animation can be written there: a .gif name (or .mp4 where matplotlib finds
    ffmpeg) in an existing, writable folder; EvtjaxError naming the flag otherwise."""
    path = Path(path)
    if path.name in ("", ".", "..") or path.suffix.lower() not in SUFFIXES:
        raise EvtjaxError(f"{flag}: expected a .gif (or .mp4) file name, got {str(path)!r}")
    if path.is_dir():
        raise EvtjaxError(f"{flag}: {path} is a directory, expected an animation file name")
    folder = path.parent
    if not folder.is_dir():
        raise EvtjaxError(f"{flag}: {path}: no such folder {str(folder)!r} (create it first)")
    writable = os.access(folder, os.W_OK | os.X_OK)
    if not writable or (path.exists() and not os.access(path, os.W_OK)):
        raise EvtjaxError(f"{flag}: {path}: cannot write there (permission denied)")
    if path.suffix.lower() == ".mp4":
        from matplotlib import animation

        if not animation.writers.is_available("ffmpeg"):
            raise EvtjaxError(
                f"{flag}: {path}: an .mp4 needs ffmpeg, which matplotlib does not find; "
                "use a .gif file name"
            )
    return path


def check_engine(engine: str | None) -> None:
    """Refuses, before the run, a push source that simulates nothing to draw (the MVT's votes;
    every simulator keeps its trajectory). None: the default simulator."""
    from evtjax.sim.config import ENGINES

    if engine in ENGINES and not ENGINES[engine].simulates:
        raise EvtjaxError(NO_SIMULATION.format(engine))


# ---------------------------------------------------------------------------------------------
# What is drawn


@dataclasses.dataclass(frozen=True)
class Stage:
    """What every frame shares. spec: the ObjectSpec. com: (2,) m, the true CoM in O. radius: m,
    the fingers'. mu_p: the true pusher friction (the cone's half-angle is atan mu_p). engine:
    the simulator's name. target: (2,) m, where a translation should take O's origin, and
    tolerance: m around it (None: no goal)."""

    spec: ObjectSpec
    com: np.ndarray
    radius: float
    mu_p: float
    engine: str
    target: np.ndarray | None = None
    tolerance: float | None = None


@dataclasses.dataclass(frozen=True)
class Clip:
    """One push as drawn (host numpy, SI, world frame).

    poses: (K, 3) [x, y, θ] of the object. fingers: (K, F, 2) the finger centres. times: (K,)
    s. lines: (F, 2, 2) each finger's commanded line (start, end). label: the title's words.
    regions: the CoM region's outline (R, 2) m in O during the push and after it, estimates:
    the CoM estimate (2,) m in O during and after (None: not drawn). With an "after" the clip
    ends on one more frame that shows it.
    """

    poses: np.ndarray
    fingers: np.ndarray
    times: np.ndarray
    lines: np.ndarray
    label: str
    regions: tuple = (None, None)
    estimates: tuple = (None, None)

    @property
    def held(self) -> bool:
        return self.regions[1] is not None or self.estimates[1] is not None


def make_clip(
    poses, fingers, times, direction, label: str, keep: int | None = None, **after
) -> Clip:
    """A Clip from one push's trajectory (poses (K, 3), fingers (K, 2) or (K, F, 2), times
    (K,)), its lines along `direction` (2,) in the world from each finger's start to as far
    as it went; keep: at most this many of the K instants (evenly, the first and last kept)."""
    poses, times = np.asarray(poses, dtype=float), np.asarray(times, dtype=float)
    fingers = np.asarray(fingers, dtype=float).reshape(len(poses), -1, 2)
    if keep is not None and keep < len(poses):
        index = np.unique(np.linspace(0, len(poses) - 1, keep).round().astype(int))
        poses, fingers, times = poses[index], fingers[index], times[index]
    direction = np.asarray(direction, dtype=float)
    start = fingers[0]
    reach = np.max((fingers - start) @ direction, axis=0)
    lines = np.stack([start, start + reach[:, None] * direction], axis=1)
    return Clip(poses, fingers, times, lines, label, **after)


def first_contacts(stage: Stage, clip: Clip, tol: float) -> list:
    """Per finger, None or (k, point (2,) m, inward normal (2,)) in O: the first instant its
    surface is within `tol` of the outline, and where."""
    from evtjax import geometry

    boundary = geometry.Outline(stage.spec.outline)
    found = []
    for f in range(clip.fingers.shape[1]):
        local = geometry.rotate(clip.fingers[:, f] - clip.poses[:, :2], -clip.poses[:, 2])
        s, dist = boundary.project(local)
        touch = dist - stage.radius <= tol
        if not touch.any():
            found.append(None)
            continue
        k = int(np.argmax(touch))
        point, normal, _ = boundary.at(s[k : k + 1])
        found.append((k, point[0], normal[0]))
    return found


def _placed(points, pose) -> np.ndarray:
    """Points (N, 2) in O → the world, the object at pose (3,)."""
    from evtjax import geometry

    return geometry.rotate(np.asarray(points, dtype=float), pose[2]) + pose[:2]


def _frames(clips: list[Clip]) -> list[tuple[int, int, int]]:
    """(clip, instant, phase) of every frame: each instant (phase 0), then the held frame
    (phase 1) of a clip with something to show after its push."""
    out = []
    for c, clip in enumerate(clips):
        out += [(c, k, 0) for k in range(len(clip.times))]
        if clip.held:
            out.append((c, len(clip.times) - 1, 1))
    return out


def _limits(stage: Stage, clips: list[Clip]) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners (2,) mm of a square view that holds every frame."""
    points = [stage.spec.outline]
    for clip in clips:
        points += [_placed(stage.spec.outline, pose) for pose in clip.poses]
        points += [clip.fingers.reshape(-1, 2), clip.lines.reshape(-1, 2)]
    if stage.target is not None:
        points.append(_placed(stage.spec.outline, np.array([*stage.target, 0.0])))
    xy = np.concatenate(points) * 1e3
    lo, hi = xy.min(0), xy.max(0)
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2 + stage.radius * 1e3 + 8.0
    return centre - half, centre + half


class _Picture:
    """The artists of one animation (mm), moved to each frame by `show`."""

    def __init__(self, ax, stage: Stage, clips: list[Clip], tol: float):
        from matplotlib.patches import Circle, Polygon

        from evtjax.report import draw_outline

        self.ax, self.stage, self.clips = ax, stage, clips
        self.contacts = [first_contacts(stage, clip, tol) for clip in clips]
        draw_outline(ax, stage.spec)  # the start pose: world = O at the canonical pose
        empty = np.zeros((3, 2))
        self.body = Polygon(empty, closed=True, fc=(1.0, 0.5, 0.05, 0.25), ec="tab:orange", lw=1.5)
        self.region = Polygon(empty, closed=True, fc="tab:green", alpha=0.35, lw=0)
        ax.add_patch(self.body)
        ax.add_patch(self.region)
        n_fingers = max(clip.fingers.shape[1] for clip in clips)
        r = stage.radius * 1e3
        self.fingers = [Circle((0, 0), r, fc="0.35", ec="k", zorder=4) for _ in range(n_fingers)]
        for finger in self.fingers:
            ax.add_patch(finger)
        line = lambda *a, **k: ax.plot([], [], *a, **k)[0]  # noqa: E731
        self.lines = [line(":", color="tab:red", lw=1.2) for _ in range(n_fingers)]
        self.normals = [line("-", color="tab:purple", lw=1.4) for _ in range(n_fingers)]
        self.cones = [line("--", color="tab:purple", lw=1) for _ in range(n_fingers)]
        self.trace = line("-", color="tab:green", lw=1)
        self.com = line("o", color="tab:green", mec="k", ms=7, zorder=5, label="true CoM")
        guessed = any(e is not None for clip in clips for e in clip.estimates)
        self.estimate = line(
            "o", color="tab:red", mec="k", ms=5, zorder=5, label="estimate" if guessed else None
        )
        self.moving = [self.body, self.region, *self.fingers, *self.lines, *self.normals]
        self.moving += [*self.cones, self.trace, self.com, self.estimate]
        ax.set_title(" ", fontsize=9)
        self.heading = ax.title  # `_pin_background` moves it to the figure
        if stage.target is not None:
            self._draw_goal()
        lo, hi = _limits(stage, clips)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_autoscale_on(False)

    def _draw_goal(self) -> None:
        """The object at its goal (dashed) and the tolerance circle around the target."""
        from matplotlib.patches import Circle

        stage = self.stage
        goal = _placed(stage.spec.outline, np.array([*stage.target, 0.0])) * 1e3
        closed = np.vstack([goal, goal[:1]])
        self.ax.plot(closed[:, 0], closed[:, 1], "--", color="tab:blue", lw=1, label="goal")
        t = stage.target * 1e3
        self.ax.plot(*t, "x", color="tab:blue")
        ring = Circle(t, max(stage.tolerance or 0.0, 1e-4) * 1e3, fill=False, ec="tab:blue")
        self.ax.add_patch(ring)

    def show(self, c: int, k: int, phase: int) -> None:
        stage, clip = self.stage, self.clips[c]
        pose = clip.poses[k]
        self.body.set_xy(_placed(stage.spec.outline, pose) * 1e3)
        com = np.stack([_placed(stage.com[None], p)[0] for p in clip.poses[: k + 1]]) * 1e3
        self.com.set_data(com[-1:, 0], com[-1:, 1])
        self.trace.set_data(com[:, 0], com[:, 1])
        for f, finger in enumerate(self.fingers):
            there = f < clip.fingers.shape[1]
            finger.set_visible(there)
            if there:
                finger.center = tuple(clip.fingers[k, f] * 1e3)
                self.lines[f].set_data(*(clip.lines[f] * 1e3).T)
            self._show_contact(f, self.contacts[c][f] if there else None, clip, k)
        self._show_in_object(self.region, clip.regions[phase], pose, patch=True)
        self._show_in_object(self.estimate, clip.estimates[phase], pose)
        self.heading.set_text(self._title(clip, k, phase))

    def _show_contact(self, f: int, contact, clip: Clip, k: int) -> None:
        """The normal and the friction cone where finger f first touched, from then on (they
        move with the object)."""
        if contact is None or k < contact[0]:
            self.normals[f].set_data([], [])
            self.cones[f].set_data([], [])
            return
        from evtjax import geometry

        _, point, normal = contact
        alpha = math.atan(self.stage.mu_p)
        edges = geometry.rotate(np.stack([normal, normal]), np.array([alpha, -alpha]))
        local = np.stack([point + CONE_LENGTH * edges[0], point, point + CONE_LENGTH * edges[1]])
        cone = _placed(local, clip.poses[k]) * 1e3
        self.cones[f].set_data(cone[:, 0], cone[:, 1])
        tip = _placed(np.stack([point, point + CONE_LENGTH * normal]), clip.poses[k]) * 1e3
        self.normals[f].set_data(tip[:, 0], tip[:, 1])

    def _show_in_object(self, artist, points, pose, patch: bool = False) -> None:
        """A region outline (R, 2) or a point (2,) m in O, carried by the object (None: hidden)."""
        artist.set_visible(points is not None)
        if points is None:
            return
        xy = _placed(np.atleast_2d(points), pose) * 1e3
        if patch:
            artist.set_xy(xy)
        else:
            artist.set_data(xy[:, 0], xy[:, 1])

    def _title(self, clip: Clip, k: int, phase: int) -> str:
        pose = clip.poses[k]
        turn = math.degrees(pose[2] - clip.poses[0, 2])
        text = f"{self.stage.spec.name}, {self.stage.engine}: {clip.label}"
        text += ", region after it" if phase else ""
        text += f"\nt {clip.times[k]:.2f} s, dtheta {turn:+.2f} deg"
        if self.stage.target is not None:
            off = np.linalg.norm(pose[:2] - self.stage.target) * 1e3
            text += f", {off:.1f} mm off the target, theta {math.degrees(pose[2]):+.2f} deg"
        return text


def write_animation(path: Path, stage: Stage, clips: list[Clip], *, fps: int = FPS) -> Path:
    """Draws the clips one after another into `path` (.gif through PillowWriter, .mp4 through
    ffmpeg) at DPI, one frame per kept instant (and one held frame per clip with an after);
    EvtjaxError naming the file when it cannot be written."""
    import matplotlib

    if "matplotlib.pyplot" not in sys.modules:  # written to a file, never shown
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation

    from evtjax.sim.config import OutcomeThresholds

    frames = _frames(clips)
    fig, ax = plt.subplots(figsize=FIGSIZE)
    picture = _Picture(ax, stage, clips, OutcomeThresholds().touch_tol)
    ax.legend(fontsize=7, loc="upper right")  # before any artist is hidden
    picture.show(*frames[0])  # a title of two lines before the layout makes room for it
    fig.tight_layout()
    picture.heading = _pin_background(fig, ax, picture.moving)
    gif = Path(path).suffix.lower() == ".gif"
    writer = animation.PillowWriter(fps=fps) if gif else animation.FFMpegWriter(fps=fps)
    try:
        # The writer driven directly: FuncAnimation would draw each frame three times.
        with writer.saving(fig, path, DPI):
            for frame in frames:
                picture.show(*frame)
                writer.grab_frame()
    except OSError as err:
        raise EvtjaxError(f"{path}: cannot write the animation ({err.strerror or err})") from None
    finally:
        plt.close(fig)
    return Path(path)


def _pin_background(fig, ax, moving: list):
    """Draws what never moves (axes, ticks, the start outline, the goal, the legend) once, pins
    that picture under the figure and hides those artists, the axes' title moved to a figure
    text where it was (it is placed by the hidden axis): each frame then draws only the moving
    artists and that text (the tick labels' text was most of a frame's cost). Returns it."""
    import io

    fig.canvas.draw()  # places the title
    box = ax.title.get_window_extent()
    x, y = (box.x0 + box.width / 2) / fig.bbox.width, box.y0 / fig.bbox.height
    heading = fig.text(x, y, "", ha="center", va="bottom", ma="center", fontsize=9)
    shown = [a for a in moving if a.get_visible()]
    for artist in [*shown, ax.title]:
        artist.set_visible(False)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="rgba", dpi=DPI)
    width, height = (round(v * DPI) for v in fig.get_size_inches())
    background = np.frombuffer(buffer.getvalue(), np.uint8).reshape(height, width, 4)
    for artist in ax.get_children():
        if artist not in moving:
            artist.set_visible(False)
    for artist in shown:
        artist.set_visible(True)
    fig.figimage(background, zorder=-1)
    return heading


# ---------------------------------------------------------------------------------------------
# The commands' pushes, simulated again with their trajectories


def push_clip(out, direction, label: str, keep: int | None = None) -> Clip:
    """Trial 0 of a PushOutcome kept with n_frames > 0, or of a JawOutcome; direction: (2,) in
    the world."""
    return make_clip(out.poses[0], out.fingers[0], out.times[0], direction, label, keep)


def push_picture(trial, scene, com, out, jaw=None, keep: int | None = None) -> tuple:
    """`evtjax push`'s (stage, clips): trial 0 of `out`, a PushOutcome with its trajectory, or
    a JawOutcome of the JawPush `jaw` (keep: at most that many of its instants). trial: the
    pipeline.Trial that ran it on `scene` (its engine named), com: (2,) m the true CoM."""
    from evtjax import geometry

    if jaw is None:
        direction = np.asarray(out.direction[0], dtype=float)
        label = "push at ({:.1f}, {:.1f}) mm".format(*np.asarray(out.contact[0]) * 1e3)
    else:
        pose = np.asarray(jaw.pose[0], dtype=float)
        direction = geometry.rotate(np.asarray(jaw.direction[0], dtype=float), pose[2])
        label = "jaw push"
    stage = Stage(scene.spec, com, scene.config.finger_radius, trial.mu_p, trial.engine)
    return stage, [push_clip(out, direction, label, keep)]


def _region_outline(grid, a_com) -> np.ndarray | None:
    """A CoM region's outline (R, 2) m in O (its largest piece; None when empty)."""
    from evtjax import region as region_ops

    shape = region_ops.to_polygon(grid, a_com)
    pieces = [p for p in getattr(shape, "geoms", [shape]) if not p.is_empty]
    if not pieces:
        return None
    return np.asarray(max(pieces, key=lambda p: p.area).exterior.coords)


def estimate_clips(trial, result, n_frames: int = MAX_FRAMES) -> tuple[Stage, list[Clip]]:
    """`evtjax estimate`'s pushes (trial: a pipeline.Trial, result: its SingleEstimate), each
    from the canonical pose with its actual contact and direction, about n_frames frames in
    all: during push i the region and estimate before it, then those after it."""
    from evtjax import pipeline
    from evtjax.estimate.algorithm1 import EstimateConfig
    from evtjax.objects import true_com
    from evtjax.sim.engines import default_engine

    check_engine(trial.engine)
    record = result.record if result.record is not None else result.qp
    rounds = (
        np.flatnonzero(np.asarray(result.record.pushed[0]))
        if result.record is not None
        else np.arange(np.shape(record.contact)[1])
    )
    if len(rounds) == 0:
        raise EvtjaxError("--animate: the estimate made no push to draw")
    contacts = np.asarray(record.actual_contact[0], dtype=float)[rounds]
    directions = np.asarray(record.actual_direction[0], dtype=float)[rounds]
    _, blocks = true_com(result.spec, trial.com, trial.blocks)
    scene, out = pipeline.run_pushes(
        dataclasses.replace(trial, blocks=blocks),
        result.com,
        contacts,
        directions,
        distance=EstimateConfig().distance,
        n_frames=max(4, n_frames // len(rounds) - 1),
    )
    regions = [_region_outline(result.grid, r) for r in result.regions]
    estimates = [np.asarray(p["estimate_mm"]) * 1e-3 for p in result.summary()["pushes"]]
    clips = []
    for i, t in enumerate(rounds):
        clips.append(
            make_clip(
                out.poses[i],
                out.fingers[i],
                out.times[i],
                directions[i],
                f"push {i + 1} of {len(rounds)}",
                regions=(regions[t], regions[t + 1]) if regions else (None, None),
                estimates=(estimates[i - 1] if i else None, estimates[i]),
            )
        )
    engine = trial.engine or default_engine()
    radius = scene.config.finger_radius
    return Stage(result.spec, result.com, radius, trial.mu_p, engine), clips


def translation_clips(
    trial, translation, done, n_frames: int = MAX_FRAMES
) -> tuple[Stage, list[Clip]]:
    """`evtjax translate`'s executed plan (trial: a pipeline.Trial, translation: its
    TranslateSettings, done: its SingleTranslation), each jaw push from where the last left
    the object, fed as zmtep.execute feeds it, about n_frames frames in all."""
    import jax.numpy as jnp

    from evtjax import geometry, pipeline
    from evtjax.objects import true_com
    from evtjax.types import JawPush

    com, blocks = true_com(done.spec, trial.com, trial.blocks)
    trial = dataclasses.replace(trial, blocks=blocks)
    pushes = done.plan.pushes
    pose, clips = np.zeros(3), []
    for i, planned in enumerate(pushes):
        jaw = JawPush(
            contacts=jnp.asarray(planned.contacts[None]),
            direction=jnp.asarray(planned.direction[None]),
            distance=jnp.asarray([planned.distance]),
            asynchrony=jnp.asarray([float(translation.asynchrony)]),
            pose=jnp.asarray(pose[None]),
        )
        scene, out = pipeline.run_jaw_push(trial, com, jaw, translation.planner)
        direction = geometry.rotate(np.asarray(planned.direction, dtype=float), pose[2])
        label = f"jaw push {i + 1} of {len(pushes)}"
        clips.append(push_clip(out, direction, label, keep=max(4, n_frames // len(pushes))))
        pose = np.asarray(out.pose_end[0], dtype=float)
    stage = Stage(
        done.spec,
        com,
        scene.config.finger_radius,
        trial.mu_p,
        done.summary["engine"],
        target=np.asarray(done.plan.target, dtype=float),
        tolerance=translation.planner.tolerance,
    )
    return stage, clips


# ---------------------------------------------------------------------------------------------
# A report's failures (`evtjax report DIR --animate N`)


def failure_animations(study_dir: Path, most: int) -> list[Path]:
    """GIFs of up to `most` of a single_push run's unexplained failures, the first pushes its
    report lists (broken rollouts left out, as there), each rerun as its listed `evtjax push`
    command reruns it, into study_dir/animations/ (report.causes.failure_animation_name; the
    report links them). A GIF already there is kept. Returns the files written."""
    from evtjax import pipeline
    from evtjax.experiments.single_push import unexplained_failures
    from evtjax.report.causes import failure_animation_name
    from evtjax.study.store import read_results

    results = read_results(study_dir)
    valid = ~np.asarray(results.get("broken", np.zeros(len(results["trial"]), bool)), bool)
    r = {k: np.asarray(v)[valid] for k, v in results.items()}
    written = []
    for i in unexplained_failures(r)[:most]:
        path = Path(study_dir) / failure_animation_name(r, i)
        if path.is_file():
            continue
        trial, com, contact, direction, distance = _rerun(r, i)
        scene, out = pipeline.run_pushes(
            trial, com, contact, direction, distance=distance, n_frames=MAX_FRAMES
        )
        path.parent.mkdir(exist_ok=True)
        written.append(write_animation(path, *push_picture(trial, scene, com, out)))
    return written


def _rerun(r: dict, i: int) -> tuple:
    """Trial i of a single_push table as its listed `evtjax push` command reruns it
    (report.causes.push_rerun: the command's values at its precision): (pipeline.Trial, com,
    contact (1, 2), direction (1, 2), distance), SI units."""
    from evtjax.pipeline import Trial
    from evtjax.report.causes import push_rerun

    v = push_rerun(r, i)
    trial = Trial(
        v["object"],
        blocks=v["config"],
        mu_p=v["mu_p"],
        mu_g=v["mu_g"],
        speed=v["speed_mm_s"] * 1e-3,
        engine=v["engine"],
        pressure=v["pressure"],
        limit_surface=v["limit_surface"] or "exact",
    )
    a = math.radians(v["direction_deg"])
    com = np.asarray(v["com_mm"]) * 1e-3
    contact = np.asarray([v["contact_mm"]]) * 1e-3
    direction = np.array([[math.cos(a), math.sin(a)]])
    return trial, com, contact, direction, v["distance_mm"] * 1e-3
