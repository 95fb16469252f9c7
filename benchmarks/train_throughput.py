"""Our SAC trainer beside Stable-Baselines3's SAC on the same environment, network sizes
(400-300) and batch (256), in one run.

Measures (medians): our gradient step; our collection, per vehicle-step, from the vectorized
environment with the actor in the loop; SB3's SAC per environment step with one gradient step
after each (``train_freq=1, gradient_steps=1``), its collection alone (before
``learning_starts``) and its gradient step alone (``model.train``). Ours and SB3's are timed in
alternating rounds, so a change in the machine's load meets both alike; the load average is
printed before and after. Prints environment steps/s and gradient steps/s of both, and the
ratio of SB3's time for one environment step plus one gradient step to ours.

OpenMP threads wait passively (``OMP_WAIT_POLICY=PASSIVE``, as ``quadrl train`` sets it) unless
``--spin``. ``--compile`` also times our gradient step with the actor and the twin critics under
``torch.compile`` (after its warm-up compilation, whose time is printed).

    .venv/bin/python benchmarks/train_throughput.py [--steps 200] [--rounds 5] [--compile]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

if "--spin" not in sys.argv:  # as `quadrl train` runs (quadrl.cli.validate_train): before torch loads OpenMP
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import gymnasium  # noqa: E402
import torch  # noqa: E402

import quadrl  # noqa: F401
from quadrl.rl.sac import SACConfig
from quadrl.rl.train import TrainConfig, collect_step, new_state


def _ms(fn, inner: int) -> float:
    t = time.perf_counter()
    for _ in range(inner):
        fn()
    return (time.perf_counter() - t) / inner * 1e3


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=200, help="SB3 steps timed after warm-up, over all rounds (default 200)")
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds of ours and SB3's (default 5)")
    parser.add_argument("--num-envs", type=int, default=16, help="our vehicles per collection call (default 16)")
    parser.add_argument("--compile", action="store_true", help="also time our gradient step under torch.compile")
    parser.add_argument("--spin", action="store_true", help="leave OpenMP's wait policy at its default (spinning)")
    args = parser.parse_args()
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, OMP_WAIT_POLICY {os.environ.get('OMP_WAIT_POLICY', 'default')}, "
          f"load average {_load()} (1, 5, 15 min)")

    sac = SACConfig(preset="paper", num_envs=args.num_envs, buffer_size=200_000, initial_random_steps=0)
    state = new_state(TrainConfig("fully-learned", sac, seed=0))
    for _ in range(400):
        collect_step(state, sac)

    def ours_grad():
        state.agent.update(state.buffer.sample(256, state.rng))

    from stable_baselines3 import SAC as SB3SAC

    env = gymnasium.make("quadrl/Waypoint-v0")
    model = SB3SAC("MlpPolicy", env, policy_kwargs={"net_arch": [400, 300]}, batch_size=256, learning_starts=300,
                   train_freq=1, gradient_steps=1, buffer_size=200_000, device="cpu", seed=0, verbose=0)
    t = time.perf_counter()
    model.learn(total_timesteps=300)  # collection only: no gradient step before learning_starts
    sb3_collect_ms = (time.perf_counter() - t) / 300 * 1e3
    model.learn(total_timesteps=100, reset_num_timesteps=False)  # warm-up past learning_starts
    for _ in range(5):
        ours_grad()

    per_round = max(1, args.steps // args.rounds)
    grad, collect, sb3, sb3_grad = [], [], [], []
    for _ in range(args.rounds):
        grad.append(_ms(ours_grad, 20))
        collect.append(_ms(lambda: collect_step(state, sac), 50) / args.num_envs)
        t = time.perf_counter()
        model.learn(total_timesteps=per_round, reset_num_timesteps=False)
        sb3.append((time.perf_counter() - t) / per_round * 1e3)
        sb3_grad.append(_ms(lambda: model.train(gradient_steps=1, batch_size=256), 20))
    grad_ms, collect_ms = statistics.median(grad), statistics.median(collect)
    sb3_ms, sb3_grad_ms = statistics.median(sb3), statistics.median(sb3_grad)

    if args.compile:
        agent = state.agent
        eager_actor, eager_critics, eager_targets = agent.actor, agent.critics, agent.targets
        t = time.perf_counter()
        agent.actor, agent.critics, agent.targets = (torch.compile(m) for m in (eager_actor, eager_critics, eager_targets))
        for _ in range(3):
            ours_grad()
        warmup_s = time.perf_counter() - t
        compiled, eager = [], []
        for _ in range(args.rounds):
            compiled.append(_ms(ours_grad, 20))
            agent.actor, agent.critics, agent.targets = eager_actor, eager_critics, eager_targets
            eager.append(_ms(ours_grad, 20))
            agent.actor, agent.critics, agent.targets = (torch.compile(m) for m in (eager_actor, eager_critics, eager_targets))
        agent.actor, agent.critics, agent.targets = eager_actor, eager_critics, eager_targets
        print(f"torch.compile: gradient step {statistics.median(compiled):.2f} ms against {statistics.median(eager):.2f} ms eager "
              f"(ratio {statistics.median(eager) / statistics.median(compiled):.2f}; compilation {warmup_s:.0f} s)")

    ours = grad_ms + collect_ms
    print(f"load average after {_load()}")
    print("| what | ms |\n|---|---|")
    print(f"| ours: one gradient step (400-300, batch 256, both critics, actor, temperature, Polyak) | {grad_ms:.2f} |")
    print(f"| ours: one vehicle-step of collection ({args.num_envs} vehicles per call, actor in the loop) | {collect_ms:.3f} |")
    print(f"| ours: environment step + gradient step | {ours:.2f} |")
    print(f"| SB3 SAC: environment step + gradient step | {sb3_ms:.2f} |")
    print(f"| SB3 SAC: environment step alone (collection before learning_starts) | {sb3_collect_ms:.3f} |")
    print(f"| SB3 SAC: gradient step alone (`model.train`) | {sb3_grad_ms:.2f} |")
    print(f"environment_steps_per_s: ours {1e3 / collect_ms:.0f}, sb3 {1e3 / sb3_collect_ms:.0f}, ratio {sb3_collect_ms / collect_ms:.1f}")
    print(f"gradient_steps_per_s: ours {1e3 / grad_ms:.1f}, sb3 {1e3 / sb3_grad_ms:.1f}, ratio {sb3_grad_ms / grad_ms:.2f}")
    print(f"speedup_vs_sb3: {sb3_ms / ours:.2f}")


if __name__ == "__main__":
    main()
