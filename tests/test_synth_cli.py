"""`qg synth` through the CLI entry point (or the subcommand alone if another subcommand is missing)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from qg_dist.cli import synth as synth_cli
from qg_dist.errors import QGInputError


def _main(argv):
    try:
        from qg_dist.cli.main import main

        main.__globals__["build_parser"]()  # all subcommands importable?
    except ImportError:
        p = argparse.ArgumentParser(prog="qg")
        synth_cli.add_parser(p.add_subparsers(dest="command", required=True))
        args = p.parse_args(argv)
        try:
            return args.run(args)
        except QGInputError:
            return 2
    return main(argv)


def test_cli_writes_a_scene(tmp_path, capsys):
    out = tmp_path / "s"
    rc = _main(["synth", "indoor", "--gaussians", "1.2e4", "--seed", "3", "--out", str(out), "--width", "320",
                "--height", "240", "--cameras", "20", "--sh-degree", "1"])
    assert rc == 0
    assert sorted(p.name for p in out.iterdir()) == ["cameras.json", "instances.json", "labels.npy", "scene.ply"]
    assert np.load(out / "labels.npy").shape == (12_000,)
    cams = json.loads((out / "cameras.json").read_text())
    assert cams[0]["width"] == 320 and len(cams) >= 20
    assert "12000 Gaussians" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [
    ["synth", "city", "--gaussians", "10", "--out", "X"],
    ["synth", "city", "--gaussians", "1e4", "--seed", "-1", "--out", "X"],
    ["synth", "city", "--gaussians", "1e4", "--out", "X", "--cameras", "0"],
])
def test_cli_rejects_bad_values(tmp_path, argv):
    argv = [str(tmp_path / "o") if a == "X" else a for a in argv]
    assert _main(argv) == 2
    assert not (tmp_path / "o").exists()


def test_cli_out_must_be_a_folder(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    assert _main(["synth", "city", "--gaussians", "1e4", "--out", str(f)]) == 2


def test_cli_street(tmp_path, capsys):
    out = tmp_path / "st"
    rc = _main(["synth", "street", "-n", "5e3", "--seed", "1", "--out", str(out), "--width", "320", "--height", "240"])
    assert rc == 0
    cams = json.loads((out / "cameras.json").read_text())
    assert (cams[0]["width"], cams[0]["height"]) == (320, 240)
    doc = json.loads((out / "instances.json").read_text())
    assert {"car", "street lamp", "building"} <= {e["category"] for e in doc["instances"]}
    assert "5000 Gaussians" in capsys.readouterr().out


def test_cli_kinds_are_the_generators():
    from qg_dist.synth.build import KINDS

    assert synth_cli.KINDS == KINDS
