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
        # issue 12: what would hang, grow without bound or write outside out/ is refused up front
        ("rod", "segments", 10**7, "more than 1000000 edges"),
        ("load", "step", 1e-12, "implies at least"),
        ("detect", "fold_tol", 1e-16, "below round-off"),
        ("relax", "method", "magic", "'relax.method' must be one of"),
        (None, "name", "../../x", "must be a plain file name"),
        (None, "name", "/tmp/x", "must be a plain file name"),
        (None, "name", "..", "must be a plain file name"),
        ("rod", "n", 1e300, "beyond any resolution"),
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


def test_max_equilibria_can_be_raised_explicitly():
    d = dict(GOOD, rod={"n": 2, "segments": 50, "allow_coarse": True},
             load={"path": [0.0, 1e6], "step": 1.0})  # 1e6 + 1 equilibria: over the default cap
    with pytest.raises(ValueError, match="load.max_equilibria = 100000"):
        parse_scenario(d)
    d["load"]["max_equilibria"] = 2_000_000
    assert parse_scenario(d).load.max_equilibria == 2_000_000


def test_binary_scenario_file_names_the_file(tmp_path):
    p = tmp_path / "b.toml"
    p.write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(ValueError, match="not a text") as exc:
        load_scenario(p)
    assert str(p) in str(exc.value)


def test_a_rod_too_coarse_for_its_n_is_refused_unless_allowed():
    """n = 4 on 4 segments printed "no jumps" with exit 0 (issue 12, item 4): each edge turns 360
    degrees of the rest circle. The DER's resolution rule (drod.der.model.check_resolution) is
    checked when the scenario is read, naming the file and key; allow_coarse overrides it."""
    d = dict(GOOD, rod={"n": 4, "segments": 4}, load={"path": [0.0, 100.0, 0.0], "step": 5.0})
    with pytest.raises(ValueError) as exc:
        parse_scenario(d, source="c.toml")
    msg = str(exc.value)
    assert msg.startswith("c.toml: 'rod.segments'") and "too coarse" in msg and "allow_coarse" in msg
    d["rod"]["allow_coarse"] = True
    assert parse_scenario(d).rod.allow_coarse is True
