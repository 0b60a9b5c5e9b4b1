"""``python -m rsip.sweep SPEC ...``: the same as ``rsip sweep``."""

from rsip.sweep.cli import sweep_main

raise SystemExit(sweep_main())
