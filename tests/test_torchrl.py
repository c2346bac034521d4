"""TorchRL as an outside client: its PettingZoo wrapper derives specs from reset() and checks them (issue 29).

Needs ``pip install 'sb3_cacc[torchrl]'`` (in the ``test`` extra, so CI runs it); skipped otherwise.
"""

from __future__ import annotations

import pytest

pytest.importorskip("torchrl", reason="torchrl is not installed (pip install 'sb3_cacc[torchrl]')")

from torchrl.envs.libs.pettingzoo import PettingZooWrapper  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from sb3_cacc.envs import parallel_env  # noqa: E402

SETTINGS = {
    "plain": dict(delay=0.0),
    "delayed-filtered": dict(delay=0.5, ovm_filter=True, sensor_delay=0.2, comm_delay=0.1),
    "max_delay": dict(delay=0.3, ovm_filter=True, max_delay=1.0),
}


@pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")
@pytest.mark.parametrize("kwargs", SETTINGS.values(), ids=SETTINGS.keys())
def test_torchrl_check_env_specs_and_rollout(kwargs):
    env = PettingZooWrapper(env=parallel_env(n_vehicles=3, **kwargs), seed=0)
    check_env_specs(env)
    td = env.rollout(200, break_when_any_done=False)  # episodes end (collisions, horizon) and reset inside
    assert td.batch_size == (200,)
    assert env.group_map == {"cav": ["cav_0", "cav_1", "cav_2"]}  # one group, named by the agents' prefix
    for key in ("headway", "velocity", "acceleration", "command", "collision"):
        assert td["next", "cav", "info", key].shape == (200, 3)
