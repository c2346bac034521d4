"""Training throughput of MATD3("AttentionPolicy") against SB3's TD3 on Pendulum, in one run.

Both learners do one gradient step (batch 256) per environment step: a *platoon* step for
MATD3 (8 vehicles, delay 0.5 s, OVM filter; 16 platoons per VecEnv step, so 16 gradient steps
per call), a Pendulum step for TD3 (net_arch [64, 64]). Prints a table with steps per second,
the ratio and the implied time to 1M platoon steps.

    python scripts/bench_train.py            # 2000 timed steps each, 1 torch thread
"""

from __future__ import annotations

import argparse
import platform
import time

import torch as th
from stable_baselines3 import TD3

from sb3_cacc import MATD3
from sb3_cacc.envs import make_vec_env


def timed_learn(model, steps: int) -> float:
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return time.perf_counter() - start


def bench_td3(steps: int, warmup: int) -> float:
    model = TD3("MlpPolicy", "Pendulum-v1", batch_size=256, learning_starts=warmup, train_freq=1, gradient_steps=1,
                policy_kwargs=dict(net_arch=[64, 64]), seed=0, device="cpu")
    model.learn(warmup + 100)  # fill the buffer, warm up the kernels
    return steps / timed_learn(model, steps)


def bench_matd3(steps: int, warmup: int, n_platoons: int, n_vehicles: int, batch_size: int) -> float:
    env = make_vec_env(n_platoons=n_platoons, seed=0, n_vehicles=n_vehicles, delay=0.5, ovm_filter=True)
    model = MATD3("AttentionPolicy", env, batch_size=batch_size, learning_starts=warmup, train_freq=1, gradient_steps=-1,
                  seed=0, device="cpu")
    model.learn(warmup + 10 * n_platoons)
    return steps / timed_learn(model, steps)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000, help="timed env steps (= gradient steps) per learner")
    parser.add_argument("--warmup", type=int, default=512, help="steps collected before timing")
    parser.add_argument("--n-platoons", type=int, default=16)
    parser.add_argument("--n-vehicles", type=int, default=8)
    parser.add_argument("--batch-size", type=int, default=256, help="MATD3 batch in platoon transitions")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (same for both)")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    td3 = bench_td3(args.steps, args.warmup)
    matd3 = bench_matd3(args.steps, args.warmup, args.n_platoons, args.n_vehicles, args.batch_size)
    ratio = matd3 / td3
    print(f"# {platform.processor() or platform.machine()}, torch {th.__version__}, {args.threads} thread(s)")
    print("| learner | steps/s (1 gradient step per step) |")
    print("|---|---|")
    print(f"| SB3 TD3 MlpPolicy [64, 64], Pendulum-v1, batch 256 | {td3:.1f} |")
    print(f"| MATD3 AttentionPolicy, N={args.n_vehicles}, τ=0.5 s, filter, P={args.n_platoons}, batch "
          f"{args.batch_size} platoon transitions | {matd3:.1f} platoon steps/s |")
    print(f"ratio MATD3 / TD3: {ratio:.2f} (required >= 0.5)")
    print(f"time to 1M platoon steps: {1e6 / matd3 / 3600:.1f} h")


if __name__ == "__main__":
    main()
