"""The envs load gymnax's environment API without gymnax's package import, and stay gymnax envs."""

from __future__ import annotations

import subprocess
import sys

import pytest

from envs_jax import gymnax_api

AFTER = """
import sys
from envs_jax import make
env, params = make("doorkey")
assert "gymnax" not in sys.modules and "seaborn" not in sys.modules, "gymnax's package was imported"
import jax
import gymnax
from gymnax.environments import environment, spaces
from gymnax.wrappers.purerl import LogWrapper
assert isinstance(env, gymnax.environments.environment.Environment)
assert environment.Environment in type(env).__mro__ and isinstance(env.action_space(params), spaces.Discrete)
cart, cart_params = gymnax.make("CartPole-v1")
assert isinstance(cart, environment.Environment)
wrapped = LogWrapper(env)
obs, state = wrapped.reset(jax.random.PRNGKey(0), params)
out = wrapped.step(jax.random.PRNGKey(1), state, 0, params)  # 5 values (gymnax < 1.0) or 6
assert out[0].shape == obs.shape
print("ok")
"""

BEFORE = """
import gymnax
from gymnax.environments import environment
from envs_jax import gymnax_api, make
assert gymnax_api.environment is environment
assert isinstance(make("search_rescue")[0], environment.Environment)
print("ok")
"""


@pytest.mark.parametrize("script", [AFTER, BEFORE], ids=["gymnax-imported-later", "gymnax-imported-first"])
def test_envs_are_gymnax_envs_whichever_is_imported_first(script):
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-3000:]


def test_load_names_its_parts():
    assert gymnax_api.load("spaces") is gymnax_api.spaces
    with pytest.raises(ValueError, match="part must be one of environment, spaces"):
        gymnax_api.load("misc")
