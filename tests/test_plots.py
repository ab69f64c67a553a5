"""lsts_jax.plots: the figures the notebooks show (smoke tests on a hand-made curve log)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from flax import struct  # noqa: E402

from lsts_jax import plots  # noqa: E402
from lsts_jax import teacher as teacher_lib  # noqa: E402
from lsts_jax.spec import parse_spec  # noqa: E402


@struct.dataclass
class Log:
    interactions: np.ndarray
    edge: np.ndarray
    success: np.ndarray
    status: np.ndarray
    length: np.ndarray


def test_figures_draw_the_spec_and_a_log():
    spec = parse_spec("(Key1 | Key2) ; Door ; Goal ensuring !Lava")
    assert plots.edge_text(spec, 0) == "Key1"
    fig = plots.draw_spec(spec)
    assert fig.axes[0].get_title() == spec.text
    st = [teacher_lib.LEARNED, teacher_lib.DISCARDED, teacher_lib.LEARNED, teacher_lib.DISCARDED, teacher_lib.ACTIVE]
    fig = plots.draw_spec(spec, status=st)
    assert [t.get_text() for t in fig.axes[0].get_legend().get_texts()] == ["active", "learned", "discarded"]
    with pytest.raises(ValueError, match="one entry per edge"):
        plots.draw_spec(spec, status=[1, 1])
    S, L, E = 2, 6, spec.num_edges
    status = np.ones((S, L, E), np.int32)
    status[0, 3:, 1] = teacher_lib.DISCARDED
    log = Log(interactions=np.tile(np.arange(L) * 1000, (S, 1)), edge=np.zeros((S, L), np.int32),
              success=np.random.default_rng(0).random((S, L, E)), status=status, length=np.array([L, 3]))
    fig = plots.edge_curves(spec, log, [0, 1])
    assert len([a for a in fig.axes if a.axison]) == E
    fig = plots.teacher_choices(spec, log, [0, 1])
    assert len(fig.axes[0].get_yticks()) == E


def test_draw_spec_with_parallel_edges():
    spec = parse_spec("(a | b) ; (c | d)")  # minimised: q1 -c-> q3 and q1 -d-> q3 share one arrow
    fig = plots.draw_spec(spec, status=[teacher_lib.ACTIVE] * spec.num_edges)
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert "e2: c\ne3: d" in texts and "e4: c\ne5: d" in texts
