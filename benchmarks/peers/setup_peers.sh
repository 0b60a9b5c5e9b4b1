#!/usr/bin/env bash
# The peers of `rsip bench` in their own virtual environment (never rsip's): PyElastica, SoRoMoX
# (JAX, CPU build) and jsrm from PyPI. Usage: bash benchmarks/peers/setup_peers.sh [VENV]
# (default: .peers-venv in the checkout, where `rsip bench` looks; elsewhere point $RSIP_PEERS_VENV
# or $RSIP_PEERS_PYTHON at it). A package that fails to install is reported by `rsip bench` with its error.
set -u
VENV=${1:-$(cd "$(dirname "$0")/../.." && pwd)/.peers-venv}
python3 -m venv "$VENV"
"$VENV/bin/pip" install --quiet --upgrade pip
for pkg in pyelastica soromox jsrm; do
  "$VENV/bin/pip" install --quiet "$pkg" || echo "setup_peers: $pkg did not install" >&2
done
"$VENV/bin/python" - <<'PY'
import importlib.metadata as m
for d in ("pyelastica", "soromox", "jsrm", "jax", "numba"):
    try:
        print(d, m.version(d))
    except m.PackageNotFoundError:
        print(d, "not installed")
PY
