"""
A CP-designed controller, cross-checked on the chain
====================================================

A controller designed on CP must work on the high-fidelity plant. :func:`rsip.transfer.transfer_study`
runs the paper's PFL of CP, the robust PFL of CP and each plant's own exact PFL on CP and on
chains of increasing N, in one call.
"""

import numpy as np

from rsip.references import step_reference
from rsip.transfer import transfer_study

study = transfer_study(["CP", "chain:11", "chain:21"], controllers=("exact", "paper", "robust"),
                       scenario="fig5_step", reference=step_reference(np.pi / 2, t_step=3.0), t_final=8.0)
for row in study.rows:
    status = f"failed at {row['failure_time']:.2f} s" if row["failed"] else f"final {row['base_error_final']:.1e}"
    print(f"{row['plant']:9s} {row['controller']:7s} max base error {row['base_error_max']:.3g} rad, {status}")
fig = study.plot()
