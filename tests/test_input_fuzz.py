"""Issue 35: seeded property tests of the three readers of user files (the study loader, the
calibration reader, the --region-from reader). From a valid file, N_CASES mutants each (values
swapped for strings, NaN, infinities, huge and negative numbers, booleans, nulls, empty and
deeply nested containers; keys dropped or added; lines cut, doubled, swapped; bytes flipped
or truncated), drawn by numpy's Generator with a fixed seed. Every mutant must give a valid
object (which is then used: a calibration bound looked up, a region's area taken) or one
EvtjaxError with a one-line message, never another exception.
"""

from __future__ import annotations

import copy
import json
import math
import re
import tomllib

import numpy as np
import pytest

from evtjax import calibrated, calibration
from evtjax.errors import EvtjaxError
from evtjax.objects import get_object
from evtjax.study.loading import load_studies
from evtjax.zmtep.planner import region_from_json

N_CASES = 300
SEED = 35

STUDY = """\
name = "fuzz"
experiment = "single_push"
objects = ["rectangle", "hexagon"]
trials = 8
chunk_size = 4
seed = 3

[physics]
engine = "mvt"
speed_mm_s = {uniform = [20.0, 80.0]}

[true]
mu_p = {grid = [0.2, 0.5]}
com_margin_mm = 3.0

[contacts]
corner_margin_mm = 5.0

[assumed]
d_e_mm = 2.0
"""

SUITE = """\
name = "suite"
objects = ["rectangle"]
trials = 2

[[parts]]
name = "one"
experiment = "translation"
[parts.target]
distance_mm = 50.0

[[parts]]
name = "two"
experiment = "com_estimation"
"""

# Values a mutant may put anywhere: TOML text for the studies, Python values for the JSON.
TOML_VALUES = [
    "nan", "inf", "-inf", "-1", "0", "1e-300", "1e400", "9" * 400, "-" + "9" * 30, '"x"', '""',
    "true", "false", "[]", "{}", '[1, "a"]', "{uniform = [1]}", "{grid = []}",
    "{uniform = [5.0, 1.0]}", "{uniform = [1.0, nan]}", "{normal = [1, 2]}", '"../../x"',
    "2024-01-01", "[[1], [2]]", "[" * 60 + "]" * 60, "{a = {b = {c = 1}}}", '"rectangle"',
    '["rectangle", "rectangle"]', '["nope"]', "1.5", "100000000", '"mvt"', '"uniform"',
]  # fmt: skip
JSON_VALUES = [
    math.nan, math.inf, -math.inf, -1, 0, 1e-300, 10**400, -(10**30), 1e308, "x", "", "0.5",
    True, False, None, [], {}, [1, "a"], [[1], [2]], {"a": 1}, 0.5, 2, [0.0, 0.0], ["-5", "-5"],
]  # fmt: skip


def _one_error(call):
    """call() succeeds (its value returned) or raises EvtjaxError with a one-line message
    (None returned); any other exception fails the test."""
    try:
        return call()
    except EvtjaxError as err:
        assert str(err) and "\n" not in str(err), repr(err)
        return None


# ---------------------------------------------------------------------------------------------
# Mutants


def _mutate_text(rng: np.random.Generator, text: str) -> bytes:
    lines = text.splitlines()
    for _ in range(int(rng.integers(1, 4))):
        kind = int(rng.integers(0, 7))
        i = int(rng.integers(0, len(lines))) if lines else 0
        if kind <= 2 and lines and "=" in lines[i]:  # a value swapped
            key = lines[i].split("=")[0]
            lines[i] = f"{key}= {TOML_VALUES[int(rng.integers(0, len(TOML_VALUES)))]}"
        elif kind == 3 and lines:
            del lines[i]
        elif kind == 4 and lines:
            lines.insert(i, lines[int(rng.integers(0, len(lines)))])
        elif kind == 5:
            value = TOML_VALUES[int(rng.integers(0, len(TOML_VALUES)))]
            lines.insert(i, f"extra_{int(rng.integers(0, 3))} = {value}")
        else:
            lines.insert(i, "[" + ["true", "physics", "contacts", "x", "parts"][i % 5] + "]")
    data = ("\n".join(lines) + "\n").encode()
    if rng.random() < 0.1:  # bytes flipped or cut
        data = bytearray(data)
        data[int(rng.integers(0, len(data)))] = int(rng.integers(0, 256))
        data = bytes(data[: int(rng.integers(1, len(data) + 1))])
    return data


def _leaves(value, most: int = 8):
    """Every path into a JSON value (containers included), at most `most` deep."""
    out, stack = [], [((), value)]
    while stack:
        path, v = stack.pop()
        out.append(path)
        if len(path) < most and isinstance(v, dict):
            stack.extend(((*path, k), x) for k, x in v.items())
        elif len(path) < most and isinstance(v, list):
            stack.extend(((*path, i), x) for i, x in enumerate(v))
    return out


def _mutate_json(rng: np.random.Generator, value):
    value = copy.deepcopy(value)
    for _ in range(int(rng.integers(1, 4))):
        places = sorted((p for p in _leaves(value) if p), key=str)
        if not places:
            return JSON_VALUES[int(rng.integers(0, len(JSON_VALUES)))]
        where = places[int(rng.integers(0, len(places)))]
        parent = value
        for k in where[:-1]:
            parent = parent[k]
        kind = int(rng.integers(0, 6))
        if kind <= 2:
            parent[where[-1]] = copy.deepcopy(JSON_VALUES[int(rng.integers(0, len(JSON_VALUES)))])
        elif kind == 3:
            del parent[where[-1]]
        elif kind == 4:  # nested 30 to 3000 deep, spliced in by _dump
            parent[where[-1]] = f"__deep_{int(rng.integers(30, 3000))}__"
        elif isinstance(parent, dict):
            parent[f"extra{int(rng.integers(0, 3))}"] = 1
        else:
            parent.append(copy.deepcopy(parent[where[-1]]))
    return value


def _dump(rng: np.random.Generator, value) -> bytes:
    text = json.dumps(value)  # NaN and Infinity as Python writes them
    text = re.sub(r'"__deep_(\d+)__"', lambda m: "[" * int(m[1]) + "1" + "]" * int(m[1]), text)
    if rng.random() < 0.1:
        text = text[: int(rng.integers(0, len(text) + 1))]
    return text.encode()


# ---------------------------------------------------------------------------------------------
# The readers


def test_study_loader_gives_a_study_or_one_error(tmp_path):
    rng = np.random.default_rng(SEED)
    outcomes = {"valid": 0, "refused": 0}
    for i in range(N_CASES):
        source = STUDY if i % 3 else SUITE
        tomllib.loads(source)  # the starting point is valid
        path = tmp_path / f"s{i}.toml"
        path.write_bytes(_mutate_text(rng, source))
        studies = _one_error(lambda p=path: load_studies(p))
        outcomes["valid" if studies is not None else "refused"] += 1
        if studies is not None:
            assert all(s.trials >= 1 and 1 <= s.chunk_size <= s.trials for s in studies)
    print(outcomes)
    assert outcomes["valid"] > 0 and outcomes["refused"] > N_CASES // 2


@pytest.fixture(scope="module")
def calibration_file() -> dict:
    """A valid calibration of the band rule (synthetic rows through calibration.bin_rule)."""
    n = 40
    rows = {
        "category": np.array(["convex_polygonal"] * n),
        "edge": np.array(["straight"] * n),
        "d_e_mm": np.full(n, 2.0),
        "theta_e_deg": np.full(n, 3.0),
        "applied_scale": np.ones(n),
        "normal_error_scale": np.ones(n),
        "delta_minus_alpha_deg": np.linspace(-20, 20, n),
        "failed": np.arange(n) % 7 == 0,
    }
    return {
        "format": calibrated.FORMAT,
        "format_version": calibrated.FORMAT_VERSION,
        "bin_edges": calibrated.bin_edges(),
        "rules": {"band": calibration.bin_rule("band", rows)},
    }


def test_calibration_reader_gives_a_calibration_or_one_error(tmp_path, calibration_file):
    rng = np.random.default_rng(SEED + 1)
    key = {k: calibration_file["rules"]["band"][0][k] for k in calibrated.RULES["band"][0]}
    path = tmp_path / "calib.json"
    path.write_text(json.dumps(calibration_file))
    assert 0 <= calibrated.rule_bound(calibrated.load_calibration(path), "band", key, 0.0) <= 1
    outcomes = {"valid": 0, "refused": 0}
    for i in range(N_CASES):
        path = tmp_path / f"c{i}.json"
        path.write_bytes(_dump(rng, _mutate_json(rng, calibration_file)))
        calib = _one_error(lambda p=path: calibrated.load_calibration(p))
        outcomes["valid" if calib is not None else "refused"] += 1
        if calib is not None:  # and it can be used
            bound = _one_error(lambda c=calib: calibrated.rule_bound(c, "band", key, 1.0))
            assert bound is None or 0.0 <= bound <= 1.0
    print(outcomes)
    assert outcomes["valid"] > 0 and outcomes["refused"] > N_CASES // 2


def test_region_reader_gives_a_region_or_one_error(tmp_path):
    rng = np.random.default_rng(SEED + 2)
    spec = get_object("rectangle")
    square = [[-5.0, -5.0], [5.0, -5.0], [5.0, 5.0], [-5.0, 5.0]]
    base = {"object": "rectangle", "region_mm": square}
    outcomes = {"valid": 0, "refused": 0}
    for i in range(N_CASES):
        path = tmp_path / f"r{i}.json"
        path.write_bytes(_dump(rng, _mutate_json(rng, base)))
        region = _one_error(lambda p=path: region_from_json(p, spec))
        outcomes["valid" if region is not None else "refused"] += 1
        if region is not None:
            assert np.all(np.isfinite(region.vertices)) and region.vertices.dtype == float
            assert region.vertices.shape[0] >= 3
    print(outcomes)
    assert outcomes["valid"] > 0 and outcomes["refused"] > N_CASES // 2
