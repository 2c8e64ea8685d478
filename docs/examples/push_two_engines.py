"""One push on two engines side by side: native MuJoCo and the quasi-static engine push the
rectangle at the same contact in the same direction; the figure shows each one's end pose.

    python docs/examples/push_two_engines.py --out push.png
"""

import argparse

import matplotlib.pyplot as plt

import evtjax

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="push.png", help="the figure (.png, .svg or .pdf)")
args = parser.parse_args()

contact, direction = (0.06, 0.015), (-1.0, 0.0)  # m and a unit vector, in the object frame O
fig, axes = plt.subplots(1, 2, figsize=(10, 4.5))
for ax, engine in zip(axes, ("mujoco", "quasistatic"), strict=True):
    out = evtjax.push("rectangle", contact, direction, engine=engine, distance=0.03)
    out.plot(ax)
    print(f"{engine:12s} dtheta {out.dtheta:+.4f} rad, displacement {out.displacement} m")
fig.tight_layout()
fig.savefig(args.out)
print(f"wrote {args.out}")
