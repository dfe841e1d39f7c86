"""`ray job submit --working-dir . -- python ray_jobs/evaluate.py --model M --data D --format F --split S`."""

import sys

from talon.evaluate.cli import main

if __name__ == "__main__":
    sys.exit(main())
