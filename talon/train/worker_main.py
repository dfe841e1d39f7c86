"""The function every Ray Train worker runs, in a module with nothing heavy at import.

Ray Train's controller, and a Tune trial, unpickle the trainer and with it this function, importing its module;
only the workers need the loop (torch, the model, the data path), so it is imported when the function runs.
"""

from __future__ import annotations

import time
from typing import Any


def train_loop_per_worker(config: dict[str, Any]) -> None:
    """Ray Train entry point; `config` carries the resolved config YAML, shard folders and fault injection."""
    started_at = time.time()  # before the loop's imports: Ray Train's share of start-up ends here
    from talon.train.loop import Worker

    Worker(config, started_at).run()
