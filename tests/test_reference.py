"""The ``reference`` preset: the published code's network, its Monte-Carlo-return PPO, the MiniGrid observation
with both keys alike, and the preset wiring through ``load_config``, ``lsts train`` and ``lsts table``."""

from __future__ import annotations

import json
import os

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lsts_jax import cli
from lsts_jax.agents.networks import (
    NetworkConfig,
    ReferenceTorso,
    critic_labels,
    make_network,
)
from lsts_jax.agents.ppo import MC_STD_EPS, PPO, PPOConfig, Transition, mc_returns, normalise_per_edge
from lsts_jax.config import load_config, preset, preset_env_options
from lsts_jax.validation import check_config

REF_NET = NetworkConfig(arch="reference", conv_channels=(8, 16))


# ------------------------------------------------------------------------------------------------ network
@pytest.mark.parametrize("impl", ["matmul", "xla"])
def test_reference_network_shapes_and_parameter_count(impl):
    net = make_network(NetworkConfig(arch="reference", conv_channels=(8, 16), conv_impl=impl), 6)
    obs = jnp.zeros((5, 10, 10, 3), jnp.uint8)
    params = net.init(jax.random.PRNGKey(0), obs)
    logits, value = net.apply(params, obs)
    assert logits.shape == (5, 6) and value.shape == (5,)
    p = params["params"]
    assert set(p) == {"actor", "critic", "actor_head", "critic_head"}
    for tower in ("actor", "critic"):
        t = p[tower]
        assert t["Conv_0"]["kernel"].shape == (3, 3, 3, 8) and t["Conv_1"]["kernel"].shape == (3, 3, 8, 16)
        # 10x10 -> pool 5x5 -> pool 2x2: 16 * 2 * 2 = 64 features into Linear(64, 64), then Linear(64, 36)
        assert t["Dense_0"]["kernel"].shape == (64, 64) and t["Dense_1"]["kernel"].shape == (64, 36)
    assert p["actor_head"]["kernel"].shape == (36, 6) and p["critic_head"]["kernel"].shape == (36, 1)
    tower = (3 * 3 * 3 * 8 + 8) + (3 * 3 * 8 * 16 + 16) + (64 * 64 + 64) + (64 * 36 + 36)  # 7892
    assert sum(x.size for x in jax.tree.leaves(params)) == 2 * tower + (36 * 6 + 6) + (36 * 1 + 1) == 16043


def _identity_kernel(shape):
    """A 3x3 kernel passing input channel 0 to output channel 0 (centre tap), zero elsewhere."""
    k = np.zeros(shape, np.float32)
    k[1, 1, 0, 0] = 1.0
    return jnp.asarray(k)


@pytest.mark.parametrize("impl", ["matmul", "xla"])
def test_reference_torso_max_pools_twice(impl):
    """With convs that copy channel 0, the torso's features are relu then two 2x2/2 max-pools of the input
    (floor: the 5x5 map loses its last row and column), computed here by hand with numpy."""
    x = np.arange(100, dtype=np.float32).reshape(10, 10)
    x = (x * 37 % 101) - 50  # scrambled, half negative
    obs = jnp.asarray(x)[None, :, :, None]
    torso = ReferenceTorso(conv_channels=(1, 1), dense=(), conv_impl=impl)
    params = torso.init(jax.random.PRNGKey(0), obs)
    params = jax.tree_util.tree_map_with_path(
        lambda path, v: _identity_kernel(v.shape) if "kernel" in jax.tree_util.keystr(path) else jnp.zeros_like(v),
        params,
    )
    out = np.asarray(torso.apply(params, obs))
    r = np.maximum(x, 0)
    p1 = r.reshape(5, 2, 5, 2).max(axis=(1, 3))  # 5x5
    p2 = p1[:4, :4].reshape(2, 2, 2, 2).max(axis=(1, 3))  # 2x2
    assert out.shape == (1, 4)
    np.testing.assert_array_equal(out[0], p2.reshape(-1))
    # and the same through flax's own max_pool, as a second opinion
    np.testing.assert_array_equal(out, np.asarray(nn.max_pool(nn.max_pool(
        jnp.asarray(r)[None, :, :, None], (2, 2), (2, 2)), (2, 2), (2, 2))).reshape(1, -1))


def test_reference_network_rejects_flat_observations():
    net = make_network(REF_NET, 6)
    with pytest.raises(ValueError, match="network.arch=reference needs grid"):
        net.init(jax.random.PRNGKey(0), jnp.zeros((2, 11)))


def test_critic_labels_split_the_towers():
    net = make_network(REF_NET, 6)
    params = net.init(jax.random.PRNGKey(0), jnp.zeros((1, 10, 10, 3)))
    labels = critic_labels(params)
    assert set(jax.tree.leaves(labels["params"]["critic"])) == {"critic"}
    assert set(jax.tree.leaves(labels["params"]["critic_head"])) == {"critic"}
    assert set(jax.tree.leaves(labels["params"]["actor"])) == {"actor"}
    assert set(jax.tree.leaves(labels["params"]["actor_head"])) == {"actor"}


# ------------------------------------------------------------------------------------- Monte-Carlo returns
def test_mc_returns_by_hand_with_episode_ends_and_a_cut_segment():
    """T = 6 steps of 2 envs, gamma 0.5. Env 0: a segment ends at t=1 (reward 1 there), the next at t=4
    (reward 2 at t=3, nothing at its end), and a third starts at t=5 and is cut by the rollout's end with
    reward 4: no bootstrap, its return is that reward alone. Env 1: one segment, cut, reward 8 at t=2."""
    g = 0.5
    reward = jnp.array([[0, 0], [1, 0], [0, 8], [2, 0], [0, 0], [4, 0]], jnp.float32)
    done = jnp.array([[0, 0], [1, 0], [0, 0], [0, 0], [1, 0], [0, 0]], bool)
    ret = np.asarray(mc_returns(reward, done, g))
    env0 = [0 + g * 1, 1, 0 + g * (2 + g * 0), 2 + g * 0, 0, 4]
    env1 = [g * g * 8, g * 8, 8, 0, 0, 0]
    np.testing.assert_allclose(ret[:, 0], env0)
    np.testing.assert_allclose(ret[:, 1], env1)


def test_normalise_per_edge_by_hand():
    """Each edge's learning samples set its mean and std; other samples are transformed but not counted."""
    x = jnp.array([1.0, 3.0, 10.0, 20.0, 30.0, 100.0])
    edge = jnp.array([0, 0, 1, 1, 1, 0])
    learn = jnp.array([True, True, True, True, True, False])
    out = np.asarray(normalise_per_edge(x, edge, learn, 2))
    m0, s0 = 2.0, 1.0  # edge 0 over {1, 3}: population std 1
    m1, s1 = 20.0, np.sqrt(200 / 3)  # edge 1 over {10, 20, 30}
    want = [(1 - m0) / (s0 + MC_STD_EPS), (3 - m0) / (s0 + MC_STD_EPS), (10 - m1) / (s1 + MC_STD_EPS), 0.0,
            (30 - m1) / (s1 + MC_STD_EPS), (100 - m0) / (s0 + MC_STD_EPS)]
    np.testing.assert_allclose(out, want, rtol=1e-6)
    # an edge whose returns are all equal (no success yet) gets zeros, not a blow-up
    flat = np.asarray(normalise_per_edge(jnp.zeros(4), jnp.zeros(4, jnp.int32), jnp.ones(4, bool), 1))
    np.testing.assert_array_equal(flat, np.zeros(4))


def _tiny_rollout(T=6, B=2, E=1):
    obs = jax.random.randint(jax.random.PRNGKey(1), (T, B, 10, 10, 3), 0, 11).astype(jnp.uint8)
    reward = jnp.zeros((T, B)).at[3, 0].set(1.0).at[5, 1].set(0.5)
    done = jnp.zeros((T, B), bool).at[3, 0].set(True)
    return Transition(obs=obs, edge=jnp.zeros((T, B), jnp.int32) % E, learn=jnp.ones((T, B), bool),
                      action=jnp.zeros((T, B), jnp.int32), logp=jnp.full((T, B), -np.log(6.0)),
                      value=jnp.zeros((T, B)), reward=reward, done=done)


def test_mc_update_uses_normalised_returns_as_value_targets():
    """One full-batch epoch of ``advantage="mc"``: the update's value loss is 0.5 * mean (V - target)^2 and its
    policy loss the clipped objective with advantage = target - rollout value, where target = the
    hand-normalised MC returns (the metrics are measured at the parameters before the step)."""
    cfg = PPOConfig(num_envs=2, num_steps=6, update_epochs=1, num_minibatches=1, advantage="mc", gamma=0.9,
                    norm_adv=False, vf_clip=False, max_grad_norm=None, rollback_kl=None, network=REF_NET,
                    critic_lr=1e-3, lr=4e-4)
    ppo = PPO(cfg, 6, 1)
    traj = _tiny_rollout()
    traj = traj.replace(value=jnp.linspace(-0.5, 0.5, 12).reshape(6, 2))
    state = ppo.init(jax.random.PRNGKey(0), traj.obs[0, 0])
    g = np.asarray(mc_returns(traj.reward, traj.done, 0.9)).reshape(-1)
    target = (g - g.mean()) / (g.std() + MC_STD_EPS)
    flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), traj)
    logits, values = (np.asarray(v) for v in ppo.apply(state.params, flat.obs, flat.edge))
    logp = np.asarray(jax.nn.log_softmax(logits))[np.arange(12), 0]
    ratio = np.exp(logp - np.asarray(flat.logp))
    adv = target - np.asarray(flat.value)
    pg = -np.minimum(ratio * adv, np.clip(ratio, 0.8, 1.2) * adv)
    _, out = ppo.update(state, traj, jnp.zeros(2), jax.random.PRNGKey(2))
    np.testing.assert_allclose(float(out["vf_loss"][0]), 0.5 * np.mean((values - target) ** 2), rtol=1e-5)
    np.testing.assert_allclose(float(out["pg_loss"][0]), np.mean(pg), rtol=1e-5, atol=1e-7)


def test_separate_critic_learning_rate():
    """Adam's first step moves each parameter by about its lr: 1e-3 for the critic, 4e-4 for the actor."""
    cfg = PPOConfig(num_envs=2, num_steps=6, update_epochs=1, num_minibatches=1, advantage="mc", ent_coef=0.01,
                    norm_adv=False, vf_clip=False, max_grad_norm=None, rollback_kl=None, network=REF_NET,
                    critic_lr=1e-3, lr=4e-4, adam_eps=1e-8)
    ppo = PPO(cfg, 6, 1)
    traj = _tiny_rollout()
    state = ppo.init(jax.random.PRNGKey(0), traj.obs[0, 0])
    new, _ = ppo.update(state, traj, jnp.zeros(2), jax.random.PRNGKey(2))
    step = jax.tree.map(lambda a, b: float(jnp.max(jnp.abs(a - b))), new.params, state.params)["params"]
    assert max(jax.tree.leaves(step["critic_head"])) == pytest.approx(1e-3, rel=0.05)
    assert max(jax.tree.leaves(step["actor_head"])) == pytest.approx(4e-4, rel=0.05)


def test_critic_lr_needs_the_reference_network():
    with pytest.raises(ValueError, match="ppo.critic_lr needs network.arch=reference"):
        PPOConfig(critic_lr=1e-3)
    with pytest.raises(ValueError, match="ppo.advantage must be one of"):
        PPOConfig(advantage="td")


def test_gae_mode_is_unchanged_by_the_new_options():
    """The defaults (gae, value clip, grad clip) give the same update as before the options existed:
    vf_clip=True's loss equals the clipped formula."""
    cfg = PPOConfig(num_envs=2, num_steps=6, num_minibatches=1, network=REF_NET)
    assert cfg.advantage == "gae" and cfg.vf_clip and cfg.max_grad_norm == 0.5 and cfg.critic_lr is None
    ppo = PPO(cfg, 6, 1)
    traj = _tiny_rollout()
    state = ppo.init(jax.random.PRNGKey(0), traj.obs[0, 0])
    flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), traj)
    flat = flat.replace(value=jnp.linspace(-1, 1, 12))
    ret = jnp.linspace(1, -1, 12)
    v = ppo.apply(state.params, flat.obs, flat.edge)[1]
    v_clip = flat.value + jnp.clip(v - flat.value, -0.2, 0.2)
    want = 0.5 * jnp.mean(jnp.maximum((v - ret) ** 2, (v_clip - ret) ** 2))
    _, m = ppo.loss(state.params, flat, jnp.zeros(12), ret)
    np.testing.assert_allclose(float(m["vf_loss"][0]), float(want), rtol=1e-5)


# -------------------------------------------------------------------------------------------- the preset
def test_reference_preset_config():
    cfg = load_config("lsts", "doorkey", "reference")
    p = cfg.ppo
    assert (p.num_envs, p.num_steps, p.update_epochs, p.num_minibatches) == (1, 3000, 15, 1)
    assert (p.advantage, p.lr, p.critic_lr, p.ent_coef, p.gamma, p.clip_eps) == ("mc", 4e-4, 1e-3, 0.01, 0.99, 0.2)
    assert p.network.arch == "reference" and p.network.conv_channels == (8, 16)
    assert cfg.task.edge_budget == 500
    for algo in ("scratch", "gsrs", "tscl", "dirl"):  # every PPO row learns with the reference learner
        assert load_config(algo, "doorkey", "reference").ppo == p
    for env in ("doorkey", "search_rescue"):  # the host-side checks (finite floats, counter ranges) pass too
        check_config(preset("reference", env), x64=False)
    assert preset_env_options("reference", "doorkey") == {"obs_mode": "minigrid", "key_colours": "same"}
    assert preset_env_options("reference", "search_rescue") == {"obs_mode": "minigrid"}  # one key: no colours
    assert preset_env_options("quick", "doorkey") == {}
    with pytest.raises(ValueError, match="reference"):
        load_config("lsts", "nav", "reference")
    with pytest.raises(ValueError, match="quick or paper"):
        load_config("lsts", "panda_push2", "reference")


def test_config_show_names_the_preset(capsys):
    assert cli.main(["config", "show", "--preset", "reference"]) == 0
    out = capsys.readouterr().out
    assert "--preset reference" in out and "ppo.advantage" in out and "normalised Monte-Carlo" in out


def _table_args(*extra):
    return cli.build_parser().parse_args(["table", "--algos", "lsts,scratch", "--seeds", "1", *extra])


def test_table_plan_applies_preset_env_options_and_keeps_one_env():
    algos, seeds, configs, plan = cli.table_plan(_table_args("--preset", "reference"))
    assert plan["env_options"] == {"obs_mode": "minigrid", "key_colours": "same"}
    # the full table's GPU env batches are not applied to the reference learner; budget and K are
    assert configs["scratch"].ppo.num_envs == 1 and configs["scratch"].budget == 50_000_000
    _, _, configs, plan = cli.table_plan(_table_args("--preset", "reference", "--env-set", "key_colours=distinct",
                                                     "--set", "scratch.ppo.num_envs=4"))
    assert plan["env_options"] == {"obs_mode": "minigrid", "key_colours": "distinct"}  # --env-set wins
    assert configs["scratch"].ppo.num_envs == 4 and configs["lsts"].ppo.num_envs == 1
    with pytest.raises(cli.CLIError, match="--env-set: unknown option 'colour'"):
        cli.table_plan(_table_args("--env-set", "colour=same"))


def test_table_resume_with_other_env_options_is_refused(tmp_path, capsys):
    out = tmp_path / "t"
    out.mkdir()
    (out / "results.json").write_text(json.dumps({"env": "doorkey", "env_options": {"obs_mode": "onehot"},
                                                  "spec": "x", "seeds": [0], "results": {}}))
    code = cli.main(["table", "--quick", "--algos", "scratch", "--seeds", "1", "--out", str(out), "--resume",
                     "--no-progress", "--env-set", "obs_mode=minigrid"])
    assert code == 2
    assert "different env_options" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------ smoke runs
@pytest.mark.slow
def test_train_and_table_run_end_to_end_under_the_reference_preset(tmp_path, capsys):
    run = tmp_path / "run"
    assert cli.main(["train", "--env", "doorkey", "--preset", "reference", "--seeds", "1", "--set", "budget=6000",
                     "--set", "chunk_iterations=1", "--eval-episodes", "2", "--out", str(run),
                     "--no-progress"]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["env_options"] == {"obs_mode": "minigrid", "key_colours": "same"}
    assert summary["config"]["ppo"]["advantage"] == "mc"
    assert summary["seeds"][0]["interactions"] == 6000  # two 3000-step iterations of one env
    table = tmp_path / "table"
    assert cli.main(["table", "--preset", "reference", "--quick", "--algos", "lsts,scratch", "--seeds", "1",
                     "--set", "budget=6000", "--set", "chunk_iterations=1", "--eval-episodes", "2",
                     "--out", str(table), "--no-progress"]) == 0
    results = json.loads((table / "results.json").read_text())
    assert set(results["results"]) == {"lsts", "scratch"}
    assert results["env_options"] == {"obs_mode": "minigrid", "key_colours": "same"}
    assert results["settings"]["preset"] == "reference"
    for row in results["results"].values():
        assert row["config"]["ppo"]["network"]["arch"] == "reference"
        assert row["seeds"][0]["interactions"] == 6000
    assert os.path.exists(table / "table.md")
