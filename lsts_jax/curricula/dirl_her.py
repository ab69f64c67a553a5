"""DiRL and DiRL^c with DDPG + HER edge learners (the paper's Panda comparison) as one jitted, vmappable program.

Nothing here is new machinery: the planning is DiRL's (``dirl.DijkstraPlanner``: Dijkstra over the spec DAG
with edge cost -log(success rate), a node's out-edges trained until each has K learning steps or, DiRL^c,
passes the LSTS convergence test; the run ends when an accepting node is popped, converged if every edge of
that path passes the test), and each iteration is LSTS-HER's cycle (``lsts_her.HEREdgeRun.cycle``) for the
edge ``dirl.target_edge`` picks: of the expanded node's out-edges still training, the one with the fewest
learning steps, so the out-edges take turns cycle by cycle. The accounting is therefore LSTS-HER's, field
for field: every env step counted, roll-ins (along Dijkstra's predecessor tree, ``teacher.incoming``)
included; a failed roll-in is a failure of the target edge (``rollin_failures_count``); with
``greedy_fraction`` > 0 only the deterministic episodes are the convergence test's outcomes; the same
threshold (``teacher.threshold``, ``teacher.window``) and the same composed deterministic evaluation from S0.
So LSTS's and DiRL^c's interactions to converge on PandaPush2 are comparable as they stand.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import jax
from flax import struct

from lsts_jax import teacher as teacher_lib
from lsts_jax.agents import chunk_metrics
from lsts_jax.agents.ddpg_her import DDPGState
from lsts_jax.agents.replay import EpisodeBuffer
from lsts_jax.curricula.base import ChunkedRun
from lsts_jax.curricula.dirl import DijkstraPlanner, PlanState, plan_init, target_edge
from lsts_jax.curricula.lsts_her import HEREdgeRun, LSTSHERConfig
from lsts_jax.spec import SpecGraph
from lsts_jax.validation import require_bools, require_positive_int


@dataclass(frozen=True)
class DiRLHERConfig(LSTSHERConfig):
    """A DiRL / DiRL^c run with DDPG + HER edges: LSTS-HER's fields plus DiRL's own (validated on
    construction). Of the teacher config only the outcome window and the convergence test are used (its
    sampling fields, eps / alpha / signal / episodes_per_step, are LSTS's)."""

    log_capacity: int = 1024  # learning-curve rows kept (one per chunk: the best path's windowed success)
    edge_interactions: int = 2_000_000  # K: learning steps per edge (roll-in steps excluded)
    stop_on_converge: bool = False  # DiRL^c: an edge stops training once it passes the LSTS convergence test
    min_success: float = 1e-3  # success floor inside -log (an untrained-to-0 edge keeps a finite cost)

    def __post_init__(self) -> None:
        super().__post_init__()
        require_positive_int("edge_interactions", self.edge_interactions, int)
        require_bools(self, ("stop_on_converge",))
        if not 0.0 < self.min_success < 1.0:
            raise ValueError(f"min_success must be in (0, 1), got {self.min_success}")

    @classmethod
    def from_lsts(cls, base: LSTSHERConfig, **dirl: Any) -> DiRLHERConfig:
        """This config with every LSTS-HER field of ``base`` and DiRL's fields from ``dirl``."""
        return cls(**{f.name: getattr(base, f.name) for f in fields(LSTSHERConfig)}, **dirl)


@struct.dataclass
class DiRLHERState(PlanState):
    """DiRL run state with DDPG + HER edges: the planning fields and LSTS-HER's learner-side fields (one seed)."""

    learner: DDPGState
    buffer: EpisodeBuffer
    edge_outcomes: jax.Array  # i32[E, 4]: the convergence test's episodes by outcome (lsts_her.OUTCOMES)
    stats: chunk_metrics.ChunkMetrics  # this chunk's DDPG metrics per edge


class DiRLHERRun(DijkstraPlanner, ChunkedRun, HEREdgeRun):
    """The compiled pieces of a DiRL / DiRL^c configuration with DDPG + HER edges on one goal-conditioned env
    (see the module docstring; the env interface is ``HEREdgeRun``'s)."""

    name = "dirl"

    def __init__(self, config: DiRLHERConfig, env: Any, env_params: Any, spec: SpecGraph):
        if not isinstance(config, DiRLHERConfig):
            raise ValueError(f"DiRL with DDPG + HER edges needs a DiRLHERConfig, got {type(config).__name__}")
        super().__init__(config, env, env_params, spec)
        self._plan_setup()

    def init(self, key: jax.Array) -> DiRLHERState:
        cfg = self.config
        k_learner, key = jax.random.split(key)
        return DiRLHERState(key=key, **plan_init(self.arrays, cfg.teacher, cfg.log_capacity),
                            **self.init_learning(k_learner))

    def _iteration(self, s: DiRLHERState) -> DiRLHERState:
        key, k_roll, k_learn = jax.random.split(s.key, 3)
        e = target_edge(s.teacher, s.edge_interactions)
        trainable = s.teacher.status == teacher_lib.ACTIVE
        s, _, _ = self.cycle(s.replace(key=key), e, k_roll, k_learn)
        return self._schedule(s, trainable)


def make_run(config: DiRLHERConfig, env: Any, env_params: Any, spec: SpecGraph) -> DiRLHERRun:
    """Build the DiRL + DDPG/HER program for this configuration, env and specification."""
    return DiRLHERRun(config, env, env_params, spec)


__all__ = ["DiRLHERConfig", "DiRLHERRun", "DiRLHERState", "make_run"]
