"""`ray job submit --working-dir . -- python ray_jobs/train.py --config PRESET --data DIR --format F`."""

import sys

from talon.train.entry import main

if __name__ == "__main__":
    sys.exit(main())
