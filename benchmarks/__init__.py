"""Benchmarks of rsip, run from a source checkout (they are not part of the installed package).

From the checkout's top folder, with rsip's interpreter:

- ``python -m benchmarks.bench``: the table of ``rsip bench`` with more knobs (``--repeat``,
  ``--t-sim``, ``--no-peers``);
- ``python -m benchmarks.peers.bench_peers``: the peers' group only (PyElastica, SoRoMoX, jsrm;
  the peers run in an interpreter of their own, ``bash benchmarks/peers/setup_peers.sh``);
- ``python -m benchmarks.sweep_speedup``: the speed-up of a sweep with 2 workers against 1.

``rsip bench`` runs ``benchmarks.peers.bench_peers`` as a child process when this folder is beside
the imported ``rsip`` package; the package itself never imports from here.
"""
