"""Write the offline intersphinx inventories of numpy, scipy, matplotlib and mujoco (``*.inv`` here).

The documentation is built where only package registries can be reached (CI), so intersphinx cannot
download these projects' ``objects.inv``. This script writes small inventories in the same format
(Sphinx inventory version 2) for the objects rsip's documentation and docstrings refer to, each
pointing at that project's published page, by the URL scheme the project's own documentation uses.
Run it after adding a reference to a new external object::

    python docs/_intersphinx/make_inventories.py

``RSIP_DOCS_ONLINE=1 make docs`` uses the projects' real inventories instead (network needed).
"""

from __future__ import annotations

import zlib
from pathlib import Path

HERE = Path(__file__).resolve().parent

# (name, role[, uri]): without a uri, the numpy and scipy page is ``reference/generated/NAME.html``
NUMPY = [
    ("numpy.ndarray", "class"),
    ("numpy.random.Generator", "class", "reference/random/generator.html#numpy.random.Generator"),
    ("numpy.random.default_rng", "function", "reference/random/generator.html#numpy.random.default_rng"),
    ("numpy.linalg.eigh", "function"), ("numpy.linalg.solve", "function"), ("numpy.linalg.cond", "function"),
    ("numpy.linalg.cholesky", "function"), ("numpy.savez", "function"), ("numpy.load", "function"),
    ("numpy.linspace", "function"), ("numpy.interp", "function"), ("numpy.polynomial.legendre.leggauss", "function"),
    ("numpy.typing.NDArray", "data", "reference/typing.html#numpy.typing.NDArray"),
    ("numpy.typing.ArrayLike", "data", "reference/typing.html#numpy.typing.ArrayLike"),
    ("numpy.float64", "class", "reference/arrays.scalars.html#numpy.float64"),
]
SCIPY = [
    ("scipy.integrate.solve_ivp", "function"), ("scipy.integrate.Radau", "class"),
    ("scipy.integrate.OdeSolver", "class"), ("scipy.integrate.quad", "function"),
    ("scipy.optimize.brentq", "function"), ("scipy.optimize.root", "function"),
    ("scipy.optimize.fsolve", "function"), ("scipy.linalg.expm", "function"),
    ("scipy.linalg.solve_continuous_are", "function"), ("scipy.linalg.solve_discrete_are", "function"),
    ("scipy.linalg.cho_factor", "function"), ("scipy.special.ellipk", "function"),
    ("scipy.special.ellipe", "function"), ("scipy.special.ellipkinc", "function"),
    ("scipy.special.ellipeinc", "function"), ("scipy.special.jn_zeros", "function"),
    ("scipy.special.jv", "function"), ("scipy.special.fresnel", "function"),
]
MATPLOTLIB = [
    ("matplotlib.figure.Figure", "class", "api/_as_gen/matplotlib.figure.Figure.html"),
    ("matplotlib.axes.Axes", "class", "api/_as_gen/matplotlib.axes.Axes.html"),
    ("matplotlib.pyplot.subplots", "function", "api/_as_gen/matplotlib.pyplot.subplots.html"),
    ("matplotlib.pyplot.figure", "function", "api/_as_gen/matplotlib.pyplot.figure.html"),
    ("matplotlib.figure.Figure.savefig", "method", "api/_as_gen/matplotlib.figure.Figure.savefig.html"),
]
# MuJoCo documents its C types and functions in two pages; the Python names are those types
MUJOCO = [
    ("mujoco.MjModel", "class", "APIreference/APItypes.html#mjmodel"),
    ("mujoco.MjData", "class", "APIreference/APItypes.html#mjdata"),
    ("mujoco.MjSpec", "class", "APIreference/APItypes.html#mjspec"),
    ("mujoco.MjOption", "class", "APIreference/APItypes.html#mjoption"),
    ("mujoco.Renderer", "class", "python.html#rendering"),
    ("mujoco.mj_step", "function", "APIreference/APIfunctions.html#mj-step"),
    ("mujoco.mj_forward", "function", "APIreference/APIfunctions.html#mj-forward"),
    ("mujoco.mj_inverse", "function", "APIreference/APIfunctions.html#mj-inverse"),
    ("mujoco.mj_fullM", "function", "APIreference/APIfunctions.html#mj-fullm"),
    ("mujoco.mj_jacBody", "function", "APIreference/APIfunctions.html#mj-jacbody"),
    ("mujoco.viewer", "module", "python.html#interactive-viewer"),
]


def inventory(project: str, version: str, entries: list[tuple[str, str, str]]) -> bytes:
    """The bytes of an ``objects.inv`` (version 2) for ``(name, role, uri)`` entries."""
    head = (f"# Sphinx inventory version 2\n# Project: {project}\n# Version: {version}\n"
            "# The remainder of this file is compressed using zlib.\n").encode()
    lines = "".join(f"{name} py:{role} 1 {uri} -\n" for name, role, uri in sorted(entries))
    return head + zlib.compress(lines.encode())


def generated(entries: list[tuple]) -> list[tuple[str, str, str]]:
    return [(e[0], e[1], e[2] if len(e) > 2 else f"reference/generated/{e[0]}.html#{e[0]}") for e in entries]


def main() -> int:
    files = {
        "numpy.inv": inventory("NumPy", "stable", generated(NUMPY)),
        "scipy.inv": inventory("SciPy", "stable", generated(SCIPY)),
        "matplotlib.inv": inventory("Matplotlib", "stable",
                                    [(n, r, f"{u}#{n}") for n, r, u in MATPLOTLIB]),
        "mujoco.inv": inventory("MuJoCo", "stable", MUJOCO),
    }
    for name, data in files.items():
        (HERE / name).write_bytes(data)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
