"""Training throughput of MATD3("AttentionPolicy") against SB3's TD3 on Pendulum, in one run.

Both learners do one gradient step per environment step: a *platoon* step for MATD3
(8 vehicles, delay 0.5 s, OVM filter; 16 platoons per VecEnv step, so 16 gradient steps per
call), a Pendulum step for TD3 (``MlpPolicy``, net_arch [64, 64], batch 256).

The default MATD3 batch is the comparable one: **batch 256 agent transitions = 32 platoon
transitions** (each platoon transition holds 8 agents' transitions, so every gradient step sees
256 agent samples, as TD3's batch 256 does). The ratio MATD3 / TD3 of that row is the
requirement (>= 1.0, issue 12). A second row, batch 256 *platoon* transitions (2048 agent samples per
gradient step, 8x the compute), is printed for information; ``--info-batch 0`` skips it.

The last rows time **the default ``damarl`` config** as ``sb3_cacc train`` builds it (N = 8,
τ = 0.5 s, filter, its batch and update-to-data ratio, ``compile_updates: auto``, which compiles
the update for its 1M platoon steps where a C++ compiler is found) and give the minutes to 1M
platoon steps (requirement <= 45) and its steps/s over TD3's (requirement >= 1.1), then the same
config eager (``compile_updates=false``, for information); ``--recipe-steps 0`` skips them.

At equal batch, ``MATD3(compile_updates=True)`` (the update's TD targets and losses through
``torch.compile``) gets a row too, timed in the same rounds (built first: its first update
compiles, ~1 min on one core, cached on disk for later runs); ``--no-compiled`` skips it.

The learners are timed in alternation over ``--rounds`` rounds (a shared machine slows them
alike); the table gives each one's median steps/s and the median of the per-round ratios. Both run
with the same torch thread count.

    python scripts/bench_train.py                # 3 rounds, 2000 timed steps each, 1 torch thread
    python scripts/bench_train.py --threads 2
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from collections.abc import Callable

import torch as th
from stable_baselines3 import TD3

from sb3_cacc import MATD3
from sb3_cacc.envs import make_vec_env


def timed_learn(model, steps: int) -> float:
    """Steps per second of ``model.learn(steps)`` (continuing, buffer already filled)."""
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def ab_parser(doc: str) -> argparse.ArgumentParser:
    """The command line of the same-process A/B scripts (bench_adam_step.py, bench_compile.py)."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default=None, choices=["damarl"],
                        help="time the default damarl config (default: batch 32, one step per platoon step)")
    parser.add_argument("--rounds", type=int, default=12)
    return parser


def alternate(timed: dict[str, Callable[[], float]], rounds: int) -> dict[str, list[float]]:
    """The steps/s each ``timed`` entry returns (e.g. a :func:`timed_learn`), the entries called in
    turn for ``rounds`` rounds, so that a busy moment of the machine slows all alike."""
    rates: dict[str, list[float]] = {name: [] for name in timed}
    for _ in range(rounds):
        for name, rate in timed.items():
            rates[name].append(rate())
    return rates


def ab_model(config: str | None, warmup: int = 512, compile_updates: bool = False):
    """A model of the A/B scripts, its buffer filled, and the platoon steps of one timed round:
    batch 32 platoon rows and one gradient step per platoon step, or the default damarl config."""
    if config is None:
        return make_matd3(warmup, n_platoons=16, n_vehicles=8, batch_size=32, compile_updates=compile_updates), 640
    return make_recipe(warmup, n_vehicles=8, steps=1600, overrides={"learner.compile_updates": compile_updates})


def median_ratio(rates: list[float], base: list[float]) -> float:
    """The median of the per-round ratios ``rates[i] / base[i]`` (timed seconds apart, so a busy
    moment of the machine cancels out)."""
    return statistics.median(r / b for r, b in zip(rates, base))


def ab_summary(rates: dict[str, list[float]]) -> str:
    """Each one's median rate and the median per-round ratio of the second to the first."""
    first, second = rates.values()
    ratio = median_ratio(second, first)
    return (", ".join(f"{k} {statistics.median(v):.1f} platoon steps/s" for k, v in rates.items())
            + f"; median per-round ratio {ratio:.3f}")


def make_td3(warmup: int):
    model = TD3("MlpPolicy", "Pendulum-v1", batch_size=256, learning_starts=warmup, train_freq=1, gradient_steps=1,
                policy_kwargs=dict(net_arch=[64, 64]), seed=0, device="cpu")
    model.learn(warmup + 100)  # fill the buffer, warm up the kernels
    return model


PAPER_UPDATE = dict(critic_action="proposal", n_steps=1, reward_scale=1.0, actor_reg=0.0, buffer_size=1_000_000,
                    learning_rate=5e-4, critic_learning_rate=2.5e-4)
"""The paper's update rule (sb3_cacc/configs/damarl_paper.yaml; MATD3's defaults before issue 28), which the
MATD3 rows time against TD3, as they always have."""


def make_matd3(warmup: int, n_platoons: int, n_vehicles: int, batch_size: int, **kwargs):
    env = make_vec_env(n_platoons=n_platoons, seed=0, n_vehicles=n_vehicles, delay=0.5, ovm_filter=True)
    model = MATD3("AttentionPolicy", env, batch_size=batch_size, learning_starts=warmup, train_freq=1,
                  gradient_steps=-1, seed=0, device="cpu", **{**PAPER_UPDATE, **kwargs})
    model.learn(warmup + 10 * n_platoons)
    return model


def make_recipe(warmup: int, n_vehicles: int, steps: int, overrides: dict | None = None):
    """The model ``sb3_cacc train --algo damarl --n-vehicles N`` builds (plus ``overrides``), its buffer filled."""
    from sb3_cacc.run_config import load_train_config
    from sb3_cacc.model_io import build_model
    from sb3_cacc.training import make_train_env

    cfg = load_train_config("damarl", overrides={"env.n_vehicles": n_vehicles, "learner.learning_starts": warmup,
                                                 "learner.buffer_size": 50_000, "learner.device": "cpu",
                                                 **(overrides or {})})
    model = build_model(cfg, make_train_env(cfg))
    # The timed learn() calls are short; compile_updates="auto" decides by the run's length, so the
    # model compiles (or not) as the config's run of cfg.timesteps (1M platoon steps) would.
    model.compile_updates = cfg.compiles_updates()
    model.learn(warmup + 10 * cfg.n_platoons)
    return model, -(-steps // cfg.n_platoons) * cfg.n_platoons


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000, help="timed env steps (= gradient steps) per learner "
                                                                 "and round")
    parser.add_argument("--rounds", type=int, default=3, help="alternating timing rounds (median reported)")
    parser.add_argument("--warmup", type=int, default=512, help="steps collected before timing")
    parser.add_argument("--n-platoons", type=int, default=16)
    parser.add_argument("--n-vehicles", type=int, default=8)
    parser.add_argument("--batch-size", type=int, default=None,
                        help="MATD3 batch in platoon transitions (default: 256 agent transitions / n_vehicles = 32)")
    parser.add_argument("--info-batch", type=int, default=256,
                        help="MATD3 batch (platoon transitions) of the information row; 0 skips it")
    parser.add_argument("--info-steps", type=int, default=320, help="timed platoon steps of the information row")
    parser.add_argument("--recipe-steps", type=int, default=2000,
                        help="timed platoon steps of the default damarl config per round (0 skips that row)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (same for both)")
    parser.add_argument("--no-compiled", dest="compiled", action="store_false",
                        help="skip the equal-batch row of MATD3(compile_updates=True) (its first update compiles, "
                             "~1 min)")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    batch = args.batch_size or max(1, 256 // args.n_vehicles)
    steps = -(-args.steps // args.n_platoons) * args.n_platoons  # whole VecEnv steps

    td3 = make_td3(args.warmup)
    matd3 = make_matd3(args.warmup, args.n_platoons, args.n_vehicles, batch)
    recipe_model = make_recipe(args.warmup, args.n_vehicles, args.recipe_steps) if args.recipe_steps else None
    compiled = make_matd3(args.warmup, args.n_platoons, args.n_vehicles, batch, compile_updates=True) \
        if args.compiled else None
    eager_recipe = make_recipe(args.warmup, args.n_vehicles, args.recipe_steps,
                               overrides={"learner.compile_updates": False}) if args.recipe_steps else None
    timed = {"td3": lambda: timed_learn(td3, args.steps), "matd3": lambda: timed_learn(matd3, steps)}
    if compiled is not None:
        timed["compiled"] = lambda: timed_learn(compiled, steps)
    if recipe_model is not None:
        timed["recipe"] = lambda: timed_learn(*recipe_model)
    if eager_recipe is not None:
        timed["eager_recipe"] = lambda: timed_learn(*eager_recipe)
    rates = alternate(timed, args.rounds)
    td3_rates, matd3_rates = rates["td3"], rates["matd3"]
    compiled_rates, recipe_rates = rates.get("compiled", []), rates.get("recipe", [])
    eager_recipe_rates = rates.get("eager_recipe", [])
    info = None
    if args.info_batch:
        info_model = make_matd3(args.warmup, args.n_platoons, args.n_vehicles, args.info_batch)
        info_steps = -(-args.info_steps // args.n_platoons) * args.n_platoons
        info = timed_learn(info_model, info_steps)
    td3_rate, matd3_rate = statistics.median(td3_rates), statistics.median(matd3_rates)
    # Ratios per round (the learners timed a few seconds apart), then their median.
    ratio = median_ratio(matd3_rates, td3_rates)
    recipe = statistics.median(recipe_rates) if recipe_rates else None
    recipe_ratio = median_ratio(recipe_rates, td3_rates) if recipe_rates else None
    n = args.n_vehicles

    print(f"# {platform.processor() or platform.machine()}, torch {th.__version__}, {args.threads} thread(s), "
          f"{args.rounds} rounds (TD3 {args.steps} steps, MATD3 {steps} platoon steps each), median")
    print("| learner | batch per gradient step | steps/s (1 gradient step per step) | ratio to TD3 |")
    print("|---|---|---|---|")
    print(f"| SB3 TD3 MlpPolicy [64, 64], Pendulum-v1 | 256 transitions | {td3_rate:.1f} | 1 |")
    print(f"| MATD3 AttentionPolicy, N={n}, τ=0.5 s, filter, P={args.n_platoons} | {batch * n} agent transitions "
          f"= {batch} platoon transitions | {matd3_rate:.1f} platoon steps/s | **{ratio:.2f}** |")
    if compiled_rates:
        c_ratio = median_ratio(compiled_rates, td3_rates)
        print(f"| MATD3, same, compile_updates=True | {batch * n} agent transitions = {batch} platoon transitions | "
              f"{statistics.median(compiled_rates):.1f} platoon steps/s | **{c_ratio:.2f}** |")
    if recipe is not None:
        mode = "compiled" if recipe_model is not None and recipe_model[0].compile_updates else "eager: no C++ compiler"
        print(f"| the default `damarl` config (compile_updates auto: {mode} for its 1M platoon steps) | "
              f"128 platoon transitions | {recipe:.1f} platoon steps/s | **{recipe_ratio:.2f}** |")
    if eager_recipe_rates:
        er_ratio = median_ratio(eager_recipe_rates, td3_rates)
        print(f"| the default `damarl` config, compile_updates=false | 128 platoon transitions | "
              f"{statistics.median(eager_recipe_rates):.1f} platoon steps/s | {er_ratio:.2f} |")
    if info is not None:
        print(f"| (info) MATD3, same, batch {args.info_batch} platoon transitions | {args.info_batch * n} agent "
              f"transitions = {args.info_batch} platoon transitions | {info:.1f} platoon steps/s "
              f"({info_steps} steps, 1 round) | {info / td3_rate:.2f} |")
    print(f"per round: TD3 {', '.join(f'{r:.0f}' for r in td3_rates)}; MATD3 "
          f"{', '.join(f'{r:.0f}' for r in matd3_rates)}"
          + (f"; compiled {', '.join(f'{r:.0f}' for r in compiled_rates)}" if compiled_rates else "")
          + (f"; default config {', '.join(f'{r:.0f}' for r in recipe_rates)}" if recipe_rates else "")
          + (f"; default config eager {', '.join(f'{r:.0f}' for r in eager_recipe_rates)}"
             if eager_recipe_rates else ""))
    best = max(ratio, c_ratio) if compiled_rates else ratio
    print(f"ratio MATD3 / TD3 at batch {batch * n} agent transitions = {batch} platoon transitions: {ratio:.2f} eager"
          + (f", {c_ratio:.2f} with compile_updates" if compiled_rates else "")
          + f" (required >= 1.0): {'PASS' if best >= 1.0 else 'FAIL'}")
    if recipe is not None:
        minutes = 1e6 / recipe / 60
        # Issue 12's bar, "1M platoon steps in <= 45 min: >= 1.1x TD3's steps/s", is the ratio: the
        # minutes move with the shared machine's speed (TD3 ran at 344 steps/s on 2026-12-16, ~200 a day later).
        print(f"default damarl config (N={n}, sb3_cacc train's settings): {recipe:.1f} platoon steps/s = "
              f"{recipe_ratio:.2f}x TD3's steps/s in the same rounds (required >= 1.1, i.e. 1M platoon steps in "
              f"<= 45 min where TD3 runs at 340 steps/s): {'PASS' if recipe_ratio >= 1.1 else 'FAIL'}; "
              f"1M platoon steps in {minutes:.0f} min at this moment's speed (TD3 {td3_rate:.0f} steps/s)")
    print(f"time to 1M platoon steps: {1e6 / matd3_rate / 3600:.1f} h at batch {batch} platoon transitions"
          + (f", {1e6 / info / 3600:.1f} h at batch {args.info_batch}" if info is not None else ""))


if __name__ == "__main__":
    main()
