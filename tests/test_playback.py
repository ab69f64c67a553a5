"""Saved runs back in memory (lsts_jax.playback, lsts eval / render): a run directory rebuilds the run with
bit-identical policies, reproduces summary.json's success rates, and renders its chain."""

from __future__ import annotations

import json
import shutil

import jax
import numpy as np
import pytest
from PIL import Image

from envs_jax.gridworld import from_ascii, standing_on
from lsts_jax import policies
from lsts_jax import teacher as teacher_lib
from lsts_jax.agents.networks import NetworkConfig
from lsts_jax.agents.ppo import PPOConfig
from lsts_jax.algorithms import make_algo
from lsts_jax.cli import main
from lsts_jax.config import from_dict, preset, to_dict
from lsts_jax.curricula.lsts import LSTSConfig
from lsts_jax.curricula.lsts_her import LSTSHERConfig
from lsts_jax.driver import train
from lsts_jax.playback import RunLoadError, load_run, render_states
from lsts_jax.spec import parse_spec
from lsts_jax.tasks import TaskConfig

# A corridor whose goal random policies find: the chain succeeds in some episodes and fails in others, so
# reproducing the success rate is not a comparison of zeros.
CORRIDOR = "#####\n#A.G#\n#####"
TINY = LSTSConfig(
    ppo=PPOConfig(num_envs=8, num_steps=8, update_epochs=1, num_minibatches=2, network=NetworkConfig(hidden=16)),
    teacher=teacher_lib.TeacherConfig(episodes_per_step=8, window=8, threshold=0.1),
    task=TaskConfig(edge_budget=20),
    budget=8 * 8 * 30,
    chunk_iterations=10,
)


def corridor():
    return from_ascii(CORRIDOR, {"G": "goal"}, {"Goal": standing_on("goal")}, spec="Goal", success="Goal")


@pytest.fixture(scope="module")
def saved_dir(tmp_path_factory):
    env = corridor()
    out = tmp_path_factory.mktemp("corridor")
    algo = make_algo("lsts", TINY, env, env.default_params, parse_spec("Goal"))
    summary, host = train(algo, env_name="corridor", seeds=[0, 1],
                          out=str(out), eval_episodes=32, progress=False, return_state=True)
    return out, summary, host


def test_config_round_trips_through_summary_json():
    for env in ("doorkey", "nav", "panda_push2"):
        for name in ("quick", "paper"):
            c = preset(name, env)
            for cfg in (c, c.with_ct(True)) if isinstance(c, LSTSConfig) else (c,):
                template = LSTSHERConfig() if env == "panda_push2" else LSTSConfig()
                assert from_dict(template, json.loads(json.dumps(to_dict(cfg)))) == cfg
    with pytest.raises(ValueError, match="unknown config field 'ppo.lrr'"):
        from_dict(LSTSConfig(), {"ppo": {"lrr": 1.0}})
    with pytest.raises(ValueError, match="budget"):  # validated like any config
        from_dict(LSTSConfig(), {"budget": 0})


def test_saved_run_has_the_trained_policies_and_reproduces_the_summary(saved_dir):
    out, summary, host = saved_dir
    assert any(s["converged"] for s in summary["seeds"])
    rates = [s["success_rate"] for s in summary["seeds"] if s["converged"]]
    assert any(0 < r < 1 for r in rates), rates  # not a comparison of zeros (or ones)
    saved = load_run(out, env=corridor())
    assert saved.source.endswith("policies.msgpack") and saved.config == TINY and saved.seeds == [0, 1]
    for a, b in ((saved.state.learner.params, host.learner.params), (saved.state.teacher, host.teacher)):
        jax.tree.map(np.testing.assert_array_equal, a, b)
    main_ev, greedy_ev = saved.evaluate()
    for i, s in enumerate(summary["seeds"]):
        assert float(main_ev.success_rate[i]) == pytest.approx(s["success_rate"], abs=1e-6)
        assert float(greedy_ev.success_rate[i]) == pytest.approx(s["success_rate_greedy"], abs=1e-6)
    # without policies.msgpack (a run saved before it existed) the latest checkpoint serves
    old = out.parent / "no_policies"
    shutil.copytree(out, old)
    (old / "policies.msgpack").unlink()
    from_ckpt = load_run(old, env=corridor())
    assert "checkpoints" in from_ckpt.source
    jax.tree.map(np.testing.assert_array_equal, from_ckpt.state.learner.params, host.learner.params)
    # the policies file is the policies only: far smaller than the state
    assert (out / "policies.msgpack").stat().st_size < sum(x.nbytes for x in jax.tree.leaves(host)) / 2


def test_episode_frames_follow_the_chain(saved_dir):
    out, summary, _ = saved_dir
    saved = load_run(out, env=corridor())
    seed = next(s["seed"] for s in summary["seeds"] if s["converged"])
    outcomes = set()
    for k in range(12):
        ep = saved.episode(seed, jax.random.PRNGKey(k))
        assert ep.learned and len(ep.nodes) == len(ep.states) >= 2
        assert len(ep.states) - 1 <= TINY.task.edge_budget
        at_goal = bool(saved.env.labels(ep.states[-1], saved.env.default_params)[0])
        assert ep.accepted == at_goal and (ep.nodes[-1] == 1) == ep.accepted
        outcomes.add(ep.accepted)
    assert outcomes == {True, False}  # sampled policies: some episodes reach the goal in time, some do not
    # the one edge's own episodes: the same steps as the chain's (edge 0 is the chain), outcome named
    for k in range(4):
        chain, own = saved.episode(seed, jax.random.PRNGKey(k)), saved.episode(seed, jax.random.PRNGKey(k), edge=0)
        assert own.edge == 0 and own.outcome == ("success" if chain.accepted else "timeout")
        assert len(own.states) == len(chain.states) and own.nodes == chain.nodes
    counts = saved.edge_outcomes(seed, episodes=16)  # the one edge, 16 episodes of its own, by outcome
    assert len(counts) == 1 and sum(counts[0].values()) == 16
    assert counts[0]["success"] > 0 and counts[0]["timeout"] > 0  # sampled policies: both happen
    assert counts[0]["broken"] == counts[0]["rollin_failed"] == 0  # no constraint, no roll-in from q0
    with pytest.raises(RunLoadError, match="edge must be one of 0 \\(q0->q1 Goal\\); got 3"):
        saved.episode(seed, jax.random.PRNGKey(0), edge=3)
    frames, view = saved.frames(ep, tile_size=4)
    assert view == "grid" and len(frames) == len(ep.states) and frames[0].shape == (3 * 4, 5 * 4, 3)
    with pytest.raises(RunLoadError, match="seed 7 is not in this run; its seeds: 0, 1"):
        saved.episode(7, jax.random.PRNGKey(0))


def test_panda_frames_without_gl_fall_back_to_the_sketch(monkeypatch):
    import envs_jax.panda.sketch as sketch

    class NoGL:
        mj_model = object()

        def render(self, states, height, width):
            raise RuntimeError("gladLoadGL error")

    monkeypatch.setattr(sketch, "sketch_frames", lambda env, states, titles: [np.zeros((2, 2, 3), np.uint8)] * 3)
    frames, view = render_states(NoGL(), None, [object()] * 3)
    assert view == "sketch" and len(frames) == 3
    with pytest.raises(RunLoadError, match="needs an OpenGL context .*MUJOCO_GL=egl.*view sketch"):
        render_states(NoGL(), None, [object()], view="mujoco")
    with pytest.raises(RunLoadError, match="view must be one of auto, mujoco, sketch"):
        render_states(NoGL(), None, [object()], view="gl")


def test_nav_frames_are_the_arena_from_above():
    from envs_jax.registry import make

    env, params = make("nav")
    _, s = env.reset(jax.random.PRNGKey(0), params)
    frames, view = render_states(env, params, [s, s])
    assert view == "nav" and len(frames) == 2 and frames[0].shape == (256, 256, 3) and frames[0].dtype == np.uint8
    assert frames[0].std() > 0 and np.array_equal(frames[0], frames[1])  # a picture, the same for one state


def test_policies_of_another_run_are_refused(saved_dir):
    out, _, host = saved_dir
    data = (out / "policies.msgpack").read_bytes()
    one_seed = jax.tree.map(lambda x: x[:1], host)
    with pytest.raises(ValueError, match="other shapes"):
        policies.restore(one_seed, data)


def test_cli_eval_and_render(tmp_path, capsys):
    """``lsts train`` -> ``lsts eval`` / ``lsts render`` on Door-Key (tiny: not converged, so edge 0 acts); the
    run's ``--env-set`` options come back with it."""
    run_dir = tmp_path / "dk"
    tiny = ["ppo.num_envs=8", "ppo.num_steps=8", "ppo.update_epochs=1", "ppo.num_minibatches=2",
            "ppo.network.hidden=16", "teacher.episodes_per_step=8", "teacher.window=8", "budget=192",
            "chunk_iterations=3"]
    assert main(["train", "--env", "doorkey", "--seeds", "3,", "--eval-episodes", "4", "--no-progress",
                 "--no-checkpoint", "--env-set", "max_steps_in_episode=321", "--out", str(run_dir)]
                + [x for kv in tiny for x in ("--set", kv)]) == 0
    capsys.readouterr()
    assert load_run(run_dir).env_params.max_steps_in_episode == 321
    assert main(["eval", str(run_dir)]) == 0
    text = capsys.readouterr().out
    assert "every rate reproduced" in text and "4 episodes per seed" in text
    assert main(["eval", str(run_dir), "--edges"]) == 0  # nothing learned: only the first edges can be played
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith("seed 3: q0->q1 Key1 ") and line.count("no route") == 3, line
    png = tmp_path / "chain.png"
    assert main(["render", str(run_dir), "--out", str(png), "--tile-size", "4", "--episode", "2"]) == 0
    text = capsys.readouterr().out
    assert "seed 3, episode 2" in text and "learned no chain" in text and str(png) in text
    frames = int(text.split("(")[-1].split()[0])
    with Image.open(png) as im:  # a strip of 10 x 10 cells of 4 px, 2 px apart
        assert im.size == (frames * 40 + (frames - 1) * 2, 40)
    assert main(["render", str(run_dir)]) == 0 and (run_dir / "chain_seed3.gif").exists()
    assert main(["render", str(run_dir), "--edge", "1"]) == 0 and (run_dir / "edge1_seed3.gif").exists()
    assert "edge 1 (q0->q2 Key2): " in capsys.readouterr().out
    capsys.readouterr()
    for args, needle in (
        (["render", str(run_dir), "--seed", "0"], "seed 0 is not in this run; its seeds: 3"),
        (["render", str(run_dir), "--out", "x.jpg"], "--out must end in .gif or .png"),
        (["eval", str(tmp_path / "none")], "no summary.json in"),
        (["eval", str(run_dir), "--episodes", "0"], "--episodes must be a finite number >= 1"),
        (["render", str(run_dir), "--edge", "2"], "edge 2 (q1->q3 Door) cannot be played in seed 3: no learned route"),
        (["bench", "nope"], "unknown benchmark 'nope'; one of env, train"),
    ):
        assert main(args) == 2, args
        err = capsys.readouterr().err
        assert needle in err and len(err.strip().splitlines()) == 1, err
