"""Packaging: the wheel builds without deprecation warnings, installs (non-editable) into a fresh
virtual environment and runs the main job from a folder outside the checkout; what lives only in
the checkout (benchmarks/peers, the peers' environment) is reported clearly from the wheel.

Fast and offline: the fresh environment gets the wheel only (``--no-deps``); its dependencies come
from the environment running the tests through a plain path line in a ``.pth`` file (a plain line
only extends ``sys.path``: the editable install's finder there is not executed), so the ``rsip``
imported is the wheel's, which the tests check.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from rsip import bench

REPO = Path(__file__).resolve().parents[1]


def _setuptools_major() -> int:
    try:
        return int(importlib.metadata.version("setuptools").split(".")[0])
    except (importlib.metadata.PackageNotFoundError, ValueError):
        return 0


def _clean_env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def wheel_build(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    # Build isolation fetches setuptools>=77 from the configured index; an environment that has
    # it already builds offline.
    iso = ["--no-build-isolation"] if _setuptools_major() >= 77 else []
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", str(REPO), "--no-deps", "-v", "-w", str(out), *iso],
                         capture_output=True, text=True, timeout=600, env=_clean_env(), check=False)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    wheels = list(out.glob("rsip-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0], res.stdout + res.stderr


@pytest.fixture(scope="module")
def venv(wheel_build, tmp_path_factory):
    """A fresh virtual environment with the wheel installed, its dependencies borrowed."""
    wheel, _ = wheel_build
    root = tmp_path_factory.mktemp("venv") / "v"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(root)], check=True, timeout=120)
    py = root / "bin" / "python"
    res = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index",
                          "--quiet", str(wheel)], capture_output=True, text=True, timeout=300, env=_clean_env(),
                         check=False)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True, env=_clean_env()).stdout.strip()
    deps = Path(np.__file__).resolve().parents[1]  # the site-packages that holds the dependencies
    (Path(site) / "zz_rsip_test_deps.pth").write_text(f"{deps}\n")
    return root


def _run(venv_root: Path, args: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=timeout, check=False,
                          env=_clean_env(MUJOCO_GL="egl", PATH=f"{venv_root / 'bin'}{os.pathsep}{os.environ['PATH']}"))


def test_wheel_builds_without_license_deprecation(wheel_build):
    wheel, log = wheel_build
    assert "deprecated" not in log.lower(), [ln for ln in log.splitlines() if "deprecat" in ln.lower()]
    import zipfile

    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        meta = z.read("rsip-0.1.0.dist-info/METADATA").decode()
    assert "License-Expression: MIT" in meta
    assert "rsip/scenarios/fig5_step.toml" in names  # package data the scenarios are loaded from
    assert not any(n.startswith(("tests/", "scripts/", "benchmarks/")) for n in names)


def test_installed_wheel_runs_the_main_job_outside_the_checkout(venv, tmp_path):
    work = tmp_path / "elsewhere"
    work.mkdir()
    probe = _run(venv, [str(venv / "bin" / "python"), "-c", "import rsip, sys; print(rsip.__file__)"], work)
    assert probe.returncode == 0, probe.stderr
    where = Path(probe.stdout.strip())
    assert venv in where.parents, f"imported {where}, not the wheel in {venv}"
    res = _run(venv, [str(venv / "bin" / "rsip"), "reproduce", "--quick", "--only", "fig2", "--out", "out"], work)
    assert res.returncode == 0, res.stderr[-3000:]
    summary = json.loads((work / "out" / "summary.json").read_text())
    assert summary["failures"] == {} and "fig2" in summary
    assert (work / "out" / "fig2_torque_equilibria.png").stat().st_size > 10_000


def test_installed_wheel_renders_with_worker_processes_and_names_what_needs_a_checkout(venv, tmp_path):
    code = textwrap.dedent("""
        import json, numpy as np
        from rsip import bench, render
        pts = np.stack([np.zeros(5), np.linspace(0.0, 1.0, 5)], axis=1)
        tk = render.Track("x", np.array([0.0, 1.0]), np.stack([pts, pts + [0.3, 0.0]]))
        one = render.render_tracks([tk], path="one.mp4", fps=24, width=64, height=48, workers=1)
        two = render.render_tracks([tk], path="two.mp4", fps=24, width=64, height=48, workers=2)
        same = bool(np.array_equal(render.read_video(one.path), render.read_video(two.path)))
        print(json.dumps({"render": render.__file__, "same": same, "frames": two.n_frames,
                          "checkout": str(bench.checkout()), "peers": bench._peers_python()}))
    """)
    res = _run(venv, [str(venv / "bin" / "python"), "-c", code], tmp_path, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert venv in Path(out["render"]).parents
    assert out["same"] and out["frames"] == 25
    assert out["checkout"] == "None"
    py, why = out["peers"]
    assert py is None and "benchmarks/peers" in why and "source checkout" in why


def test_peers_environment_is_configurable(tmp_path, monkeypatch):
    assert bench.checkout() == REPO  # the tests run from a checkout
    monkeypatch.delenv("RSIP_PEERS_PYTHON", raising=False)
    fake = tmp_path / "pv" / "bin" / "python"
    monkeypatch.setenv("RSIP_PEERS_VENV", str(fake.parents[1]))
    py, why = bench._peers_python()
    assert py is None and f"RSIP_PEERS_VENV={fake.parents[1]}" in why and "setup_peers.sh" in why
    fake.parent.mkdir(parents=True)
    fake.write_text("")
    assert bench.peers_python() == str(fake)
    monkeypatch.setenv("RSIP_PEERS_PYTHON", str(tmp_path / "nope"))
    py, why = bench._peers_python()
    assert py is None and "RSIP_PEERS_PYTHON" in why and "nope" in why
    monkeypatch.delenv("RSIP_PEERS_PYTHON")
    monkeypatch.delenv("RSIP_PEERS_VENV")
    py, why = bench._peers_python()
    assert (py is None and str(bench.PEERS_VENV_DEFAULT) in why) or py == str(bench.PEERS_VENV_DEFAULT / "bin" / "python")
    assert "/work/peers-venv" not in why
