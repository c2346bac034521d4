"""Classical controllers on the delayed platoon (τ = 0.5 s, liu2024): 50-episode metrics per
scenario and platoon size, as a markdown table.

    python scripts/baseline_table.py [--episodes 50] [--seed 0] [--delay 0.5]
"""

from __future__ import annotations

import argparse
import time

from sb3_cacc.controllers import LinearController, OVMController
from sb3_cacc.evaluation import evaluate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=50, help="episodes per setting (default: 50)")
    parser.add_argument("--seed", type=int, default=0, help="seed of episode 0 (default: 0)")
    parser.add_argument("--delay", type=float, default=0.5, help="action delay in seconds (default: 0.5)")
    parser.add_argument("--preset", default="liu2024", help="environment preset (default: liu2024)")
    args = parser.parse_args()
    controllers = {"OVM (α=β=0.5)": OVMController(0.5, 0.5), "linear CACC": LinearController()}
    print(f"preset {args.preset}, delay {args.delay} s, {args.episodes} episodes, seed {args.seed}\n")
    print("| controller | scenario | N | collisions | avg headway (m) | avg velocity (m/s) | R̄ |")
    print("|---|---|---|---|---|---|---|")
    start = time.perf_counter()
    for name, ctrl in controllers.items():
        for scenario in ("catchup", "slowdown"):
            for n in (5, 8, 10):
                r = evaluate(ctrl, n_episodes=args.episodes, seed=args.seed, preset=args.preset, scenario=scenario,
                             n_vehicles=n, delay=args.delay)
                print(f"| {name} | {scenario} | {n} | {r['collisions']}/{r['episodes']} | {r['avg_headway']:.1f} "
                      f"| {r['avg_velocity']:.1f} | {r['mean_reward']:.1f} |")
    print(f"\n({time.perf_counter() - start:.1f} s)")


if __name__ == "__main__":
    main()
