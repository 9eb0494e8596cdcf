"""Scenario files: the shipped ones parse; malformed ones are rejected with one clear line."""

from pathlib import Path

import pytest

from drod.ramp.scenario import load_scenario, parse_scenario

SCENARIOS = sorted((Path(__file__).parent.parent / "scenarios").glob("*.toml"))

GOOD = {"name": "t", "rod": {"n": 2, "segments": 50}, "load": {"path": [0.0, 10.0], "step": 1.0}}


def _with(section, key, value):
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in GOOD.items()}
    if section is None:
        d[key] = value
    else:
        d.setdefault(section, {})[key] = value
    return d


def test_shipped_scenarios_parse():
    assert SCENARIOS, "no scenarios shipped"
    for p in SCENARIOS:
        sc = load_scenario(p)
        assert sc.name and sc.rod.n > 0 and sc.rod.segments >= 4
        # each shipped scenario says what it shows in a header comment
        assert p.read_text().lstrip().startswith("#"), f"{p.name} has no header comment"


def test_defaults():
    sc = parse_scenario(GOOD)
    assert sc.relax.method == "preconditioned"
    assert sc.detect.fold_tol == 1e-6
    assert sc.output.rerun is True and sc.output.figures is True


@pytest.mark.parametrize(
    "section,key,value,fragment",
    [
        ("rod", "n", 0, "rod.n' must be > 0"),
        ("rod", "n", -2, "rod.n' must be > 0"),
        ("rod", "n", "two", "rod.n' must be a number"),
        ("rod", "segments", -10, "rod.segments' must be an integer >= 4"),
        ("rod", "segments", 50.5, "rod.segments' must be an integer"),
        ("rod", "windings", 2, "unknown key 'windings' in [rod]"),
        ("load", "path", [0.0], "at least two alpha waypoints"),
        ("load", "path", [5.0, 10.0], "must start at 0"),
        ("load", "path", [0.0, -5.0], "negative alpha"),
        ("load", "path", [0.0, 10.0, 10.0], "repeats a waypoint"),
        ("load", "path", "0..10", "list of numbers"),
        ("load", "step", 0.0, "load.step' must be > 0"),
        ("detect", "fold_tol", 0.5, "must be < 0.1"),
        ("output", "rerun", "yes", "must be true or false"),
        (None, "colour", "red", "unknown key 'colour' in top level"),
        (None, "rod", 3, "must be a table"),
    ],
)
def test_bad_values_rejected(section, key, value, fragment):
    with pytest.raises(ValueError) as exc:
        parse_scenario(_with(section, key, value), source="bad.toml")
    msg = str(exc.value)
    assert fragment in msg
    assert msg.startswith("bad.toml")
    assert "\n" not in msg


def test_missing_required():
    d = {k: v for k, v in GOOD.items() if k != "load"}
    with pytest.raises(ValueError, match="'load' is missing"):
        parse_scenario(d)


def test_malformed_toml_file(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("name = \n[rod\n")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_scenario(p)
    with pytest.raises(ValueError, match="not found"):
        load_scenario(tmp_path / "nope.toml")
