"""Host-side checks: non-finite floats and integers beyond the device counters, named by dotted field."""

from __future__ import annotations

import dataclasses

import pytest

from lsts_jax.agents.ppo import PPOConfig
from lsts_jax.config import apply_overrides, her_preset, preset
from lsts_jax.curricula.dirl import DiRLConfig
from lsts_jax.curricula.lsts import LSTSConfig
from lsts_jax.curricula.qrm import QRMConfig
from lsts_jax.curricula.scratch import FullTaskConfig
from lsts_jax.curricula.tscl import TSCLConfig
from lsts_jax.validation import COUNTER_MARGIN, check_config, counter_limit, require_counter_range, require_finite


def test_every_preset_and_default_config_passes():
    for env in ("doorkey", "search_rescue", "nav"):
        for name in ("quick", "paper"):
            check_config(preset(name, env), x64=False)
    for name in ("quick", "paper"):
        check_config(her_preset(name), x64=False)
    for cls in (DiRLConfig, FullTaskConfig, TSCLConfig, QRMConfig):
        check_config(cls(), x64=False)


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_float_named_by_dotted_field(value):
    cfg = LSTSConfig(ppo=PPOConfig(ent_coef=0.0))
    bad = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, lr=value))  # the config's own checks pass it
    with pytest.raises(ValueError) as e:
        check_config(bad)
    msg = str(e.value)
    assert msg.startswith("ppo.lr must be a finite number") and "\n" not in msg


@pytest.mark.parametrize("text", ["nan", "inf"])
def test_non_finite_through_overrides_is_caught(text):
    cfg = apply_overrides(preset("quick", "doorkey"), {"ppo.vf_coef": text})  # `vf_coef < 0` lets both pass
    with pytest.raises(ValueError, match=r"^ppo\.vf_coef must be a finite number"):
        check_config(cfg)


def test_budget_beyond_int32_counters_rejected_with_the_range():
    limit = counter_limit(x64=False)
    assert limit == 2**31 - COUNTER_MARGIN
    ok = apply_overrides(preset("quick", "doorkey"), {"budget": limit})
    check_config(ok, x64=False)
    bad = apply_overrides(preset("quick", "doorkey"), {"budget": limit + 1})
    with pytest.raises(ValueError) as e:
        check_config(bad, x64=False)
    msg = str(e.value)
    assert msg.startswith(f"budget must be an integer in [-{limit}, {limit}]") and "int32" in msg
    assert msg.endswith(f"got {limit + 1}")
    check_config(bad, x64=True)  # int64 counters hold it
    big = apply_overrides(preset("quick", "doorkey"), {"budget": 3 * 10**9, "train_until": 3 * 10**9})
    with pytest.raises(ValueError, match=r"^budget "):
        check_config(big, x64=False)


def test_nested_sequences_named_by_index():
    cfg = her_preset("quick")
    bad = dataclasses.replace(cfg, ddpg=dataclasses.replace(cfg.ddpg, hidden=(64, 2**40)))
    with pytest.raises(ValueError, match=r"^ddpg\.hidden\[1\] must be an integer in"):
        check_config(bad, x64=False)


def test_scalar_helpers():
    require_finite("x", 1)
    require_finite("x", 2.5)
    for v in (float("nan"), float("inf"), "1", None, True):
        with pytest.raises(ValueError, match=r"^x must be a finite number"):
            require_finite("x", v)
    require_counter_range("n", -(2**31 - COUNTER_MARGIN), x64=False)
    with pytest.raises(ValueError, match=r"^n must be an integer in"):
        require_counter_range("n", 2**31, x64=False)
    with pytest.raises(TypeError):
        check_config(LSTSConfig)  # the class, not an instance


def test_overrides_that_are_only_valid_together_apply_in_any_order():
    """``--set`` overrides of one config level are applied together: ``window_order=completion`` needs
    ``confirm_learned=false``, and either order works; alone it is one clear error naming both fields."""
    from lsts_jax.config import apply_overrides, load_config

    cfg = load_config("lsts", "doorkey", "quick")
    for over in ({"window_order": "completion", "confirm_learned": "false"},
                 {"confirm_learned": "false", "window_order": "completion"}):
        out = apply_overrides(cfg, over)
        assert out.window_order == "completion" and out.confirm_learned is False
    with pytest.raises(ValueError, match="confirm_learned=True needs window_order='start'"):
        apply_overrides(cfg, {"window_order": "completion"})
    nested = apply_overrides(cfg, {"ppo.lr": "2e-3", "ppo.network.hidden": "32", "budget": "1000"})
    assert (nested.ppo.lr, nested.ppo.network.hidden, nested.budget) == (2e-3, 32, 1000)
