import sys, json
sys.path.insert(0, "/work/main")
import jax, jax.numpy as jnp, numpy as np
from envs_jax.registry import make
from lsts_jax.config import apply_overrides, parse_set_args, preset
from lsts_jax.curricula.lsts import make_run
from lsts_jax.curricula.common import reset_batch
from lsts_jax.spec import parse_spec
from lsts_jax.tasks import make_context
env, params = make("doorkey"); spec = parse_spec(env.default_spec)
cfg = apply_overrides(preset("quick", "doorkey"), parse_set_args(["ppo.network.value_init_gain=1.0"]))
run = make_run(cfg, env, params, spec)
seeds = list(range(20))
st = jax.jit(jax.vmap(run._init))(jnp.stack([jax.random.PRNGKey(s) for s in seeds]))
def v0(s, e):
    ctx = make_context(s.teacher, run.arrays, e)
    b = reset_batch(run.task_env, jax.random.PRNGKey(0), ctx, 64)
    _, v = run.learner.apply(s.learner.params, b.obs, b.state.exec_edge)
    return v.mean()
f = jax.jit(jax.vmap(lambda s: jnp.stack([v0(s, jnp.int32(0)), v0(s, jnp.int32(1))])))
V = np.asarray(f(st))
ei = {}
for p in ["/work/main/bench/cpu_session19/table_lsts_rbexact", "/work/main/bench/cpu_session21/table_lsts_v1_s10-19"]:
    for s in json.load(open(p + "/results.json"))["results"]["lsts"]["seeds"]:
        ei[s["seed"]] = s["edge_interactions"]
rows = []
for i, s in enumerate(seeds):
    rows.append((s, V[i, 0], V[i, 1], ei[s][0], ei[s][1]))
    print(f"seed {s:2d}  V0(Key1) {V[i,0]:+.3f}  V0(Key2) {V[i,1]:+.3f}  Key1 {ei[s][0]/1e3:7.0f}k  Key2 {ei[s][1]/1e3:7.0f}k")
from scipy.stats import spearmanr, mannwhitneyu
v = np.concatenate([V[:, 0], V[:, 1]]); n = np.array([r[3] for r in rows] + [r[4] for r in rows])
print("spearman V0 vs edge interactions (40 key edges):", spearmanr(v, n))
slow = n > 1.5e5
print("slow key edges (>1.5e5):", slow.sum(), "V0 of slow:", np.round(v[slow], 3), "V0>0 fraction all:", (v > 0).mean())
print("MWU V0 slow > fast:", mannwhitneyu(v[slow], v[~slow], alternative="greater"))
