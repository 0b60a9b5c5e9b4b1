"""Packaging: the wheel builds without deprecation warnings, installs (non-editable) into a fresh
virtual environment and runs the main job from a folder outside the checkout; what lives only in
the checkout (scripts/peers, the peers' environment) is reported clearly from the wheel.

Offline where the environment running the tests has the build backend that ``pyproject.toml``'s
``[build-system] requires`` names (``setuptools>=77``): the wheel is then built with
``--no-build-isolation --no-index``, from what is installed. Where it has not (an older setuptools
in the virtual environment), the build requirements are fetched once with ``pip download`` from
the configured index and the isolated build installs them from that folder only (``--no-index
--find-links``); with no index reachable the tests are skipped, saying so. The fresh environment
gets the wheel only (``--no-deps``); its dependencies come from the environment running the tests
through a plain path line in a ``.pth`` file (a plain line only extends ``sys.path``: the editable
install's finder there is not executed), so the ``rsip`` imported is the wheel's, which the tests
check.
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


def build_requirements() -> list[str]:
    """``[build-system] requires`` of the checkout's ``pyproject.toml``."""
    import tomllib

    with open(REPO / "pyproject.toml", "rb") as fh:
        return list(tomllib.load(fh)["build-system"]["requires"])


def unmet_requirements(requirements: list[str]) -> list[str]:
    """The requirements the running environment does not satisfy, each with what is installed."""
    try:
        from packaging.requirements import Requirement
    except ImportError:  # pragma: no cover - pip always carries a copy
        from pip._vendor.packaging.requirements import Requirement

    out = []
    for text in requirements:
        req = Requirement(text)
        try:
            have = importlib.metadata.version(req.name)
        except importlib.metadata.PackageNotFoundError:
            out.append(f"{text} (not installed)")
            continue
        if not req.specifier.contains(have, prereleases=True):
            out.append(f"{text} (installed: {req.name} {have})")
    return out


def _clean_env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def wheel_build(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    requires = build_requirements()
    unmet = unmet_requirements(requires)
    if not unmet:  # offline: the build backend is the one installed here
        options = ["--no-build-isolation", "--no-index"]
    else:  # isolation, from a folder of the build requirements fetched once (then no index)
        backend = tmp_path_factory.mktemp("build_requires")
        got = subprocess.run([sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary", ":all:",
                              "--dest", str(backend), *requires], capture_output=True, text=True, timeout=300,
                             env=_clean_env(), check=False)
        if got.returncode != 0:
            pytest.skip(f"the build needs {', '.join(unmet)} and no package index is reachable to fetch it "
                        f"(pip download: {got.stderr.strip().splitlines()[-1:]}); install it to build offline")
        options = ["--no-index", "--find-links", str(backend)]
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", str(REPO), "--no-deps", "-v", "-w", str(out), *options],
                         capture_output=True, text=True, timeout=600, env=_clean_env(), check=False)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    wheels = list(out.glob("rsip-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0], res.stdout + res.stderr


def test_build_requirements_are_read_from_pyproject():
    """The offline decision reads what the build really needs, and judges versions correctly."""
    assert any(r.replace(" ", "").startswith("setuptools>=") for r in build_requirements())
    have = importlib.metadata.version("numpy")
    assert unmet_requirements([f"numpy=={have}"]) == []
    assert unmet_requirements([f"numpy>{have}"]) == [f"numpy>{have} (installed: numpy {have})"]
    assert unmet_requirements(["rsip-no-such-package>=1"]) == ["rsip-no-such-package>=1 (not installed)"]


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
