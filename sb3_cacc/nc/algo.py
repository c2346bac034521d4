"""Networked advantage actor-critic (Chu, Chinchali, Katti, ICLR 2020) on the batched CACC VecEnv.

:class:`NetworkedA2C` is the common base; :class:`IA2C`, :class:`ConseNet` and
:class:`NeurComm` only change what the networks see and do between updates:

| learner | parameters | fingerprints | messages | after every update |
|---|---|---|---|---|
| IA2C | shared (default) | yes | no | nothing |
| ConseNet | per agent | yes | no | critic parameters averaged over {i} ∪ N(i) |
| NeurComm | shared (default) | yes | yes | nothing |

One update (Chu et al. Sec. 3-4): run every platoon ``n_steps`` steps with the current policy
(the graph kept, so the loss backpropagates through time and through the messages), then with
the spatially discounted rewards ``r̃_i = Σ_j α^|i-j| r_j`` (eq. 6) the n-step returns
``R_t = r̃_t + γ R_{t+1}``, bootstrapped with ``V_i(s_{t+n})`` (eq. 3-4), and the loss

    Σ_i mean_t [ -log π_i(a_i | ·) (R_i - V_i)  +  ½ c_v (R_i - V_i)²  -  c_e H(π_i) ]

(summed over agents, averaged over steps and platoons, as Chu's code), one RMSprop step with a
global gradient-norm clip, and for ConseNet the consensus average. Episode ends (collision or
horizon) stop the returns; at the horizon ``γ^600 ≈ 0.002``, so not bootstrapping there costs nothing.

Counting: ``num_timesteps`` is in **platoon steps** (a VecEnv step of ``P`` platoons adds ``P``).
Models save to zips that load without unpickling (JSON + ``torch.load(weights_only=True)``).
"""

from __future__ import annotations

import json
import time
from collections import deque
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces

from ..envs.core import neighbour_offsets
from ..model_zip import (FORMAT, METADATA_NAME, WEIGHTS_NAME, PathLike, check_env_spaces, decode_space, encode_space,
                         load_tensors, read_entries, save_tensors, write_model_zip)
from ..registry import class_names, learner
from .policies import NCPolicy, consensus_matrix, consensus_update, nstep_returns, spatial_weights

# The zip's format, its entries' names and their reading are every learner's (sb3_cacc.model_zip).
OPTIMIZER_NAME = "optimizer.pth"
HYPERPARAMETERS = ("n_steps", "learning_rate", "gamma", "spatial_discount", "entropy_coef", "value_coef",
                   "max_grad_norm", "reward_norm", "reward_clip", "rms_alpha", "rms_eps", "n_fc", "n_lstm",
                   "action_type", "gain_values", "share_parameters", "fingerprints", "log_std_init", "log_interval",
                   "normalize_advantage")
"""Constructor arguments stored in ``sb3_cacc.json`` (plain JSON values) and given back on load."""


class NetworkedA2C:
    """The networked A2C base (see the module docstring); SB3-style ``learn``/``predict``/``save``/``load``.

    :param env: a :class:`~sb3_cacc.envs.CACCVecEnv` (slots grouped by platoon, ``n_agents`` per
        platoon); ``None`` to build an acting-only model from ``observation_space``/``action_space``
    :param n_steps: rollout length (VecEnv steps) per update
    :param learning_rate: RMSprop step size
    :param gamma: temporal discount
    :param spatial_discount: α of the spatially discounted reward
    :param entropy_coef: entropy bonus weight
    :param value_coef: value loss weight
    :param max_grad_norm: global gradient-norm clip (0 = off)
    :param reward_norm: rewards are divided by this
    :param reward_clip: clip the normalised rewards to ±this (None = off)
    :param rms_alpha: RMSprop smoothing
    :param rms_eps: RMSprop ε
    :param n_fc: encoder width
    :param n_lstm: LSTM hidden size
    :param action_type: ``discrete`` (OVM gains from ``gain_values²``; the env's action must be
        ``(α, β)``: ``gain_action=True``) or ``continuous`` (Gaussian on the env's Box)
    :param gain_values: values of α and β in the discrete action set
    :param share_parameters: one network for every agent (``None`` = the class default)
    :param fingerprints: feed the neighbours' last policies
    :param log_std_init: initial log std of the Gaussian policy
    :param log_interval: updates between logger dumps
    :param normalize_advantage: standardise the advantages per agent over the batch (PPO's habit;
        not in Chu et al.) so the policy gradient's scale does not depend on the reward's
    :param seed: torch seed
    :param device: torch device
    :param tensorboard_log: folder for TensorBoard logs (None = no logging unless ``set_logger``)
    :param verbose: 1 also prints the logger's tables
    :param n_agents: agents per platoon without an env
    :param comm_range: neighbours on each side without an env (default: the env's)
    """

    algo_name = "NetworkedA2C"
    counts_platoon_steps = True
    """``num_timesteps`` counts platoon steps (:mod:`sb3_cacc.steps`)."""
    communication = False
    consensus = False
    default_share_parameters = True

    def __init__(self, env: Any = None, n_steps: int = 60, learning_rate: float = 5e-4, gamma: float = 0.99,
                 spatial_discount: float = 0.9, entropy_coef: float = 0.05, value_coef: float = 0.5,
                 max_grad_norm: float = 40.0, reward_norm: float = 1000.0, reward_clip: float | None = None,
                 rms_alpha: float = 0.99, rms_eps: float = 1e-5, n_fc: int = 64, n_lstm: int = 64,
                 action_type: str = "discrete", gain_values: Any = (0.0, 0.5), share_parameters: bool | None = None,
                 fingerprints: bool = True, log_std_init: float = -0.5, log_interval: int = 10,
                 normalize_advantage: bool = False, seed: int | None = None, device: str = "cpu",
                 tensorboard_log: str | None = None, verbose: int = 0,
                 n_agents: int | None = None, comm_range: int | None = None,
                 observation_space: spaces.Box | None = None, action_space: spaces.Box | None = None,
                 env_config: dict[str, Any] | None = None) -> None:
        self.n_steps, self.learning_rate, self.gamma = int(n_steps), float(learning_rate), float(gamma)
        self.spatial_discount, self.entropy_coef, self.value_coef = float(spatial_discount), entropy_coef, value_coef
        self.max_grad_norm, self.reward_norm, self.reward_clip = float(max_grad_norm), float(reward_norm), reward_clip
        self.rms_alpha, self.rms_eps, self.n_fc, self.n_lstm = rms_alpha, rms_eps, int(n_fc), int(n_lstm)
        self.action_type, self.gain_values = action_type, [float(g) for g in gain_values]
        self.share_parameters = self.default_share_parameters if share_parameters is None else bool(share_parameters)
        self.fingerprints, self.log_std_init, self.log_interval = bool(fingerprints), log_std_init, int(log_interval)
        self.normalize_advantage = bool(normalize_advantage)
        if device == "auto":
            device = "cuda" if th.cuda.is_available() else "cpu"
        self.seed, self.device, self.tensorboard_log, self.verbose = seed, th.device(device), tensorboard_log, verbose
        if action_type not in ("discrete", "continuous"):
            raise ValueError(f"action_type={action_type!r} is not known; allowed: discrete, continuous")
        if self.consensus and self.share_parameters:
            raise ValueError(f"{self.algo_name} averages per-agent critics: share_parameters must be False")
        self.env = env
        if env is not None:
            observation_space, action_space = env.observation_space, env.action_space
            n_agents = int(env.n_agents)
            config = getattr(env, "config", None)
            env_config = json.loads(json.dumps(config.to_dict(), default=str)) if config is not None else env_config
            if comm_range is None:
                comm_range = int(getattr(config, "comm_range", 1))
            if env.num_envs % n_agents:
                raise ValueError(f"num_envs={env.num_envs} is not a multiple of n_agents={n_agents}")
        if observation_space is None or action_space is None or n_agents is None:
            raise ValueError("give an env, or observation_space, action_space and n_agents")
        self.observation_space, self.action_space, self.n_agents = observation_space, action_space, int(n_agents)
        self.comm_range = 1 if comm_range is None else int(comm_range)
        self.env_config = env_config
        self.offsets = tuple(int(k) for k in neighbour_offsets(self.comm_range)[1:])
        low, high = action_space.low.astype(np.float64), action_space.high.astype(np.float64)
        self._action_low, self._action_high = low, high
        if action_type == "discrete":
            if action_space.shape != (2,):
                raise ValueError(f"discrete OVM-gain actions need an env whose action is (α, β) (gain_action=True); "
                                 f"its action space is {action_space}")
            grid = np.array([(a, b) for a in self.gain_values for b in self.gain_values], dtype=np.float64)
            self.action_table: np.ndarray | None = grid
            n_out, fp_dim = len(grid), len(grid)
        else:
            self.action_table = None
            n_out, fp_dim = int(action_space.shape[0]), 2 * int(action_space.shape[0])
        if seed is not None:
            th.manual_seed(seed)
        self.policy = NCPolicy(1 if self.share_parameters else self.n_agents, int(np.prod(observation_space.shape)),
                               n_out, fp_dim, self.offsets, self.n_fc, self.n_lstm, communication=self.communication,
                               fingerprints=self.fingerprints, continuous=action_type == "continuous",
                               log_std_init=log_std_init).to(self.device)
        self.optimizer = th.optim.RMSprop(self.policy.parameters(), lr=self.learning_rate, alpha=rms_alpha,
                                          eps=rms_eps)
        self.num_timesteps = 0
        self._n_updates = 0
        self._logger: Any = None
        self._custom_logger = False
        self._train_state: tuple[Any, ...] | None = None  # (obs, start, h, c, fp) between learn calls
        self._pred: dict[str, Any] = {}
        self._bound_env: Any = None
        self.ep_info_buffer: deque[tuple[float, bool]] = deque(maxlen=100)

    # -- SB3-like plumbing ---------------------------------------------------------------------
    @property
    def logger(self) -> Any:
        if self._logger is None:
            from stable_baselines3.common.logger import configure

            self._logger = configure(None, ["stdout"] if self.verbose else [])
        return self._logger

    def set_logger(self, logger: Any) -> None:
        self._logger, self._custom_logger = logger, True

    def get_env(self) -> Any:
        return self.env

    def get_vec_normalize_env(self) -> Any:
        """The ``VecNormalize`` wrapper of the training env, ``None`` without one (SB3's
        ``BaseAlgorithm`` method: its ``EvalCallback`` and ``CheckpointCallback`` call it)."""
        if self.env is None:
            return None
        from stable_baselines3.common.vec_env import unwrap_vec_normalize

        return unwrap_vec_normalize(self.env)

    def set_random_seed(self, seed: int | None = None) -> None:
        """Seed Python's, NumPy's and torch's generators, the action space and the env, as SB3's
        ``BaseAlgorithm.set_random_seed`` (``None``: nothing). The env's seed takes effect at its
        next reset: the next ``learn`` with ``reset_num_timesteps=True``. The constructor's ``seed``
        still seeds torch alone (so its numbers stay those of earlier versions)."""
        if seed is None:
            return
        from stable_baselines3.common.utils import set_random_seed

        set_random_seed(seed, using_cuda=self.device.type == "cuda")
        self.action_space.seed(seed)
        if self.env is not None:
            self.env.seed(seed)

    def set_env(self, env: Any) -> None:
        """Train on ``env`` (same per-agent spaces; another platoon size only with shared parameters)."""
        check_env_spaces(self.observation_space, self.action_space, env, self.n_agents, self.share_parameters)
        if self.consensus and env.n_agents != self.n_agents:
            raise ValueError(f"{self.algo_name} was built for {self.n_agents} agents, the env has {env.n_agents}")
        self.env, self._train_state = env, None

    def save_replay_buffer(self, path: Any) -> None:
        """On-policy: there is no replay buffer. Kept so run folders checkpoint every learner alike
        (the file stays empty)."""

    def load_replay_buffer(self, path: Any) -> None:
        """On-policy: nothing to load (see :meth:`save_replay_buffer`)."""

    # -- acting --------------------------------------------------------------------------------
    def _to_env_actions(self, actions: th.Tensor) -> np.ndarray:
        a = actions.detach().cpu().numpy()
        if self.action_table is not None:
            return self.action_table[a]
        u = np.clip(a, -1.0, 1.0)
        return self._action_low + 0.5 * (u + 1.0) * (self._action_high - self._action_low)

    def bind(self, env: Any) -> None:
        """Called by :func:`sb3_cacc.evaluation.evaluate` with each fresh env: forget the recurrent
        state; platoons whose step count is 0 start over at every :meth:`predict`."""
        self._bound_env, self._pred = env, {}

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: np.ndarray | None = None,
                deterministic: bool = False) -> tuple[np.ndarray, Any]:
        """Actions for slot observations ``(P * N, D)`` in env units, and the recurrent state.

        The policy is recurrent. With ``state=None`` the model keeps the state itself (one per
        batch shape): platoons start over where ``episode_start`` says so, or, on the env given to
        :meth:`bind`, where the env's step count is 0, or when the batch shape changes. Passing the
        returned ``state`` back (SB3's recurrent convention) keeps several streams apart.
        """
        obs = np.asarray(observation, dtype=np.float32)
        n = self._platoon_size(obs.shape[0])
        b = obs.shape[0] // n
        obs_t = th.as_tensor(obs.reshape(b, n, -1), device=self.device)
        internal = state is None
        if internal:
            stored = self._pred.get("state")
            fresh = stored is None or stored[0].shape[:2] != (b, n)
            state = self.policy.initial_state(b, n) if fresh else stored
            start = np.ones(b, dtype=bool) if fresh else np.zeros(b, dtype=bool)
            env = self._bound_env
            if env is not None and getattr(env, "num_envs", None) == obs.shape[0]:
                start |= np.asarray(env.pipeline.base.t) == 0
        else:
            state = tuple(th.as_tensor(s, device=self.device) for s in state)
            start = np.zeros(b, dtype=bool)
        if episode_start is not None:
            start |= np.asarray(episode_start, dtype=bool).reshape(b, n)[:, 0]
        with th.no_grad():
            h0, c0, fp0 = state  # (h, c, fingerprints)
            out, _, h, c = self.policy.step(obs_t, h0, c0, fp0, th.as_tensor(start, device=self.device))
            fp = self.policy.fingerprint(out)
            if deterministic:
                a = out.argmax(-1) if self.action_table is not None else out
            else:
                a = self.policy.distribution(out).sample()
        new_state = (h, c, fp)
        if internal:
            self._pred["state"] = new_state
        return self._to_env_actions(a).reshape(b * n, -1).astype(np.float32), new_state

    def _platoon_size(self, rows: int) -> int:
        env = self._bound_env if self._bound_env is not None else self.env
        n = int(getattr(env, "n_agents", self.n_agents)) if env is not None else self.n_agents
        if rows % n:
            raise ValueError(f"{rows} observations are not whole platoons of {n} agents")
        if not self.share_parameters and n != self.n_agents:
            raise ValueError(f"per-agent networks for {self.n_agents} agents cannot drive platoons of {n}")
        return n

    # -- learning ------------------------------------------------------------------------------
    def _setup_callback(self, callback: Any, progress_bar: bool) -> Any:
        from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback, ProgressBarCallback

        if callback is None:
            callback = []
        if isinstance(callback, list):
            callback = CallbackList(callback)
        elif not isinstance(callback, BaseCallback):
            callback = ConvertCallback(callback)
        if progress_bar:
            class PlatoonProgressBar(ProgressBarCallback):  # SB3's bar counts VecEnv slots; ours platoon steps
                def _on_step(self) -> bool:
                    env: Any = self.training_env  # SB3 types it as VecEnv; it is the platoon VecEnv (n_agents)
                    self.pbar.update(env.num_envs // env.n_agents)
                    return True

            callback = CallbackList([callback, PlatoonProgressBar()])
        callback.init_callback(self)
        return callback

    def learn(self, total_timesteps: int, callback: Any = None, log_interval: int | None = None,
              tb_log_name: str = "", reset_num_timesteps: bool = True, progress_bar: bool = False) -> "NetworkedA2C":
        """Train for ``total_timesteps`` platoon steps (more with ``reset_num_timesteps=False``: SB3's
        convention, the count goes on from ``num_timesteps``). ``log_interval`` overrides the
        updates between logger dumps. Returns ``self``."""
        if self.env is None:
            raise ValueError("this model has no env: load it with env=... or call set_env(env) to train")
        if reset_num_timesteps:
            self.num_timesteps, self._n_updates, self._train_state = 0, 0, None
        if not self._custom_logger and self.tensorboard_log is not None:
            from stable_baselines3.common.utils import configure_logger

            self._logger = configure_logger(self.verbose, self.tensorboard_log, tb_log_name or self.algo_name,
                                            reset_num_timesteps)
        target = self.num_timesteps + int(total_timesteps)
        total_timesteps = target  # SB3's callbacks (the progress bar) read the absolute target from locals()
        callback = self._setup_callback(callback, progress_bar)
        env = self.env
        p, n = env.num_envs // env.n_agents, env.n_agents
        self._check_structure(n)
        if self._train_state is None:
            obs = env.reset()
            h, c, fp = self.policy.initial_state(p, n)
            self._train_state = (obs, np.ones(p, dtype=bool), h, c, fp)
            self._ep_return, self._ep_start_time = np.zeros(p), time.time()
        self._start_time, self._start_steps = time.time(), self.num_timesteps
        callback.on_training_start(locals(), globals())
        interval = log_interval or self.log_interval
        running = True
        while running and self.num_timesteps < target:
            callback.on_rollout_start()
            running, batch = self._collect(callback, p, n)
            callback.on_rollout_end()
            if batch is not None:
                self._update(batch, n)
                if self._n_updates % interval == 0:
                    self.dump_logs()
        callback.on_training_end()
        return self

    def _check_structure(self, n: int) -> None:
        if not self.share_parameters and n != self.n_agents:
            raise ValueError(f"per-agent networks for {self.n_agents} agents cannot train on platoons of {n}")
        if getattr(self, "_weights_n", None) != n:
            self._weights_n = n
            self._spatial = th.as_tensor(spatial_weights(n, self.spatial_discount), dtype=th.float32,
                                         device=self.device)
            self._consensus = th.as_tensor(consensus_matrix(n, self.offsets), dtype=th.float32, device=self.device)

    def _collect(self, callback: Any, p: int, n: int) -> tuple[bool, dict[str, Any] | None]:
        """``n_steps`` VecEnv steps with the graph kept; returns (go on, batch)."""
        env = self.env
        assert self._train_state is not None, "learn() sets it before the first rollout"
        obs, start, h, c, fp = self._train_state
        logps, entropies, values, rewards, dones = [], [], [], [], []
        running = True
        for _ in range(self.n_steps):
            obs_t = th.as_tensor(obs.reshape(p, n, -1), device=self.device)
            out, value, h, c = self.policy.step(obs_t, h, c, fp, th.as_tensor(start, device=self.device))
            dist = self.policy.distribution(out)
            with th.no_grad():
                action = dist.sample()
            logp, ent = dist.log_prob(action), dist.entropy()
            if self.action_table is None:  # Gaussian: a joint density over the action's components
                logp, ent = logp.sum(-1), ent.sum(-1)
            fp = self.policy.fingerprint(out).detach()
            new_obs, reward, done, infos = env.step(self._to_env_actions(action).reshape(p * n, -1))
            info = getattr(env, "last_info", {})
            r = np.asarray(info.get("reward", reward), dtype=np.float64).reshape(p, n)
            done_p = np.asarray(done).reshape(p, n)[:, 0]
            logps.append(logp)
            entropies.append(ent)
            values.append(value)
            rewards.append(r)
            dones.append(done_p)
            self._track_episodes(r, done_p, info)
            self.num_timesteps += p
            obs, start = new_obs, done_p
            callback.update_locals({"infos": infos, "new_obs": new_obs, "rewards": reward, "dones": done,
                                    "actions": action})
            if not callback.on_step():
                running = False
                break
        with th.no_grad():  # bootstrap value V(s_{t+n}); the state is not advanced by it
            _, last_value, _, _ = self.policy.step(th.as_tensor(obs.reshape(p, n, -1), device=self.device), h, c, fp,
                                                   th.as_tensor(start, device=self.device))
        self._train_state = (obs, start, h.detach(), c.detach(), fp)
        batch = dict(logp=th.stack(logps), entropy=th.stack(entropies), value=th.stack(values),
                     reward=np.stack(rewards), done=np.stack(dones), last_value=last_value)
        return running, batch

    def _track_episodes(self, r: np.ndarray, done: np.ndarray, info: dict[str, Any]) -> None:
        self._ep_return += r.sum(axis=1)
        if done.any():
            horizon = self.env.config.preset.horizon if hasattr(self.env, "config") else 1
            collision = np.asarray(info.get("collision", np.zeros_like(done)), dtype=bool)
            for k in np.flatnonzero(done):
                self.ep_info_buffer.append((float(self._ep_return[k] / horizon), bool(collision[k])))
            self._ep_return[done] = 0.0

    def shaped_rewards(self, rewards: np.ndarray) -> th.Tensor:
        """Normalised, clipped, spatially discounted rewards ``r̃_i = Σ_j α^|i-j| r_j / norm`` (Chu eq. 6)."""
        r = th.as_tensor(rewards, dtype=th.float32, device=self.device) / self.reward_norm
        if self.reward_clip is not None:
            r = r.clamp(-self.reward_clip, self.reward_clip)
        n = r.shape[-1]
        w = self._spatial if getattr(self, "_weights_n", None) == n else th.as_tensor(
            spatial_weights(n, self.spatial_discount), dtype=th.float32, device=self.device)
        return r @ w.T

    def _update(self, batch: dict[str, Any], n: int) -> None:
        returns = nstep_returns(self.shaped_rewards(batch["reward"]), th.as_tensor(batch["done"], device=self.device),
                                batch["last_value"], self.gamma)
        value = batch["value"]
        advantage = (returns - value).detach()
        if self.normalize_advantage:  # per agent, over steps and platoons
            advantage = (advantage - advantage.mean(dim=(0, 1))) / (advantage.std(dim=(0, 1)) + 1e-8)
        # Σ over agents, mean over steps and platoons (Chu et al.'s losses)
        policy_loss = -(batch["logp"] * advantage).mean(dim=(0, 1)).sum()
        value_loss = 0.5 * self.value_coef * ((returns - value) ** 2).mean(dim=(0, 1)).sum()
        entropy = batch["entropy"].mean(dim=(0, 1)).sum()
        loss = policy_loss + value_loss - self.entropy_coef * entropy
        if not th.isfinite(loss):
            raise FloatingPointError(f"non-finite loss at platoon step {self.num_timesteps}")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        params = [q for q in self.policy.parameters() if q.grad is not None]
        if self.max_grad_norm > 0:
            grad_norm = th.nn.utils.clip_grad_norm_(params, self.max_grad_norm)
        else:
            grads = [q.grad for q in params if q.grad is not None]  # all of params (filtered above)
            grad_norm = th.sqrt(sum(((g ** 2).sum() for g in grads), th.zeros((), device=self.device)))
        self.optimizer.step()
        if self.consensus:  # ConseNet: θ_i ← mean of θ_j over j ∈ {i} ∪ N(i) (Chu et al. Sec. 4)
            consensus_update(self.policy.consensus_parameters(), self._consensus)
        self._n_updates += 1
        lg = self.logger
        lg.record("train/policy_loss", policy_loss.item())
        lg.record("train/value_loss", value_loss.item())
        lg.record("train/entropy", entropy.item() / n)
        lg.record("train/grad_norm", float(grad_norm))
        lg.record("train/learning_rate", self.learning_rate)
        lg.record("train/value_mean", value.mean().item())
        lg.record("train/n_updates", self._n_updates)

    def record_rollout_stats(self) -> None:
        """Record the rollout metrics (platoon return and collision rate of the recent training
        episodes, throughput) in the logger; :meth:`dump_logs` calls it, a fixed-interval logging
        callback (:class:`sb3_cacc.callbacks.DiagnosticsLog`) may too. The same protocol as MATD3's."""
        lg = self.logger
        if self.ep_info_buffer:
            rewards, collisions = zip(*self.ep_info_buffer)
            lg.record("rollout/platoon_ep_rew_mean", float(np.mean(rewards)))
            lg.record("rollout/collision_rate", float(np.mean(collisions)))
        elapsed = max(time.time() - self._start_time, 1e-9)
        lg.record("time/platoon_steps_per_s", (self.num_timesteps - self._start_steps) / elapsed)
        lg.record("time/total_timesteps", self.num_timesteps)

    def dump_logs(self) -> None:
        """Write the logger's values (step = platoon steps), after :meth:`record_rollout_stats` (SB3's name)."""
        self.record_rollout_stats()
        self.logger.dump(step=self.num_timesteps)

    # -- saving --------------------------------------------------------------------------------
    def metadata(self) -> dict[str, Any]:
        """The ``sb3_cacc.json`` of this model (plain JSON)."""
        from .. import __version__

        return {
            "format": FORMAT, "algo": self.algo_name, "policy": "NCPolicy",
            "hyperparameters": {k: getattr(self, k) for k in HYPERPARAMETERS},
            "share_parameters": self.share_parameters, "n_agents": self.n_agents, "comm_range": self.comm_range,
            "communication": self.communication, "consensus": self.consensus,
            "observation_space": encode_space(self.observation_space), "action_space": encode_space(self.action_space),
            "action_table": None if self.action_table is None else self.action_table.tolist(),
            "env_config": self.env_config, "num_timesteps": int(self.num_timesteps), "n_updates": self._n_updates,
            "timesteps_unit": "platoon steps", "sb3_cacc_version": __version__,
        }

    def save(self, path: PathLike) -> None:
        """A zip of ``sb3_cacc.json``, ``policy.pth`` and ``optimizer.pth`` (tensors only; no pickled
        objects), through :func:`sb3_cacc.model_zip.write_model_zip`: a path (``.zip`` added when
        missing, as SB3's save) is written atomically."""
        write_model_zip(path, self.metadata(), {WEIGHTS_NAME: save_tensors(self.policy.state_dict()),
                                                OPTIMIZER_NAME: save_tensors(self.optimizer.state_dict())})

    @classmethod
    def load(cls, path: PathLike, env: Any = None, device: str = "cpu", verbose: int = 0,
             **_ignored: Any) -> "NetworkedA2C":
        """Rebuild a saved model from its JSON and weights without unpickling (always safe).

        With ``env`` it can go on training (optimizer state and ``num_timesteps`` restored;
        ``learn(..., reset_num_timesteps=False)``).
        """
        return load_nc_model(path, env=env, device=device, verbose=verbose, expected=cls)

    def __repr__(self) -> str:
        return f"{self.algo_name}(n_agents={self.n_agents}, share_parameters={self.share_parameters}, " \
               f"action_type={self.action_type!r})"


class IA2C(NetworkedA2C):
    """Independent A2C: no communication, no consensus (each agent learns on its own spatially
    discounted reward, with the neighbours' fingerprints as inputs)."""

    algo_name = "IA2C"


class ConseNet(NetworkedA2C):
    """IA2C with per-agent networks whose critic parameters are averaged with the neighbours'
    after every update (Chu et al.'s ConseNet; Zhang et al. 2018's consensus update)."""

    algo_name = "ConseNet"
    consensus = True
    default_share_parameters = False


class NeurComm(NetworkedA2C):
    """Learned differentiable messages between neighbours: each agent's LSTM also reads its
    neighbours' encoded states and last hidden states (Chu et al.'s NeurComm, Fig. 2)."""

    algo_name = "NeurComm"
    communication = True


NC_CLASSES: dict[str, type[NetworkedA2C]] = {c.algo_name: c for c in (IA2C, ConseNet, NeurComm)}


def load_nc_model(path: PathLike, env: Any = None, device: str = "cpu", verbose: int = 0,
                  expected: type | None = None) -> NetworkedA2C:
    """Rebuild an IA2C / ConseNet / NeurComm zip from ``sb3_cacc.json`` and ``policy.pth``
    (``torch.load(weights_only=True)``; nothing is unpickled). ``ValueError`` for a zip that is not
    one, weights that are not plain tensors or do not fit, or an ``env`` with other spaces.
    ``NetworkedA2C.load`` is this; :func:`sb3_cacc.loading.load_model` loads any model for evaluation."""
    meta, files, label = read_entries(path, (WEIGHTS_NAME,), algos=class_names("nc"), optional=(OPTIMIZER_NAME,))
    if device == "auto":
        device = "cuda" if th.cuda.is_available() else "cpu"
    cls = NC_CLASSES[meta["algo"]]
    if expected is not None and expected is not NetworkedA2C and not issubclass(cls, expected):
        raise ValueError(f"{label} holds a {meta['algo']} model, not {expected.__name__}")
    try:
        hyper = {k: meta["hyperparameters"][k] for k in HYPERPARAMETERS if k in meta["hyperparameters"]}
        obs_space, act_space = decode_space(meta["observation_space"]), decode_space(meta["action_space"])
        n_agents, comm_range = int(meta["n_agents"]), int(meta.get("comm_range", 1))
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{label} cannot be rebuilt: {e}") from None
    if env is not None:
        check_env_spaces(obs_space, act_space, env, n_agents, bool(meta["share_parameters"]))
    model = cls(None, **hyper, device=device, verbose=verbose, n_agents=n_agents, comm_range=comm_range,
                observation_space=obs_space, action_space=act_space, env_config=meta.get("env_config"))
    try:
        model.policy.load_state_dict(load_tensors(files[WEIGHTS_NAME], label, WEIGHTS_NAME, device))
        if OPTIMIZER_NAME in files:
            model.optimizer.load_state_dict(load_tensors(files[OPTIMIZER_NAME], label, OPTIMIZER_NAME, device))
    except (RuntimeError, TypeError, KeyError, AttributeError) as e:
        raise ValueError(f"{label}: the weights do not fit the network described by {METADATA_NAME}: "
                         f"{str(e).splitlines()[0]}") from None
    model.num_timesteps, model._n_updates = int(meta.get("num_timesteps", 0)), int(meta.get("n_updates", 0))
    if env is not None:
        model.set_env(env)
    return model


load_model = load_nc_model
"""The old name of :func:`load_nc_model` (kept for existing code; not :func:`sb3_cacc.loading.load_model`)."""

__all__ = ["NetworkedA2C", "IA2C", "ConseNet", "NeurComm", "NC_CLASSES", "load_nc_model", "load_model",
           "build_from_config"]


def build_from_config(cfg: Any, env: Any, verbose: int = 0) -> NetworkedA2C:
    """The learner of a :class:`~sb3_cacc.run_config.TrainConfig` whose algo is ia2c/consenet/neurcomm."""
    a = cfg.a2c
    cls = learner(cfg.algo).load_class()
    kwargs = {k: getattr(a, k) for k in HYPERPARAMETERS}
    return cls(env, **kwargs, seed=cfg.seed, device=a.device, verbose=verbose)
