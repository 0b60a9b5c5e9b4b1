"""The command line: --help on every subcommand, and a real run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rsip.cli import build_parser, main


def subcommands():
    ap = build_parser()
    return sorted(ap._subparsers._group_actions[0].choices)


@pytest.mark.parametrize("cmd", subcommands())
def test_help(cmd, capsys):
    with pytest.raises(SystemExit) as info:
        main([cmd, "--help"])
    assert info.value.code == 0
    assert "usage" in capsys.readouterr().out


def test_simulate_writes_files(tmp_path, capsys):
    rc = main(["simulate", "--t-final", "0.5", "--out", str(tmp_path), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["energy_balance_error_J"] < 1e-5
    from rsip import Trajectory

    tr = Trajectory.load(tmp_path / "open_loop_cp.npz")
    assert np.isclose(tr.t[-1], 0.5)
    assert (tmp_path / "open_loop_cp.png").stat().st_size > 1000


def test_bad_arguments(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "--t-final", "abc"])
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["simulate", "--out", str(blocker / "sub")]) == 2
    assert "error" in capsys.readouterr().err
