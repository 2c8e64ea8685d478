"""One declaration per quantity (evtjax.quantities): every command-line flag and study field named
there takes its range, unit and default from it, and the library's config dataclasses default to
the same values. The checks read the real argument parser and the real experiments' fields, so a
hand-written flag or field that drifts from its quantity fails here."""

from __future__ import annotations

import argparse
import dataclasses
import math

import pytest

from evtjax import quantities
from evtjax.cli import build_parser
from evtjax.commands.flags import number, quantity_flag
from evtjax.experiments.registry import EXPERIMENTS

# Flags that share a quantity's name but set another quantity, with the reason.
OTHER_QUANTITY = {
    ("replay", "--mu-p"): "the friction the vote assumes on the MIT data (steel on steel), "
    "not the true friction of a simulated push",
    ("train pushnet", "--pushes"): "pushes per training object, not Algorithm 1's T",
    ("objects add", "--px-per-mm"): "the scale of a mask image, not the perception camera's",
}
# Flags of a quantity with a default of their command's own, with the reason.
OWN_DEFAULT = {
    ("bench physics", "--distance-mm"): "a benchmark push is short, so that it times the engine",
}


def _commands(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """(command path, parser) of every leaf command."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
    for sub in subs:
        for name, child in sub.choices.items():
            yield from _commands(child, (*path, name))


def _flag_disagreements(parser: argparse.ArgumentParser) -> list[str]:
    """Where a command's flag differs from its quantity: converter range, unit or default."""
    out = []
    by_flag = {q.flag: q for q in quantities.QUANTITIES}
    for path, command in _commands(parser):
        for action in command._actions:
            for option in action.option_strings:
                q = by_flag.get(option)
                if q is None or (" ".join(path), option) in OTHER_QUANTITY:
                    continue
                bounds = getattr(action.type, "bounds", None)
                lo, hi = (int(q.lo), int(q.hi)) if q.integer else (q.lo, q.hi)
                want = (lo, hi, False if q.integer else q.lo_open, "" if q.integer else q.unit)
                if bounds != want:
                    out.append(f"{' '.join(path)} {option}: range {bounds}, quantity {want}")
                if action.default != q.default and (" ".join(path), option) not in OWN_DEFAULT:
                    out.append(
                        f"{' '.join(path)} {option}: default {action.default}, quantity {q.default}"
                    )
    return out


def test_every_flag_of_a_quantity_agrees_with_it():
    assert _flag_disagreements(build_parser()) == []


def test_a_hand_written_flag_that_drifts_is_caught():
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    push = sub.add_parser("push")
    push.add_argument("--speed-mm-s", type=number("a speed", 1.0, 500.0, unit="mm/s"), default=50.0)
    quantity_flag(push, quantities.D_E, "assumed contact error bound", default=3.0)
    found = _flag_disagreements(parser)
    assert len(found) == 2
    assert "--speed-mm-s: range (1.0, 500.0" in found[0] and "--d-e-mm: default 3.0" in found[1]


def test_every_field_of_a_quantity_agrees_with_it():
    seen = set()
    for name, experiment in EXPERIMENTS.items():
        for q in quantities.QUANTITIES:
            for key in q.fields:
                field = experiment.fields.get(key)
                if field is None:
                    continue
                seen.add(key)
                where = f"{name}: {key}"
                assert (field.lo, field.hi, field.lo_open) == (q.lo, q.hi, q.lo_open), where
                if not q.own_defaults:
                    assert field.default == q.default, where
    named = {key for q in quantities.QUANTITIES for key in q.fields}
    assert named - seen == set(), "quantities name study fields no experiment has"


def test_every_quantity_has_its_flag_on_some_command():
    flags = {
        option
        for _, command in _commands(build_parser())
        for action in command._actions
        for option in action.option_strings
    }
    assert {q.flag for q in quantities.QUANTITIES} - flags == set()


def test_the_config_dataclasses_default_to_the_quantities():
    from evtjax.estimate.algorithm1 import EstimateConfig
    from evtjax.sim import config as sim_config
    from evtjax.zmtep.planner import TranslateConfig

    q = quantities
    estimate, translate = EstimateConfig(), TranslateConfig()
    pairs = [
        (estimate.d_e, q.D_E),
        (estimate.theta_e, q.THETA_E),
        (estimate.pushes, q.PUSHES),
        (estimate.distance, q.DISTANCE),
        (translate.max_stroke, q.MAX_STROKE),
        (translate.tolerance, q.TOLERANCE),
        (translate.max_detour, q.MAX_DETOUR),
        (sim_config.MU_P, q.MU_P),
        (sim_config.MU_G, q.MU_G),
    ]
    for value, quantity in pairs:
        assert value == pytest.approx(quantity.si(quantity.default), rel=1e-12), quantity.flag
    assert translate.assumed_mu_p is None and q.ASSUMED_MU_P.default is None
    assert translate.cosine_threshold is None and q.COSINE_THRESHOLD.default is None


def test_a_quantity_field_refuses_what_the_flag_refuses(tmp_path):
    """The open end of a range holds in a study file as on the command line."""
    from evtjax.errors import EvtjaxError
    from evtjax.study.loading import load_studies

    study = tmp_path / "s.toml"
    study.write_text(
        'name = "s"\nexperiment = "translation"\nobjects = ["rectangle"]\ntrials = 2\n'
        "[planner]\nassumed_mu_p = 0.0\n"
    )
    with pytest.raises(EvtjaxError, match=r"planner.assumed_mu_p.*\(0, 5\]"):
        load_studies(study)
    assert not quantities.ASSUMED_MU_P.contains(0.0) and quantities.ASSUMED_MU_P.contains(1e-9)
    assert quantities.MU_P.contains(0.0) and not quantities.MU_P.contains(math.nan)


def test_a_quantity_declares_only_known_units():
    with pytest.raises(ValueError, match="unit"):
        dataclasses.replace(quantities.SPEED, unit="m/s")
