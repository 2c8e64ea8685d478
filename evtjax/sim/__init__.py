"""The simulation stage: scene (MJCF from an object), engines (native MuJoCo and MJX rollouts),
outcome (reductions of the trajectories) and push (the recipe that strings them together)."""
