"""Spec compiler, minimisation step: equivalent nodes of the position DAG merge, the shipped specs do not move."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import networkx as nx
import numpy as np
import pytest

from lsts_jax import teacher as teacher_lib
from lsts_jax.spec import SpecArrays, parse_spec

f = frozenset


def edge_list(g):
    return [(s, d, "&".join(sorted(p) + [f"!{a}" for a in sorted(n)])) for (s, d, p), n in zip(g.edges, g.edge_neg,
                                                                                              strict=True)]


def assert_same_arrays(a: SpecArrays, b: SpecArrays) -> None:
    for field in dataclasses.fields(SpecArrays):
        x, y = np.asarray(getattr(a, field.name)), np.asarray(getattr(b, field.name))
        assert x.dtype == y.dtype and x.shape == y.shape and (x == y).all(), field.name


# ------------------------------------------------------------------- shipped specs: nothing changes
#: (spec, num_nodes, accepting, edges) as the compiler before minimisation (commit c23eaca) produced them.
FROZEN = [
    ("(Key1 | Key2) ; Door ; Goal ensuring !Lava", 5, [4],
     [(0, 1, "Key1"), (0, 2, "Key2"), (1, 3, "Door"), (2, 3, "Door"), (3, 4, "Goal")]),
    ("(Key1 | Key2) ; Goal ensuring !Lava", 4, [3],
     [(0, 1, "Key1"), (0, 2, "Key2"), (1, 3, "Goal"), (2, 3, "Goal")]),
    ("Key ; Door ; Goal", 4, [3], [(0, 1, "Key"), (1, 2, "Door"), (2, 3, "Goal")]),
    ("((Key ; Door) | (Extinguisher ; Fire)) ; Rescued ; Exit ensuring !Lava", 7, [6],  # notebook 04
     [(0, 1, "Key"), (0, 3, "Extinguisher"), (1, 2, "Door"), (2, 5, "Rescued"), (3, 4, "Fire"),
      (4, 5, "Rescued"), (5, 6, "Exit")]),
    ("pushed", 2, [1], [(0, 1, "pushed")]),
    ("reached", 2, [1], [(0, 1, "reached")]),
    ("(Key1 | Key2) ; Door & !Lava ; Goal ensuring !Water", 5, [4],
     [(0, 1, "Key1"), (0, 2, "Key2"), (1, 3, "Door&!Lava"), (2, 3, "Door&!Lava"), (3, 4, "Goal")]),
]


def test_frozen_texts_are_the_env_defaults():
    from envs_jax.gridworld.doorkey import DoorKey
    from envs_jax.nav.nav import Nav
    from envs_jax.panda.push import PandaPush
    from envs_jax.panda.reach import PandaReach

    texts = [t for t, *_ in FROZEN]
    for env in (DoorKey, Nav, PandaPush, PandaReach):
        assert env.default_spec in texts, env


@pytest.mark.parametrize("text,num_nodes,accepting,edges", FROZEN, ids=[t for t, *_ in FROZEN])
def test_shipped_specs_compile_as_before(text, num_nodes, accepting, edges):
    g = parse_spec(text)
    assert (g.num_nodes, sorted(g.accepting), edge_list(g)) == (num_nodes, accepting, edges)
    raw = parse_spec(text, minimise=False)  # the position automaton alone = the old compiler
    assert g == raw and g.node_props == raw.node_props and g.node_neg == raw.node_neg
    assert_same_arrays(g.arrays, raw.arrays)
    assert type(g.to_networkx()) is nx.DiGraph


def test_search_rescue_default_merges_its_two_accepting_sinks():
    """The one shipped spec that changes: its two orders end in two sinks, now one (edge ids and labels kept)."""
    from envs_jax.gridworld.search_rescue import SearchRescue

    g, raw = parse_spec(SearchRescue.default_spec), parse_spec(SearchRescue.default_spec, minimise=False)
    assert (raw.num_nodes, sorted(raw.accepting)) == (9, [5, 8])
    assert (g.num_nodes, sorted(g.accepting)) == (8, [7])
    assert edge_list(g) == [(0, 1, "Key"), (1, 2, "Door"), (2, 3, "Rescued"), (2, 5, "Extinguisher"),
                            (3, 4, "Extinguisher"), (4, 7, "Fire"), (5, 6, "Fire"), (6, 7, "Rescued")]
    assert [lab for *_, lab in edge_list(g)] == [lab for *_, lab in edge_list(raw)]
    assert [s for s, *_ in edge_list(g)] == [{6: 5, 7: 6}.get(s, s) for s, *_ in edge_list(raw)]
    # the rows the teacher uses before it stops (non-accepting nodes) are the same under the renumbering
    old_of_new = [0, 1, 2, 3, 4, 6, 7]
    assert (g.discard_table()[:7] == raw.discard_table()[old_of_new]).all()


# ------------------------------------------------------------------------ PandaPush2: the diamond
def test_push2_is_the_paper_diamond():
    from envs_jax.panda.push2 import PandaPush2

    g = parse_spec(PandaPush2.default_spec)
    assert g.text == "(p1 ; p2) | (p2 ; p1)"
    assert (g.num_nodes, g.num_edges, g.accepting) == (4, 4, f({3}))
    # q0 -p1-> A=q1, q0 -p2-> B=q2, A -p2-> F=q3, B -p1-> F: each edge keeps its own literal
    assert edge_list(g) == [(0, 1, "p1"), (0, 2, "p2"), (1, 3, "p2"), (2, 3, "p1")]
    assert g.paths() == [[0, 2], [1, 3]]
    assert g.arrays.hops_to_accept.tolist() == [2, 1, 1, 0]
    assert "e3: q2 -> q3 [p1]" in g.describe() and "nodes: 4  edges: 4  accepting: {q3}" in g.describe()
    a = g.arrays_for(PandaPush2.propositions)
    props = list(PandaPush2.propositions)
    assert [props[i] for i in np.argmax(np.asarray(a.edge_props), 1)] == ["p1", "p2", "p2", "p1"]
    assert np.asarray(a.in_edges[3]).tolist() == [False, False, True, True]


def test_push2_discard_table():
    """Learning A->F discards B->F and q0->B: they lie before F and on no q0 -> F path that avoids F."""
    g = parse_spec("(p1 ; p2) | (p2 ; p1)")
    d = g.discard_table()
    assert d[3].tolist() == [True, True, True, True]  # every edge serves only to reach F (e0, e2 = learned)
    assert d[1].tolist() == [True, False, False, False] and d[2].tolist() == [False, True, False, False]
    # what the teacher does with it: learn q0->A then A->F: B's route is discarded, the run is done
    cfg = teacher_lib.TeacherConfig()
    arr = g.arrays
    t = teacher_lib.init(arr, cfg)
    t = teacher_lib.on_learned(t, jnp.int32(0), arr, cfg)
    assert t.status.tolist() == [teacher_lib.LEARNED, teacher_lib.ACTIVE, teacher_lib.ACTIVE, teacher_lib.INACTIVE]
    t = teacher_lib.on_learned(t, jnp.int32(2), arr, cfg)
    assert t.status.tolist() == [teacher_lib.LEARNED, teacher_lib.DISCARDED, teacher_lib.LEARNED,
                                 teacher_lib.DISCARDED]
    assert bool(t.done) and int(t.final_node) == 3
    assert teacher_lib.learned_path(t, arr).tolist() == [0, 2, -1]
    # the raw position automaton has two sinks: learning A->F1 leaves B's route alone
    raw = parse_spec("(p1 ; p2) | (p2 ; p1)", minimise=False)
    assert raw.num_nodes == 5 and raw.accepting == {2, 4}
    assert not raw.discard_table()[2, [1, 3]].any()


# ---------------------------------------------------------------------- what merges and what not
def test_same_label_different_futures_stay_apart():
    g = parse_spec("(a ; b) | (a ; c)")  # the two a-nodes differ (b vs c next); only the sinks merge
    assert edge_list(g) == [(0, 1, "a"), (0, 2, "a"), (1, 3, "b"), (2, 3, "c")]
    g = parse_spec("(a ; b ; c) | (a ; b ; d)")  # nothing above the sink merges
    assert g.num_nodes == 6 and edge_list(g) == [(0, 1, "a"), (0, 3, "a"), (1, 2, "b"), (2, 5, "c"),
                                                 (3, 4, "b"), (4, 5, "d")]
    g = parse_spec("(a ; b) | (a ; b ; c)")  # accepting after b vs not: the b-nodes stay apart
    assert g.num_nodes == 5 and g.accepting == {4}


def test_same_future_different_step_stays_apart():
    """Nodes with out-edges merge only with the same step: ``Key1 ; Door`` and ``Key2 ; Door`` are different
    sub-tasks (different start states), as in the appendix DAG. Sinks start nothing and always merge."""
    g = parse_spec("(a ; c) | (b ; c)")
    assert edge_list(g) == [(0, 1, "a"), (0, 2, "b"), (1, 3, "c"), (2, 3, "c")]
    g = parse_spec("(p1 ; p2 ; c) | (p2 ; p1 ; c)")  # the two 'both done' nodes were entered by p2 vs p1
    assert g.num_nodes == 6 and edge_list(g) == [(0, 1, "p1"), (0, 3, "p2"), (1, 2, "p2"), (2, 5, "c"),
                                                 (3, 4, "p1"), (4, 5, "c")]


def test_same_step_same_future_merges_bottom_up():
    g = parse_spec("(a ; c ; d) | (b ; c ; d)")  # the c-nodes merge once their d-sinks did: the appendix shape
    assert edge_list(g) == [(0, 1, "a"), (0, 2, "b"), (1, 3, "c"), (2, 3, "c"), (3, 4, "d")]
    assert g.node_props == (f(), f({"a"}), f({"b"}), f({"c"}), f({"d"}))


def test_duplicate_alternatives_dedupe():
    g = parse_spec("a | a")
    assert (g.num_nodes, edge_list(g), g.accepting, g.paths()) == (2, [(0, 1, "a")], f({1}), [[0]])
    g = parse_spec("(a ; b) | (a ; b)")
    assert (g.num_nodes, edge_list(g)) == (3, [(0, 1, "a"), (1, 2, "b")])
    g = parse_spec("a & !b | !b & a ; c | a & !b")
    assert edge_list(g) == [(0, 1, "a&!b"), (0, 2, "a&!b"), (1, 2, "c")]
    g = parse_spec("a | a & !b")  # different literals: two edges, parallel (same src and dst)
    assert edge_list(g) == [(0, 1, "a"), (0, 1, "a&!b")] and g.paths() == [[0], [1]]


def test_parallel_edges_keep_every_edge():
    g = parse_spec("Key1 | Key2 | Door | Goal")  # TSCL's task spec: four tasks out of q0 into one sink
    assert (g.num_nodes, g.num_edges, g.has_parallel_edges) == (2, 4, True)
    assert edge_list(g) == [(0, 1, "Key1"), (0, 1, "Key2"), (0, 1, "Door"), (0, 1, "Goal")]
    nxg = g.to_networkx()
    assert isinstance(nxg, nx.MultiDiGraph) and nxg.number_of_edges() == 4
    assert [nxg.edges[0, 1, i]["props"] for i in range(4)] == [f({"Key1"}), f({"Key2"}), f({"Door"}), f({"Goal"})]
    assert g.paths() == [[0], [1], [2], [3]]
    assert "e3: q0 -> q1 [Goal]" in g.describe()
    assert np.asarray(g.arrays.out_edges).tolist() == [[True] * 4, [False] * 4]
