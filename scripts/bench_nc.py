"""Training throughput of the networked A2C family (IA2C, ConseNet, NeurComm) at N = 8, in one run.

Each learner trains on the paper's comparison env (liu2024, τ = 0.5 s, delay-unaware) with its
shipped defaults (n_steps 60, 64-wide encoders and LSTM), on ``--platoons`` platoons per VecEnv
step, for both action spaces: Chu et al.'s discrete OVM gains (``gain_action``) and the
continuous acceleration (Gaussian policy). One update per rollout of ``60 × P`` platoon steps;
the time includes the env, the forward pass with the graph kept, BPTT through the rollout, the
RMSprop step and (ConseNet) the consensus average. The learners are timed in alternation over
``--rounds`` rounds after one warm-up update; the table gives each one's median.

    python scripts/bench_nc.py                   # 3 rounds, 9600 platoon steps each, 1 torch thread
    python scripts/bench_nc.py --platoons 16 --threads 2
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import torch as th

from sb3_cacc.envs import make_vec_env
from sb3_cacc.nc.algo import NC_CLASSES


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-vehicles", type=int, default=8)
    parser.add_argument("--platoons", type=int, default=8, help="platoons per VecEnv step (the configs' n_platoons)")
    parser.add_argument("--steps", type=int, default=9600, help="timed platoon steps per round and learner")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    models = {}
    for action_type in ("discrete", "continuous"):
        env_kwargs = dict(n_vehicles=args.n_vehicles, delay_aware=False, gain_action=action_type == "discrete")
        for name, cls in NC_CLASSES.items():
            env = make_vec_env(n_platoons=args.platoons, seed=0, **env_kwargs)
            model = cls(env, seed=0, action_type=action_type)
            model.learn(60 * args.platoons)  # warm-up: one update
            models[(name, action_type)] = model
    rates: dict[tuple[str, str], list[float]] = {k: [] for k in models}
    for _ in range(args.rounds):
        for key, model in models.items():
            start = time.perf_counter()
            model.learn(args.steps, reset_num_timesteps=False)
            rates[key].append(args.steps / (time.perf_counter() - start))
    print(f"# {platform.machine()}, torch {th.__version__}, {args.threads} thread(s), N = {args.n_vehicles}, "
          f"P = {args.platoons}, {args.rounds} rounds of {args.steps} platoon steps, median")
    print("| learner | action | platoon steps/s | agent steps/s | time to 1M platoon steps |")
    print("|---|---|---:|---:|---:|")
    for (name, action_type), values in rates.items():
        rate = statistics.median(values)
        print(f"| {name} | {action_type} | {rate:.0f} | {rate * args.n_vehicles:.0f} | {1e6 / rate / 60:.1f} min |")
    print("per round: " + "; ".join(f"{n}/{a[:4]} " + ", ".join(f"{v:.0f}" for v in vals)
                                    for (n, a), vals in rates.items()))


if __name__ == "__main__":
    main()
