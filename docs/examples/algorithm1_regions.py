"""Algorithm 1 on one object: the CoM region after every push, drawn on the object, and its area
against the number of pushes.

    python docs/examples/algorithm1_regions.py --object l-shape --out regions.png
"""

import argparse

import matplotlib.pyplot as plt

import evtjax

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--object", default="l-shape", help="a library object (evtjax objects)")
parser.add_argument("--pushes", type=int, default=8, help="most pushes")
parser.add_argument("--engine", default="mvt", help="mvt, mujoco, mjx or quasistatic")
parser.add_argument("--out", default="regions.png", help="the figure (.png, .svg or .pdf)")
args = parser.parse_args()

est = evtjax.estimate_com(
    args.object,
    "evt",
    blocks="B",
    engine=args.engine,
    pushes=args.pushes,
    progress_fn=lambda done, total, label: print(f"  {label} of {total}"),
)
fig, (left, right) = plt.subplots(1, 2, figsize=(11, 5))
est.plot(left)  # the regions after each push, darker later
right.plot(range(len(est.areas)), est.areas * 1e6, "o-")
right.set_xlabel("pushes")
right.set_ylabel("CoM region area (mm$^2$)")
right.set_yscale("log")
fig.tight_layout()
fig.savefig(args.out)
print(f"error {est.error * 1e3:.2f} mm after {est.n_pushes} pushes, contained: {est.contained}")
print(f"wrote {args.out}")
