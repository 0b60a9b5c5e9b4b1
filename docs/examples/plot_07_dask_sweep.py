"""
A sweep on a local Dask cluster
===============================

:func:`rsip.sweep.run_sweep` runs a grid of scenarios, here the blue-sky angle of CP over the tip
payload, on a Dask cluster started here (two workers in this process; ``scheduler=`` takes any
cluster's address, ``"tcp://HOST:8786"`` for a real one, and ``executor="dask"`` alone starts a
``LocalCluster`` of processes from a script). Each run's record is written atomically, so a sweep
resumes where it stopped.
"""

import tempfile

import matplotlib.pyplot as plt
from dask.distributed import LocalCluster

from rsip.sweep import run_sweep

spec = {
    "name": "bluesky_payload",
    "record": ["theta_star"],
    "base": {"model": "cp"},
    "axes": [{"name": "dm", "values": [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]}],
}
with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
    result = run_sweep(spec, out=tempfile.mkdtemp(), scheduler=cluster.scheduler_address, progress=False,
                       plots=False)
rows = sorted(result.rows, key=lambda r: r["dm"])
for r in rows:
    print(f"dm = {r['dm']:.1f} kg: theta_rd* = {r['theta_star']:.5f} rad ({r['status']})")

fig, ax = plt.subplots(figsize=(6, 3.5))
ax.plot([r["dm"] for r in rows], [r["theta_star"] for r in rows], "o-")
ax.set(xlabel="payload dm [kg]", ylabel="theta_rd* [rad]", title="blue-sky angle of CP(2)")
