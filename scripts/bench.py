"""Print the benchmark table and write bench.json / bench.csv (same as ``rsip bench``)."""

import sys

from rsip.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["bench", *sys.argv[1:]]))
