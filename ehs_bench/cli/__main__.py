"""`python -m ehs_bench.cli`: the same as `ehs-bench`."""

import sys

from ehs_bench.cli import main

if __name__ == "__main__":
    sys.exit(main())
