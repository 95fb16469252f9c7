"""What training the averaged controller costs (``AdaptiveConfig.symmetry``, docs/adaptive.md
round 13): the adaptive preset's gradient step (256-256 networks, batch 256, the 8-step window,
the privileged critics, a warm start's anchor) with the actor alone, averaged over the half turn
and averaged over the group of four (:class:`quadrl.policy.actor.SymmetricActor`), timed in
alternating rounds so that a change in the machine's load meets all three alike. Prints the
median milliseconds a step of each and their ratio to the actor alone.

    .venv/bin/python benchmarks/averaged_update_cost.py [--steps 50] [--rounds 5] [--threads 1]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as `quadrl train` runs

import numpy as np  # noqa: E402
import torch  # noqa: E402

from quadrl.policy.symmetry import mirror_tables  # noqa: E402
from quadrl.rl.adaptive import PRIVILEGED_WIDTH, AdaptiveConfig  # noqa: E402
from quadrl.rl.sac import SAC, preset  # noqa: E402

VARIANTS = (None, "half-turn", "half-turn+diagonals")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=50, help="gradient steps timed per round and variant (default 50)")
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds (default 5)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1, as one training per core)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    history = AdaptiveConfig().history
    width = AdaptiveConfig().input_width
    config = preset("adaptive", prior_weight=0.3)
    rng = np.random.default_rng(0)

    def batch() -> dict[str, torch.Tensor]:
        n = config.batch_size
        return {"obs": torch.from_numpy(rng.normal(0, 0.5, (n, width)).astype(np.float32)),
                "action": torch.from_numpy(rng.uniform(-1, 1, (n, 4)).astype(np.float32)),
                "reward": torch.from_numpy(rng.normal(0, 1, n).astype(np.float32)),
                "next_obs": torch.from_numpy(rng.normal(0, 0.5, (n, width)).astype(np.float32)),
                "terminated": torch.zeros(n), "discount": torch.full((n,), 0.99),
                "privileged": torch.from_numpy(rng.normal(0, 1, (n, PRIVILEGED_WIDTH)).astype(np.float32)),
                "next_privileged": torch.from_numpy(rng.normal(0, 1, (n, PRIVILEGED_WIDTH)).astype(np.float32))}

    agents = {}
    for symmetry in VARIANTS:
        agent = SAC(config, obs_dim=width, privileged_dim=PRIVILEGED_WIDTH,
                    symmetry_tables=mirror_tables(symmetry, history) if symmetry else None)
        agent.set_prior(agent.actor.state_dict())
        for _ in range(10):  # warm-up
            agent.update(batch())
        agents[symmetry] = agent
    times: dict = {s: [] for s in VARIANTS}
    for _ in range(args.rounds):
        for symmetry, agent in agents.items():
            batches = [batch() for _ in range(args.steps)]
            start = time.perf_counter()
            for b in batches:
                agent.update(b)
            times[symmetry].append((time.perf_counter() - start) / args.steps * 1e3)
    alone = statistics.median(times[None])
    print(f"torch {torch.__version__}, {args.threads} thread(s), load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("| policy | ms a gradient step | ratio |\n|---|---|---|")
    for symmetry in VARIANTS:
        ms = statistics.median(times[symmetry])
        print(f"| {symmetry or 'the actor alone'} | {ms:.1f} | {ms / alone:.2f} |")


if __name__ == "__main__":
    main()
