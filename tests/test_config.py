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
    with pytest.raises(QGInputError, match="expected int"):
        apply_overrides(Config(), {"views": {"count": "many"}}, "x")
    bad = tmp_path / "bad.toml"
    bad.write_text("[render\n")
    with pytest.raises(QGInputError, match="not valid TOML"):
        load_config(bad)
