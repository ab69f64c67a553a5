"""``gymnasium.make("lsts/DoorKey-v0")``: registration on import, Gymnasium's API and checker, labels."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs_jax
from envs_jax import registry

EAST, RIGHT, FORWARD, PICKUP = 0, 1, 2, 3


def test_import_registers_every_gymnax_style_env_once():
    ids = envs_jax.register_gymnasium()  # idempotent: import already registered them
    assert ids == ["lsts/DoorKey-v0", "lsts/SearchRescue-v0", "lsts/Nav-v0"]
    assert all(i in gymnasium.registry for i in ids)
    assert registry.entry("lsts/DoorKey-v0").cli_name == "doorkey"  # the registry knows the id too


def test_doorkey_make_reset_step_reaches_key1_and_truncates():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium's passive checker warns on any API mismatch
        env = gymnasium.make("lsts/DoorKey-v0", max_steps_in_episode=12)
        obs, info = env.reset(seed=3)
        assert obs.shape == (10, 10, 16) and obs.dtype == np.uint8 and env.observation_space.contains(obs)
        props = env.unwrapped.propositions
        assert props == ("Key1", "Key2", "Door", "Goal", "Lava") and not info["labels"].any()
        # from the start (1, 7) face east, walk to (6, 7) and pick up Key1 at (7, 7)
        heading = int(np.argmax(obs[7, 1, 10:14]))
        plan = [RIGHT] * ((EAST - heading) % 4) + [FORWARD] * 5 + [PICKUP]
        for a in plan:
            obs, reward, terminated, truncated, info = env.step(a)
            assert isinstance(reward, float) and isinstance(terminated, bool) and isinstance(truncated, bool)
        assert info["labels"][props.index("Key1")] and not terminated and not truncated
        for _ in range(12 - len(plan)):
            obs, reward, terminated, truncated, info = env.step(RIGHT)
        assert truncated and not terminated and reward == 0.0  # the env's own step budget T


def test_same_seed_same_episode_and_gymnasium_checker():
    env = gymnasium.make("lsts/SearchRescue-v0")
    first = [env.reset(seed=7)[0]] + [env.step(a)[0] for a in (2, 0, 2)]
    again = [env.reset(seed=7)[0]] + [env.step(a)[0] for a in (2, 0, 2)]
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    check_env(env.unwrapped, skip_render_check=True)


def test_rgb_array_render_and_bad_render_mode():
    env = gymnasium.make("lsts/DoorKey-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape[2] == 3 and frame.shape[0] == frame.shape[1]
    nav = gymnasium.make("lsts/Nav-v0", render_mode="rgb_array")
    obs, info = nav.reset(seed=0)
    assert obs.dtype == np.float32 and nav.unwrapped.propositions == ("Key1", "Key2", "Goal", "Lava")
    top = nav.render()
    assert top.dtype == np.uint8 and top.ndim == 3 and top.shape[2] == 3 and top.std() > 0
    with pytest.raises(ValueError, match="render_mode"):
        gymnasium.make("lsts/DoorKey-v0", render_mode="human")
