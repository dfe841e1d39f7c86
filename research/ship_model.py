"""Write a shipped model into the package: the inference files of a checkpoint folder copied into
`talon/models/NAME/`, beside `card.json` (what it is, each file's sha256, the data seeds it trained on, the
commands that trained and evaluated it, its evaluation on a held-out seed, the commit and the machine).

    python research/ship_model.py talon-tiny CHECKPOINT SUMMARY_JSON --data-seeds 0 1 --eval-seed 777 \\
        --train "talon train ..." --evaluate "talon evaluate ..."
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shutil
from pathlib import Path

from talon.inference.source import CARD, MODELS_DIR
from talon.tracking.runs import git_commit

FILES = ("model.pt", "state.json", "config.yaml", "keypoints.json")  # what `load_model` reads
FIGURES = ("failures", "E_R_deg_median", "E_R_deg", "E_t_norm_median", "E_t_norm", "E_P", "E_P_median", "ADD_0.1d",
           "ADD_0.1d_near", "ADD_0.1d_medium", "ADD_0.1d_far")


def cpu_model() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("name")
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("summary", type=Path, help="the `talon evaluate` summary.json of the held-out split")
    parser.add_argument("--data-seeds", type=int, nargs="+", required=True, help="every generator seed it trained "
                        "on: the dataset's, and the render source's (`dataset seed + 1 + train.seed`)")
    parser.add_argument("--eval-seed", type=int, required=True)
    parser.add_argument("--train", required=True, help="the command that trained it")
    parser.add_argument("--evaluate", required=True, help="the command that evaluated it")
    parser.add_argument("--commit", help="the commit of the code that trained it (default: this clone's HEAD)")
    args = parser.parse_args()
    dest = MODELS_DIR / args.name
    dest.mkdir(parents=True, exist_ok=True)
    for name in FILES:
        shutil.copyfile(args.checkpoint / name, dest / name)
    summary = json.loads(args.summary.read_text())
    tracking = args.checkpoint / "tracking.json"
    card = {
        "name": args.name,
        "sha256": {name: hashlib.sha256((dest / name).read_bytes()).hexdigest() for name in FILES},
        "keypoints": len(json.loads((dest / "keypoints.json").read_text())["names"]),
        "data_seeds": args.data_seeds,
        "train": args.train,
        "checkpoint": args.checkpoint.name,
        "training_run_id": json.loads(tracking.read_text())["run_id"] if tracking.is_file() else None,
        "evaluate": args.evaluate,
        "evaluation": {"data_seed": args.eval_seed, "split": summary["split"], "frames": summary["frames"],
                       **{k: summary[k] for k in FIGURES}, "nearer_turn": summary["near_turn"]["nearer_turn"]},
        "commit": args.commit or git_commit(),
        "machine": f"{cpu_model()}, {os.cpu_count()} CPUs",
    }
    (dest / CARD).write_text(json.dumps(card, indent=2) + "\n")
    print(json.dumps(card["evaluation"], indent=2))


if __name__ == "__main__":
    main()
