"""Bring your own env: ``envs_jax.labelled`` on a stock gymnax env, trained by LSTS end to end; ``resolve``."""

from __future__ import annotations

import json
import os
import sys
import types

import gymnax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_jax
from envs_jax import registry
from envs_jax.core import LabelledEnv, NodeStartEnv
from envs_jax.labelling import LabelledGymnaxEnv
from lsts_jax import teacher as teacher_lib
from lsts_jax.agents.networks import NetworkConfig
from lsts_jax.agents.ppo import PPOConfig
from lsts_jax.curricula.lsts import LSTSConfig
from lsts_jax.spec import parse_spec
from lsts_jax.tasks import EdgeTaskEnv, TaskConfig

TINY = LSTSConfig(
    ppo=PPOConfig(num_envs=8, num_steps=8, update_epochs=1, num_minibatches=2, network=NetworkConfig(hidden=16)),
    teacher=teacher_lib.TeacherConfig(episodes_per_step=4, window=8),
    budget=8 * 8 * 12,
    chunk_iterations=3,
)


def car_positions(state, params):
    """MountainCar's propositions: left = back up the left slope, right = well up the right one."""
    return jnp.stack([state.position < -0.9, state.position > 0.2])


def make_car():
    """The README example's env: a stock gymnax env plus two propositions and a spec over them."""
    base, params = gymnax.make("MountainCar-v0")
    env = envs_jax.labelled(base, ("left", "right"), car_positions, default_spec="left ; right")
    return env, params


def train_once(env, params, spec, out):
    """LSTS through the public API, as the README's own-env example runs it."""
    import lsts_jax as L

    algo = L.make_algo("lsts", TINY, env, params, spec)
    return L.train(algo, seeds=[0, 1], out=out, env_name="mountaincar", eval_episodes=4, progress=False)


def test_labelled_stock_gymnax_env_is_an_lsts_env():
    env, params = make_car()
    assert isinstance(env, LabelledEnv) and not isinstance(env, NodeStartEnv)
    assert env.propositions == ("left", "right") and env.num_actions == 3 and env.name == "MountainCar-v0"
    obs, state = env.reset_env(jax.random.PRNGKey(0), params)
    assert obs.shape == (2,) and not env.labels(state, params).any()
    # labels are the function's value on the env's own states; gymnax's auto-resetting step still works
    np.testing.assert_array_equal(env.labels(state.replace(position=jnp.float32(-1.0)), params), [True, False])
    np.testing.assert_array_equal(env.labels(state.replace(position=jnp.float32(0.3)), params), [False, True])
    o2, s2, r, term, trunc, info = jax.jit(env.step)(jax.random.PRNGKey(1), state, 2, params)
    assert o2.shape == (2,) and float(r) == -1.0 and not bool(term)
    # the edge-task layer reads it as it reads the gridworlds
    spec = parse_spec(env.default_spec)
    task_env = EdgeTaskEnv(env, params, spec.arrays, TaskConfig())
    assert task_env.num_actions == 3


def test_readme_example_trains_lsts_end_to_end(tmp_path):
    env, params = make_car()
    summary = train_once(env, params, parse_spec(env.default_spec), str(tmp_path))
    assert summary["env"] == "mountaincar" and summary["spec"] == "left ; right"
    assert [s["seed"] for s in summary["seeds"]] == [0, 1]
    for s in summary["seeds"]:
        assert s["interactions"] >= TINY.budget and 0.0 <= s["success_rate"] <= 1.0
    with open(os.path.join(tmp_path, "summary.json")) as f:
        assert json.load(f)["spec"] == "left ; right"


def test_node_starts_and_validation():
    base, params = gymnax.make("MountainCar-v0")

    def start(key, params, seen):  # after "left": the car stands on the left slope
        obs, state = base.reset_env(key, params)
        state = state.replace(position=jnp.where(seen[0], -1.0, state.position))
        return base.get_obs(state), state

    env = envs_jax.labelled(base, ("left", "right"), car_positions, reset_to_props=start)
    assert isinstance(env, NodeStartEnv) and env.default_spec is None
    _, s = env.reset_to_props(jax.random.PRNGKey(0), params, jnp.array([True, False]))
    assert bool(env.labels(s, params)[0])
    with pytest.raises(ValueError, match=r"bool\[2\].*got float32\[2\]"):
        envs_jax.labelled(base, ("left", "right"), lambda s, p: jnp.stack([s.position, s.velocity]))
    with pytest.raises(ValueError, match=r"bool\[3\]"):
        envs_jax.labelled(base, ("a", "b", "c"), car_positions)
    with pytest.raises(ValueError, match="spec atoms"):
        envs_jax.labelled(base, ("left side",), car_positions)
    with pytest.raises(ValueError, match="distinct"):
        envs_jax.labelled(base, ("a", "a"), car_positions)
    with pytest.raises(ValueError, match="gymnax environment"):
        envs_jax.labelled(object(), ("a",), car_positions)


@pytest.fixture
def user_module(monkeypatch):
    """A user's module ``my_envs`` with an instance, a pair, a class and factories."""
    mod = types.ModuleType("my_envs")
    base, params = gymnax.make("MountainCar-v0")
    env = envs_jax.labelled(base, ("left", "right"), car_positions, default_spec="left ; right")
    mod.car = env
    mod.car_pair = (env, params.replace(max_steps_in_episode=50))
    mod.make_car = lambda steps=200: (env, params.replace(max_steps_in_episode=steps))
    mod.make_bare = lambda: base
    mod.ns = types.SimpleNamespace(car=env)

    class Car(LabelledGymnaxEnv):
        def __init__(self):
            super().__init__(base, ("left", "right"), car_positions, "left ; right")

    mod.Car = Car
    monkeypatch.setitem(sys.modules, "my_envs", mod)
    return mod


def test_resolve_names_ids_and_module_attr(user_module):
    env, params = registry.resolve("doorkey")
    assert env.propositions[0] == "Key1" and params.max_steps_in_episode == 500
    assert type(registry.resolve("lsts/DoorKey-v0")[0]) is type(env)
    assert registry.resolve("doorkey", max_steps_in_episode=9)[1].max_steps_in_episode == 9
    env, params = registry.resolve("my_envs:car")
    assert env is user_module.car and params.max_steps_in_episode == 200
    assert registry.resolve("my_envs:car_pair")[1].max_steps_in_episode == 50
    assert registry.resolve("my_envs:make_car", steps=30)[1].max_steps_in_episode == 30
    assert registry.resolve("my_envs:ns.car")[0] is user_module.car
    assert isinstance(registry.resolve("my_envs:Car")[0], user_module.Car)


@pytest.mark.parametrize(
    ("name", "match"),
    [
        ("dorkey", "unknown environment 'dorkey'; allowed: doorkey"),
        ("no_such_module_xyz:env", "cannot import module 'no_such_module_xyz'"),
        ("my_envs:nope", "my_envs has no attribute 'nope'"),
        ("my_envs:ns.nope", r"my_envs\.ns has no attribute 'nope'"),
        ("my_envs:", "expected 'module:attr'"),
        ("my_envs:make_bare", "without propositions and labels; wrap a gymnax env with envs_jax.labelled"),
        ("my_envs:make_car:x", "has no attribute"),
    ],
)
def test_resolve_errors_are_one_line(user_module, name, match):
    with pytest.raises(ValueError, match=match) as e:
        registry.resolve(name)
    assert "\n" not in str(e.value)


def test_resolve_rejects_options_an_instance_cannot_take(user_module):
    with pytest.raises(ValueError, match="takes no options"):
        registry.resolve("my_envs:car", steps=3)
    with pytest.raises(ValueError, match="calling make_car failed"):
        registry.resolve("my_envs:make_car", nope=1)
