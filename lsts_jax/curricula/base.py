"""What every curriculum shares on top of its own ``init`` / ``chunk`` / ``running``: the whole run as one
``lax.while_loop`` of chunks, and an ``evaluator`` for the baselines whose evaluation is a success rate.

The methods ``lsts_jax.algorithms.Algorithm`` lists are pure functions of one seed's key or state, so
``jax.jit(jax.vmap(algo.run))`` runs many seeds at once (a curriculum's own ``run`` may loop over
iterations instead of chunks when that is the same program).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from lsts_jax.evaluate import EvalResult


class ChunkedRun:
    """``run(key)``: ``init``, then ``chunk`` while ``running`` (one ``lax.while_loop``)."""

    def run(self, key: jax.Array) -> Any:
        return jax.lax.while_loop(self.running, self.chunk, self.init(key))


class SuccessEvaluation:
    """``evaluator`` of a curriculum whose ``make_evaluate(episodes)`` returns only a success rate.

    Its policy is evaluated in one mode (``eval_modes``), the one it trains with; the result's ``path`` is
    empty (-1) and ``interactions`` 0.
    """

    eval_modes = (False,)

    def evaluator(self, episodes: int = 100, greedy: bool = False) -> Callable[[Any, jax.Array], EvalResult]:
        del greedy  # one mode (see eval_modes)
        success = self.make_evaluate(episodes)

        def evaluate(s: Any, key: jax.Array) -> EvalResult:
            return EvalResult(success_rate=success(s, key), episodes=jnp.int32(episodes),
                              path=jnp.full((1,), -1, jnp.int32), interactions=jnp.int32(0))

        return evaluate
