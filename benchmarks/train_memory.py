"""Peak memory of a training run's state: the replay buffer filled to what a run stores, and
a checkpoint write on top.

    .venv/bin/python benchmarks/train_memory.py paper 3600000   # 3000 episodes x at most 1200 steps
    .venv/bin/python benchmarks/train_memory.py fast 1000000    # the fast preset's full buffer
"""

from __future__ import annotations

import argparse
import pathlib
import resource
import tempfile

import numpy as np

from quadrl.rl.sac import PRESETS, preset
from quadrl.rl.train import CHECKPOINT, TrainConfig, new_state, save_checkpoint


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("preset", choices=sorted(PRESETS))
    parser.add_argument("transitions", type=int, help="transitions to store before measuring")
    args = parser.parse_args()
    config = TrainConfig("fully-learned", preset(args.preset))
    state = new_state(config)
    print(f"{args.preset}: after allocation {_rss_mb():.0f} MB (peak RSS)")
    chunk = 100_000
    for start in range(0, args.transitions, chunk):
        k = min(chunk, args.transitions - start)
        state.buffer.add(obs=np.ones((k, 12), np.float32), action=np.ones((k, 4), np.float32), reward=np.ones(k, np.float32),
                         next_obs=np.ones((k, 12), np.float32), terminated=np.zeros(k, np.float32))
    print(f"{args.preset}: with {state.buffer.size} transitions {_rss_mb():.0f} MB")
    with tempfile.TemporaryDirectory() as tmp:
        save_checkpoint(pathlib.Path(tmp) / CHECKPOINT, state, config)
    print(f"{args.preset}: peak with a checkpoint write {_rss_mb():.0f} MB")


if __name__ == "__main__":
    main()
