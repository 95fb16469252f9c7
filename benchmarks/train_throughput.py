"""Our SAC trainer beside Stable-Baselines3's SAC on the same environment, network sizes
(400-300) and batch (256), in one run.

Measures (medians): our gradient step; our collection, per vehicle-step, from the vectorized
environment with the actor in the loop; SB3's SAC per environment step with one gradient step
after each (``train_freq=1, gradient_steps=1``), its collection alone (before
``learning_starts``) and its gradient step alone (``model.train``). Prints environment steps/s
and gradient steps/s of both, and the ratio of SB3's time for one environment step plus one
gradient step to ours.

    .venv/bin/python benchmarks/train_throughput.py [--steps 200]
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium
import torch

import quadrl  # noqa: F401
from quadrl.rl.sac import SACConfig
from quadrl.rl.train import TrainConfig, collect_step, new_state


def _median_ms(fn, repeats: int, inner: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(inner):
            fn()
        times.append((time.perf_counter() - t) / inner * 1e3)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=200, help="SB3 steps timed after warm-up")
    parser.add_argument("--num-envs", type=int, default=16)
    args = parser.parse_args()
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}")

    sac = SACConfig(preset="paper", num_envs=args.num_envs, buffer_size=200_000, initial_random_steps=0)
    state = new_state(TrainConfig("fully-learned", sac, seed=0))
    for _ in range(400):
        collect_step(state, sac)
    grad_ms = _median_ms(lambda: state.agent.update(state.buffer.sample(256, state.rng)), 5, 20)
    collect_ms = _median_ms(lambda: collect_step(state, sac), 5, 50) / args.num_envs

    from stable_baselines3 import SAC as SB3SAC

    env = gymnasium.make("quadrl/Waypoint-v0")
    model = SB3SAC("MlpPolicy", env, policy_kwargs={"net_arch": [400, 300]}, batch_size=256, learning_starts=300,
                   train_freq=1, gradient_steps=1, buffer_size=200_000, device="cpu", seed=0, verbose=0)
    t = time.perf_counter()
    model.learn(total_timesteps=300)  # collection only: no gradient step before learning_starts
    sb3_collect_ms = (time.perf_counter() - t) / 300 * 1e3
    model.learn(total_timesteps=100, reset_num_timesteps=False)  # warm-up past learning_starts
    t = time.perf_counter()
    model.learn(total_timesteps=args.steps, reset_num_timesteps=False)
    sb3_ms = (time.perf_counter() - t) / args.steps * 1e3
    sb3_grad_ms = _median_ms(lambda: model.train(gradient_steps=1, batch_size=256), 5, 20)

    ours = grad_ms + collect_ms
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
