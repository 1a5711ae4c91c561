"""Config: defaults file mirrors the dataclasses, overrides apply, bad keys are clear errors."""

import tomllib
from pathlib import Path

import pytest

from qg_dist.config import Config, apply_overrides, config_to_toml, load_config
from qg_dist.errors import QGInputError

ROOT = Path(__file__).resolve().parents[1]


def test_default_toml_mirrors_dataclass_defaults():
    assert load_config(ROOT / "configs" / "default.toml") == Config()
    assert tomllib.loads(config_to_toml(Config())) == tomllib.loads((ROOT / "configs" / "default.toml").read_text())


@pytest.mark.parametrize("preset", sorted((ROOT / "configs").glob("*.toml")), ids=lambda p: p.name)
def test_every_preset_loads(preset):
    load_config(preset)


def test_overrides_and_type_checks(tmp_path):
    cfg = apply_overrides(Config(), {"render": {"backend": "torch"}, "views": {"count": 7}}, "x")
    assert cfg.render.backend == "torch" and cfg.views.count == 7 and Config().views.count == 24
    with pytest.raises(QGInputError, match="unknown key render.nope"):
        apply_overrides(Config(), {"render": {"nope": 1}}, "x")
    with pytest.raises(QGInputError, match="unknown config section"):
        apply_overrides(Config(), {"rendr": {}}, "x")
    with pytest.raises(QGInputError, match="expected an integer"):
        apply_overrides(Config(), {"views": {"count": "many"}}, "x")
    bad = tmp_path / "bad.toml"
    bad.write_text("[render\n")
    with pytest.raises(QGInputError, match="not valid TOML"):
        load_config(bad)


# one case per kind of constraint: the message names the source, the field and what is allowed
@pytest.mark.parametrize("section, key, value, allowed", [
    ("query", "cluster", "multistage", 'one of "multi-stage", "hdbscan", "none"'),  # choices
    ("render", "backend", "cuda", 'one of "cpu", "torch", "reference"'),
    ("query", "eta", -1, "a number > 0.0"),  # open interval
    ("query", "purity", 1.5, "a number >= 0.0 and <= 1.0"),  # closed interval
    ("views", "fov_deg", 180, "a number > 0.0 and < 180.0"),
    ("ray", "cache_tiles", 0, "an integer >= 1"),  # integer bound
    ("ray", "cache_tiles", 2.5, "an integer >= 1"),  # type
    ("query", "fusion", "yes", "true or false"),  # bool
    ("views", "up", [0, 1], "a list of 3 numbers"),  # tuple length
    ("query", "eta", float("nan"), "a number > 0.0"),  # not finite
])
def test_every_kind_of_bad_value_is_refused_on_load(tmp_path, section, key, value, allowed):
    import json

    text = "nan" if isinstance(value, float) and value != value else json.dumps(value)
    path = tmp_path / "c.toml"
    path.write_text(f"[{section}]\n{key} = {text}\n")
    with pytest.raises(QGInputError) as err:
        load_config(path)
    msg = str(err.value)
    assert str(path) in msg and f"{section}.{key}" in msg and allowed in msg, msg
    with pytest.raises(QGInputError, match=f"{section}.{key}"):  # the same check for flags
        apply_overrides(Config(), {section: {key: value}}, "command line")


def test_rules_across_fields_and_good_values():
    with pytest.raises(QGInputError, match="needs render.backend"):
        apply_overrides(Config(), {"render": {"device": "cuda"}}, "x")
    cfg = apply_overrides(Config(), {"render": {"backend": "torch", "device": "cuda:1"}, "query": {"eta": 2},
                                     "views": {"up": [0, -1, 0]}}, "x")
    assert cfg.render.device == "cuda:1" and cfg.query.eta == 2.0 and isinstance(cfg.query.eta, float)
    assert cfg.views.up == (0.0, -1.0, 0.0)
    assert Config().views.up == (0.0, 0.0, 0.0)  # the default: estimated (qg_dist/cameras/up.py)
    assert apply_overrides(cfg, {"views": {"up": [0, 0, 0]}}, "x").views.up == (0.0, 0.0, 0.0)


def test_set_assignments_parse_toml_values():
    from qg_dist.config import parse_assignment

    assert parse_assignment("query.eta=2.5") == ("query", "eta", 2.5)
    assert parse_assignment("run.executor=ray") == ("run", "executor", "ray")
    assert parse_assignment("views.up=[0, -1, 0]") == ("views", "up", [0, -1, 0])
    assert parse_assignment("query.fusion=false") == ("query", "fusion", False)
    with pytest.raises(QGInputError, match="SECTION.KEY=VALUE"):
        parse_assignment("eta=2")


@pytest.mark.parametrize("args, field", [
    (["--set", "query.eta=-1"], "query.eta"),
    (["--set", "query.cluster=multistage"], "query.cluster"),
    (["--set", "render.backend=cuda"], "render.backend"),
    (["--set", "nope.x=1"], "[nope]"),
    (["--view-batch", "0"], "run.view_batch"),
])
def test_a_bad_value_stops_the_command_before_any_work(indoor_small, tmp_path, capsys, args, field):
    from qg_dist.cli.main import main

    out = tmp_path / "o"
    rc = main(["query", str(indoor_small / "scene.ply"), "navy vase", "--out", str(out), *args])
    err = capsys.readouterr().err
    assert rc == 2 and field in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()  # refused before anything was rendered or written


def test_ray_section_reaches_the_budget():
    from qg_dist.distributed.budget import actor_memory

    small = apply_overrides(Config(), {"ray": {"cache_tiles": 1}}, "x").ray
    big = apply_overrides(Config(), {"ray": {"cache_tiles": 4}}, "x").ray
    assert actor_memory(big, 100_000, 10_000, 10**6) > actor_memory(small, 100_000, 10_000, 10**6)
