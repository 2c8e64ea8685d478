"""The experiments a study can name. The registry imports its plug-ins; they never import it."""

from __future__ import annotations

from evtjax.experiments import com_estimation, friction_condition, single_push, translation
from evtjax.experiments.base import Experiment

EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
    for e in (
        single_push.EXPERIMENT,
        com_estimation.EXPERIMENT,
        translation.EXPERIMENT,
        friction_condition.EXPERIMENT,
    )
}
