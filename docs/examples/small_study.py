"""A small study run from a dict, its results read into a table and plotted: how often the band
rule keeps the true CoM on single pushes, against delta - alpha.

    python docs/examples/small_study.py --trials 64 --out study.png
"""

import argparse

import matplotlib.pyplot as plt
import numpy as np

import evtjax

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--trials", type=int, default=64, help="trials per object")
parser.add_argument("--dir", default="runs/example", help="the run directory (resumable)")
parser.add_argument("--out", default="study.png", help="the figure (.png, .svg or .pdf)")
args = parser.parse_args()

study = {
    "name": "example",
    "experiment": "single_push",
    "objects": ["rectangle", "ellipse"],
    "trials": args.trials,
    "chunk_size": args.trials,
    "physics": {"engine": "mvt"},  # the MVT's votes; "mujoco" or "quasistatic" simulate
    "true": {"mu_p": {"uniform": [0.02, 0.6]}},
    "assumed": {"delta_deg": {"uniform": [0.0, 10.0]}},
}
run = evtjax.run_study(study, args.dir)
table = run.results()  # a pyarrow Table; table.to_pandas() where pandas is installed
columns = {name: table.column(name).to_numpy() for name in ("delta_minus_alpha_deg", "kept_band")}
print(f"{table.num_rows} trials, columns: {', '.join(table.column_names[:8])}, ...")

edges = np.linspace(-40, 10, 11)
which = np.digitize(columns["delta_minus_alpha_deg"], edges)
centres = [(edges[i - 1] + edges[i]) / 2 for i in range(1, len(edges)) if np.any(which == i)]
kept = [columns["kept_band"][which == i].mean() for i in range(1, len(edges)) if np.any(which == i)]
fig, ax = plt.subplots(figsize=(6, 4))
ax.plot(centres, kept, "o-")
ax.set_xlabel("delta - alpha (deg)")
ax.set_ylabel("band rule kept the true CoM")
ax.set_ylim(0, 1.05)
fig.tight_layout()
fig.savefig(args.out)
print(f"wrote {args.out}")
