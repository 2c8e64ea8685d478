"""The numbers a user sets, each declared once: its name in messages, unit, range and default.

A quantity that both the command line and the studies take (the push speed, the execution error
bounds, the jaw's stroke, ...) is one `Quantity` here; `commands.flags.quantity_flag` turns it
into a flag (converter, default, the range in the help) and `Quantity.field` into a study field,
so the two cannot drift apart (tests/test_quantities.py holds every flag and field named here to
its quantity, and the config dataclasses' defaults to its default). No JAX here: the command
line reads it before anything heavy is imported.
"""

from __future__ import annotations

import dataclasses
import math

from evtjax.schema import Field

# Factor from a quantity's unit to SI (the config dataclasses and the library take SI).
_TO_SI = {"": 1.0, "mm": 1e-3, "mm/s": 1e-3, "deg": math.pi / 180, "px/mm": 1e3}


@dataclasses.dataclass(frozen=True)
class Quantity:
    """One settable number. what: its name in messages ("a push distance"); unit: "", "mm",
    "mm/s", "deg" or "px/mm" (the flag's and the field's name end in it); lo, hi: its range,
    (lo, hi] where lo_open, else [lo, hi]; default: the command line's (None: the flag is
    optional) and, unless own_defaults says why not, the studies'. flag and fields: the flag and
    the study fields that set it. integer: a whole number."""

    what: str
    unit: str
    lo: float
    hi: float
    default: float | None
    flag: str
    fields: tuple[str, ...] = ()
    lo_open: bool = False
    integer: bool = False
    own_defaults: str = ""  # why the experiments declare their own defaults, where they do

    def __post_init__(self):
        if self.unit not in _TO_SI:
            raise ValueError(f"{self.flag}: unit {self.unit!r}, expected one of {list(_TO_SI)}")

    @property
    def range_text(self) -> str:
        """'[0, 50] mm', '(0, 5]', '1-64'."""
        if self.integer:
            return f"{self.lo:g}-{self.hi:g}"
        interval = f"{'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}]"
        return f"{interval} {self.unit}".rstrip()

    def contains(self, value: float) -> bool:
        above = self.lo < value if self.lo_open else self.lo <= value
        return math.isfinite(value) and above and value <= self.hi

    def si(self, value: float) -> float:
        """The value in SI units (m, m/s, rad, px/m)."""
        return value * _TO_SI[self.unit]

    def field(self, help: str, *, kind: str | None = None, default=dataclasses.MISSING) -> Field:
        """The study field of this quantity: kind "number" ("int" for whole numbers) or "dist"
        (drawn per trial); default: the quantity's unless given (see own_defaults)."""
        kind = kind or ("int" if self.integer else "number")
        default = self.default if default is dataclasses.MISSING else default
        return Field(kind, default, help, lo=self.lo, hi=self.hi, lo_open=self.lo_open)


# The true physics of a push.
MU_P = Quantity(
    "a friction coefficient",
    "",
    0.0,
    5.0,
    0.4,
    "--mu-p",
    ("true.mu_p",),
    own_defaults="each experiment draws the friction its claim is about (the paper's low and "
    "high friction, the EVT 1 range below 0.35)",
)
MU_G = Quantity("a friction coefficient", "", 0.0, 5.0, 0.4, "--mu-g", ("true.mu_g",))
SPEED = Quantity("a speed", "mm/s", 1.0, 1000.0, 50.0, "--speed-mm-s", ("physics.speed_mm_s",))
DISTANCE = Quantity(
    "a push distance",
    "mm",
    0.0,
    1000.0,
    50.0,
    "--distance-mm",
    ("physics.distance_mm",),
    lo_open=True,
    own_defaults="the calibration and translation experiments push farther",
)
ASYNCHRONY = Quantity(
    "a finger asynchrony", "mm", -20.0, 20.0, 0.0, "--asynchrony-mm", ("planner.asynchrony_mm",)
)

# The estimator's assumptions and Algorithm 1.
D_E = Quantity("a contact error bound", "mm", 0.0, 50.0, 2.0, "--d-e-mm", ("assumed.d_e_mm",))
THETA_E = Quantity(
    "a direction error bound", "deg", 0.0, 45.0, 3.0, "--theta-e-deg", ("assumed.theta_e_deg",)
)
DELTA = Quantity(
    "a normal error bound",
    "deg",
    0.0,
    45.0,
    1.0,
    "--delta-deg",
    ("assumed.delta_deg", "normals.delta_deg"),
    own_defaults="a single push's claim is tested at 3 deg; exact normals get a 0.5 deg margin, "
    "synthetic ones are drawn within 3 deg; the real recordings are vote-checked at 1 deg",
)
PUSHES = Quantity("pushes", "", 1, 64, 8, "--pushes", ("algorithm.pushes",), integer=True)
PX_PER_MM = Quantity(
    "a camera scale", "px/mm", 0.25, 20.0, 2.0, "--px-per-mm", ("normals.px_per_mm",)
)

# The modified ZMTEP planner and the jaw.
MAX_STROKE = Quantity(
    "a jaw opening", "mm", 10.0, 500.0, 85.0, "--max-stroke-mm", ("planner.max_stroke_mm",)
)
TOLERANCE = Quantity(
    "a target tolerance", "mm", 0.0, 50.0, 1.0, "--tolerance-mm", ("planner.tolerance_mm",)
)
COSINE_THRESHOLD = Quantity(
    "a cosine threshold (1 - cos)",
    "",
    0.0,
    1.0,
    None,
    "--cosine-threshold",
    ("planner.cosine_threshold",),
)
ASSUMED_MU_P = Quantity(
    "a friction coefficient",
    "",
    0.0,
    5.0,
    None,
    "--assumed-mu-p",
    ("planner.assumed_mu_p",),
    lo_open=True,
)
MAX_DETOUR = Quantity(
    "a detour limit (times the target distance)",
    "",
    1.0,
    100.0,
    3.0,
    "--max-detour",
    ("planner.max_detour",),
)

QUANTITIES = (
    MU_P,
    MU_G,
    SPEED,
    DISTANCE,
    ASYNCHRONY,
    D_E,
    THETA_E,
    DELTA,
    PUSHES,
    PX_PER_MM,
    MAX_STROKE,
    TOLERANCE,
    COSINE_THRESHOLD,
    ASSUMED_MU_P,
    MAX_DETOUR,
)
