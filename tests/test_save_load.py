"""Saved models: SB3 round trip, safe (non-unpickling) loading, other platoon sizes, resuming."""

import base64
import io
import json
import pickle
import zipfile

import numpy as np
import pytest
import torch as th
from conftest import PAPER_RULE, TINY_ATTENTION, TINY_ENV, TINY_MLP

from sb3_cacc import MADDPG, MATD3
from sb3_cacc.envs import make_vec_env
from sb3_cacc.matd3 import read_metadata, safe_load

CASES = [
    (MATD3, "AttentionPolicy", True),
    (MATD3, "AttentionPolicy", False),
    (MATD3, "MlpPolicy", True),
    (MATD3, "MlpPolicy", False),
    (MADDPG, "MlpPolicy", True),
]


def trained(cls, policy, share, env=None, steps=80):
    env = env if env is not None else make_vec_env(seed=0, **TINY_ENV)
    kwargs = TINY_ATTENTION if policy == "AttentionPolicy" else TINY_MLP
    model = cls(policy, env, learning_starts=40, batch_size=16, share_parameters=share, policy_kwargs=kwargs,
                seed=0, device="cpu", **PAPER_RULE)
    return model.learn(steps)


def same_parameters(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(th.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("cls,policy,share", CASES, ids=[f"{c.__name__}-{p}-{'shared' if s else 'per-agent'}"
                                                         for c, p, s in CASES])
def test_round_trip(tmp_path, cls, policy, share):
    model = trained(cls, policy, share)
    env = model.get_env()
    obs = env.reset()
    actions = model.predict(obs, deterministic=True)[0]
    model.save(tmp_path / "model")  # SB3 adds .zip
    path = tmp_path / "model.zip"

    loaded = cls.load(path, env=env, device="cpu")
    assert same_parameters(model.policy.state_dict(), loaded.policy.state_dict())
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], actions)
    assert loaded.num_timesteps == model.num_timesteps and loaded.n_agents == 3

    safe = safe_load(path, env=env)
    assert same_parameters(model.policy.state_dict(), safe.policy.state_dict())
    np.testing.assert_array_equal(safe.predict(obs, deterministic=True)[0], actions)

    meta = read_metadata(path)
    assert meta == safe.metadata
    assert {k: meta[k] for k in ("format", "algo", "policy", "share_parameters", "n_agents", "num_timesteps")} == {
        "format": 1, "algo": cls.__name__, "policy": policy, "share_parameters": share, "n_agents": 3,
        "num_timesteps": 80}
    assert meta["env_config"]["n_vehicles"] == 3 and meta["env_config"]["ovm_filter"] is True
    assert meta["observation_space"]["token_layout"]["n_tokens"] == 3
    assert meta["action_space"]["high"] == [1.0, 1.0, 2.0]

    updates = loaded._n_updates
    loaded.learn(40, reset_num_timesteps=False)  # learning continues after load
    assert loaded.num_timesteps == 120 and loaded._n_updates > updates
    assert not same_parameters(model.policy.state_dict(), loaded.policy.state_dict())


def test_shared_policy_acts_on_another_platoon_size(tmp_path):
    model = trained(MATD3, "AttentionPolicy", True)
    model.save(tmp_path / "m.zip")
    big = make_vec_env(seed=1, **{**TINY_ENV, "n_vehicles": 5})
    obs = big.reset()
    loaded = MATD3.load(tmp_path / "m.zip", env=big, device="cpu")
    safe = safe_load(tmp_path / "m.zip", env=big)
    a = loaded.predict(obs, deterministic=True)[0]
    assert a.shape == (10, 3)
    np.testing.assert_array_equal(a, safe.predict(obs)[0])
    np.testing.assert_array_equal(a, model.predict(obs, deterministic=True)[0])  # the same shared actor
    with pytest.raises(ValueError, match="built for platoons of 3 agents; the env's platoons have 5"):
        loaded.learn(10)


def test_per_agent_model_refuses_another_platoon_size(tmp_path):
    trained(MATD3, "MlpPolicy", False).save(tmp_path / "m.zip")
    big = make_vec_env(seed=1, **{**TINY_ENV, "n_vehicles": 5})
    with pytest.raises(ValueError, match="per-agent parameters for 3 agents"):
        safe_load(tmp_path / "m.zip", env=big)
    with pytest.raises(ValueError, match="per-agent parameters for 3 agents"):
        MATD3.load(tmp_path / "m.zip", env=big)


def test_replay_buffer_round_trip_and_resume(tmp_path):
    model = trained(MATD3, "MlpPolicy", True)
    model.save(tmp_path / "m.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = MATD3.load(tmp_path / "m.zip", env=make_vec_env(seed=0, **TINY_ENV), device="cpu")
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    buf, old = loaded.replay_buffer, model.replay_buffer
    assert buf.pos == old.pos and buf.n_agents == 3 and np.array_equal(buf.observations, old.observations)
    assert loaded.replay_buffer.sample(8).observations.shape == (8, 3, old.obs_shape[0])
    updates, episodes = loaded._n_updates, loaded._episode_num
    loaded.learn(60, reset_num_timesteps=False)
    assert loaded.num_timesteps == 140
    assert loaded._n_updates == updates + 60  # the buffer is full enough: training starts at once
    assert loaded._episode_num >= episodes
    assert loaded.replay_buffer.pos == (old.pos + 30) % loaded.replay_buffer.buffer_size


def test_mismatched_spaces_name_both(tmp_path):
    trained(MATD3, "MlpPolicy", True).save(tmp_path / "m.zip")
    other = make_vec_env(seed=0, **{**TINY_ENV, "delay": 0.0})  # no pending commands: narrower tokens
    with pytest.raises(ValueError, match=r"token_dim=11.*token_dim=6"):
        safe_load(tmp_path / "m.zip", env=other)
    with pytest.raises(ValueError,
                       match=r"TokenBox\(n_tokens=3, token_dim=11\) != TokenBox\(n_tokens=3, token_dim=6\)"):
        MATD3.load(tmp_path / "m.zip", env=other)


def test_not_a_model(tmp_path):
    (tmp_path / "junk.zip").write_bytes(b"not a zip at all")
    with pytest.raises(ValueError, match="junk.zip is not a valid sb3_cacc model zip"):
        safe_load(tmp_path / "junk.zip")
    with zipfile.ZipFile(tmp_path / "plain.zip", "w") as z:
        z.writestr("data", "{}")
    with pytest.raises(ValueError, match=r"plain.zip is not an sb3_cacc model \(an SB3 model without sb3_cacc meta"):
        read_metadata(tmp_path / "plain.zip")
    trained(MATD3, "MlpPolicy", True).save(tmp_path / "m.zip")
    raw = (tmp_path / "m.zip").read_bytes()
    (tmp_path / "cut.zip").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match="cut.zip is not an? (valid )?sb3_cacc model"):
        safe_load(tmp_path / "cut.zip")


class WritesFile:
    """Unpickling this writes a file: what a crafted model zip can do to SB3's load."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (exec, (f"open({self.path!r}, 'w').write('pwned')",))


def rewrite(src, dst, **entries):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for name in zin.namelist():
            zout.writestr(name, entries.get(name, zin.read(name)))


def test_crafted_zip_never_runs(tmp_path):
    model = trained(MATD3, "AttentionPolicy", True)
    model.save(tmp_path / "m.zip")
    marker = tmp_path / "pwned.txt"
    obs = model.get_env().reset()

    # 1. a pickled object in SB3's "data" entry: safe_load ignores "data" and evaluates the weights
    with zipfile.ZipFile(tmp_path / "m.zip") as z:
        data = json.loads(z.read("data"))
    payload = base64.b64encode(pickle.dumps(WritesFile(marker))).decode()
    data["policy_class"] = {":type:": "<class 'type'>", ":serialized:": payload}
    rewrite(tmp_path / "m.zip", tmp_path / "evil.zip", data=json.dumps(data))
    safe = safe_load(tmp_path / "evil.zip")
    np.testing.assert_array_equal(safe.predict(obs)[0], model.predict(obs, deterministic=True)[0])
    assert not marker.exists()
    with pytest.raises(Exception):  # noqa: B017 -- the threat is real: SB3's full load runs the payload
        MATD3.load(tmp_path / "evil.zip")
    assert marker.exists()
    marker.unlink()

    # 2. a pickled object as the weights: refused with a clear error, nothing runs
    rewrite(tmp_path / "m.zip", tmp_path / "evil2.zip", **{"policy.pth": pickle.dumps(WritesFile(marker))})
    with pytest.raises(ValueError, match="refusing policy.pth, it is not plain tensor data"):
        safe_load(tmp_path / "evil2.zip")
    assert not marker.exists()

    # 3. a class name in the JSON that is not on the allow-list
    meta = read_metadata(tmp_path / "m.zip")
    meta["policy_kwargs"]["activation_fn"] = {"__class__": "os.system"}
    rewrite(tmp_path / "m.zip", tmp_path / "evil3.zip", **{"sb3_cacc.json": json.dumps(meta)})
    with pytest.raises(ValueError, match="not on the allow-list"):
        safe_load(tmp_path / "evil3.zip")


def test_save_to_a_stream():
    model = trained(MADDPG, "MlpPolicy", True, steps=50)
    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    assert safe_load(buffer).metadata["algo"] == "MADDPG"
