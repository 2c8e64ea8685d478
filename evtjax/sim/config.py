"""How a push is run, besides the per-trial quantities: PushConfig and the outcome thresholds."""

from __future__ import annotations

import dataclasses
import math

from evtjax import quantities
from evtjax.errors import EvtjaxError

# The true frictions of a push where its caller names none: sim.push.make_params and the --mu-p
# and --mu-g flags of `evtjax estimate`, `translate` and `push`. (`evtjax replay` assumes a mu_p
# of its own for the MIT data; the studies' experiments declare theirs with their fields.)
MU_P = quantities.MU_P.default  # pusher-object
MU_G = quantities.MU_G.default  # object-ground


@dataclasses.dataclass(frozen=True)
class OutcomeThresholds:
    """The outcome definitions' numbers (docs/physics.md, "Outcome of a push"), in one place. SI units.

    sense_travel: finger travel after first contact over which the initial sense is read.
    sense_min: smallest rotation that counts as a sense (below it initial_sense is 0).
    lost_travel: finger travel without contact (after first touch, while moving) that counts as
        contact lost. broken_penetration: penetration beyond which a rollout is broken.
    touch_tol: a finger whose surface is within this of the outline touches it (first touch,
        slide, initial sense); above the outline simplification and soft-contact gaps.
    lost_tol: the gap that counts as no contact for contact_lost. At 150 mm/s a light slider
        chatters ahead of the finger by up to about 1 mm between impacts (measured), which is
        not a lost contact.
    rest_speed / rest_spin: at rest when the object's speed (m/s) and spin (rad/s) over the last
        step are below these.
    ground_load / finger_load: a step's ground contact is loaded when the total normal force on
        the slider from the ground is at least ground_load x its weight; its finger contact when
        the finger's is at least finger_load x the push's mean (issue 14: quasi-static pushing
        keeps both loaded at every step).
    """

    sense_travel: float = 2e-3
    sense_min: float = math.radians(0.05)
    lost_travel: float = 5e-3
    broken_penetration: float = 2e-3
    touch_tol: float = 2e-4
    lost_tol: float = 1.5e-3
    rest_speed: float = 1e-3
    rest_spin: float = math.radians(1.0)
    ground_load: float = 0.01
    finger_load: float = 0.01


LIMIT_SURFACES = ("exact", "ellipsoid")
# Ground pressure models of a scene (sim.scene.support_pads). "uniform" (a dense support grid) is
# the quasi-static engine's; MuJoCo scenes for it stand on the prisms, and the MuJoCo engines
# refuse it. Declared here, not in sim.scene, so the command line knows the choices without
# importing MuJoCo.
PRESSURE_MODELS = ("pads", "corners", "uniform")


@dataclasses.dataclass(frozen=True)
class Engine:
    """A source of push outcomes. simulates: a physics engine with a single-finger and a jaw push
    (sim.push dispatches on the name); otherwise the MVT's own vote, a push source of the
    estimator only. pressures: the ground pressure models it stands the slider on. mujoco: it
    steps a MuJoCo model (native or MJX), whose contacts report their loads."""

    name: str
    description: str
    simulates: bool = True
    pressures: tuple[str, ...] = ("pads", "corners")
    mujoco: bool = False


# Every engine, the one registry the command line's --engine, the studies' physics.engine and the
# library's `engine=` take their choices from (tests/test_layout.py holds them to it). The first
# is the studies' default; None elsewhere means sim.engines.default_engine(), resolved once at
# the top (a command, the API, an experiment's chunk).
ENGINES = {
    "mujoco": Engine("mujoco", "native MuJoCo", mujoco=True),
    "mvt": Engine("mvt", "the MVT itself (no simulation)", simulates=False),
    "mjx": Engine("mjx", "MJX", mujoco=True),
    "quasistatic": Engine("quasistatic", "the quasi-static engine", pressures=PRESSURE_MODELS),
}
SIMULATORS = tuple(name for name, e in ENGINES.items() if e.simulates)
MUJOCO_ENGINES = tuple(name for name, e in ENGINES.items() if e.mujoco)
PUSH_SOURCES = tuple(ENGINES)  # what Algorithm 1's pushes may come from


def simulator(name: str, where: str = "engine") -> Engine:
    """The simulator called `name`, or EvtjaxError naming `where` and the choices."""
    if name not in SIMULATORS:
        raise EvtjaxError(f"{where}: expected one of {', '.join(SIMULATORS)}, got {name!r}")
    return ENGINES[name]


@dataclasses.dataclass(frozen=True)
class QuasistaticConfig:
    """How the quasi-static engine solves a push (sim.quasistatic).

    limit_surface: "exact" (from the support points) or "ellipsoid" (Lynch et al. 1992).
    step: m of finger travel per step; halving it changes dtheta by under 0.05 deg
        (tests/test_quasistatic.py measures it).
    smoothing: the exact surface's |v| is sqrt(|v|^2 + smoothing^2) (per unit finger speed), so
        a centre of rotation on a support point has a gradient; it moves that centre by about
        smoothing x the slider's size.
    newton_iterations: per step and mode, warm-started from the previous step's solution
        (the jaw's too).
    cold_iterations: where there is none (a finger's first touch, `contact_twist`), and for a
        finger on two walls. With 2 and 3, 5120 random pushes over the ten objects end as
        close to a converged run (a quarter of the step, 6 iterations) as with 3 and 3 (|dtheta
        difference| median 0.001 deg, 99th percentile 0.054 against 0.055), at a fifth more
        pushes per second.
    uniform_n: the `uniform` support grid is uniform_n x uniform_n over the bounding box.
    """

    limit_surface: str = "exact"
    step: float = 5e-4
    smoothing: float = 1e-3
    newton_iterations: int = 2
    cold_iterations: int = 3
    uniform_n: int = 16

    def __post_init__(self):
        if self.limit_surface not in LIMIT_SURFACES:
            raise EvtjaxError(
                f"quasistatic: limit_surface: expected one of {LIMIT_SURFACES}, "
                f"got {self.limit_surface!r}"
            )
        if not self.step > 0:
            raise EvtjaxError(f"quasistatic: step: expected > 0 m, got {self.step}")


@dataclasses.dataclass(frozen=True)
class PushConfig:
    """How a push is run, besides the per-trial quantities.

    gap: m, finger travel from its start to the contact (it starts this far outside).
    decel_distance: m, the finger brakes uniformly over the last part of its travel.
    settle_time: s, simulated after the finger stops, so the outcome is read at rest.
    step_bucket: step counts are rounded up to a multiple of this (fewer MJX compiles when
        speeds or distances change between batches).
    jaw_touch_speed: m/s, the parallel jaw's fingers touch at this speed (or the push's, if
        lower); jaw_ramp_distance: m, over which the jaw then speeds up to the push's speed,
        and over which it brakes at the end (push_jaw only; single-finger pushes start at
        speed and brake over decel_distance).
    max_chunk: largest batch one MJX call runs (a batch of 2048 hung in the probe); larger
        batches run in chunks of this size, the last padded. native_chunk: the same for
        mujoco.rollout (bounds the memory of the state trajectories).
    """

    gap: float = 2e-3
    decel_distance: float = 2e-3
    settle_time: float = 0.1
    step_bucket: int = 50
    jaw_touch_speed: float = 0.02
    jaw_ramp_distance: float = 10e-3
    max_chunk: int = 1024
    native_chunk: int = 512
    thresholds: OutcomeThresholds = dataclasses.field(default_factory=OutcomeThresholds)
    quasistatic: QuasistaticConfig = dataclasses.field(default_factory=QuasistaticConfig)
