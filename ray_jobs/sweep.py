"""`ray job submit --working-dir . -- python ray_jobs/sweep.py --space search_spaces/X.yaml [--resume]`."""

import sys

from talon.train.sweep_cli import main

if __name__ == "__main__":
    sys.exit(main())
