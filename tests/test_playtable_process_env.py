"""PlayTableProcessVecEnv: the play table's envs in worker processes give the in-process batch's rollouts."""

import numpy as np
import pytest

from dynaguide.envs.playtable.config import PlayTableConfig
from dynaguide.envs.playtable.process_vec_env import PlayTableProcessVecEnv
from dynaguide.envs.playtable.vec_env import PlayTableVecEnv


def test_workers_step_the_same_envs_in_the_same_order():
    config = PlayTableConfig(image_size=64, max_steps=6)
    local, pooled = PlayTableVecEnv(3, config), PlayTableProcessVecEnv(3, config, workers=2)
    try:
        assert [len(s) for s in pooled.shares] == [2, 1]
        targets = ["drawer_open", None, "door_left"]
        a, b = local.reset([5, 6, 7], targets), pooled.reset([5, 6, 7], targets)
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
        rng = np.random.default_rng(0)
        for step in range(6):
            actions = rng.uniform(-1, 1, (3, local.action_dim)).astype(np.float32)
            observe = step % 2 == 1  # the workers skip the same renders
            (oa, da, ba), (ob, db, bb) = local.step(actions, observe), pooled.step(actions, observe)
            assert all(np.array_equal(oa[k], ob[k]) for k in oa)
            assert np.array_equal(da, db) and ba == bb
        assert np.array_equal(local.render(), pooled.render())
        assert np.array_equal(local.valid, pooled.valid) and local.first_behaviours == pooled.first_behaviours
        with pytest.raises(ValueError, match="one seed per env"):
            pooled.reset([1, 2])
        with pytest.raises(ValueError, match="unknown target behaviour"):
            pooled.set_targets("fly")
        with pytest.raises(AttributeError, match="no_such"):  # a worker's error is raised in the caller
            pooled._call("no_such")
        assert pooled.reset([5, 6, 7])["image"].shape[0] == 3  # and the workers still serve
    finally:
        local.close()
        pooled.close()
    with pytest.raises(ValueError, match="workers must be an integer"):
        PlayTableProcessVecEnv(2, config, workers=0)
