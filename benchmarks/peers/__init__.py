"""The peers' harness of ``rsip bench`` (:mod:`benchmarks.peers.harness`), its program
(:mod:`benchmarks.peers.bench_peers`) and the peer scripts run in the peers' own interpreter."""
