"""Spec compiler: grammar, position automaton, arrays, and error positions."""

from __future__ import annotations

import dataclasses
import itertools
import random

import networkx as nx
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lsts_jax.spec import NO_PATH, SpecError, SpecGraph, parse_spec

APPENDIX_TEXTS = [
    "(Key1 | Key2) ; Door ; Goal ensuring !Lava",
    "(Key1 | Key2) & X (Door & X (Goal))",
    "G !Lava & (Key1|Key2);Door;Goal",
]


def appendix_dag() -> nx.DiGraph:
    """The appendix DAG, built by hand: q0 -Key1-> q1, q0 -Key2-> q2, q1/q2 -Door-> q3 -Goal-> q4."""
    g = nx.DiGraph()
    for n in range(5):
        g.add_node(n, initial=n == 0, accepting=n == 4)
    for u, v, p in [(0, 1, "Key1"), (0, 2, "Key2"), (1, 3, "Door"), (2, 3, "Door"), (3, 4, "Goal")]:
        g.add_edge(u, v, props=frozenset({p}))
    return g


def same_dag(a: nx.DiGraph, b: nx.DiGraph) -> bool:
    return nx.is_isomorphic(
        a,
        b,
        node_match=lambda x, y: (x["initial"], x["accepting"]) == (y["initial"], y["accepting"]),
        edge_match=lambda x, y: x["props"] == y["props"],
    )


# ------------------------------------------------------------------------------------- appendix DAG
@pytest.mark.parametrize("text", APPENDIX_TEXTS)
def test_appendix_spec_gives_appendix_dag(text):
    g = parse_spec(text)
    assert same_dag(g.to_networkx(), appendix_dag())
    assert (g.num_nodes, g.num_edges, g.initial, g.accepting) == (5, 5, 0, frozenset({4}))
    f = frozenset
    assert g.edges == ((0, 1, f({"Key1"})), (0, 2, f({"Key2"})), (1, 3, f({"Door"})), (2, 3, f({"Door"})),
                       (3, 4, f({"Goal"})))
    assert g.paths() == [[0, 2, 4], [1, 3, 4]]
    assert g.avoid == (frozenset() if "Lava" not in text else frozenset({"Lava"}))


def test_isomorphism_check_can_fail():
    wrong = parse_spec("(Key1 | Key2) ; Goal ; Door")
    assert not same_dag(wrong.to_networkx(), appendix_dag())
    raw = parse_spec("Key1 ; Door ; Goal | Key2 ; Door ; Goal", minimise=False)  # two Door nodes
    assert not same_dag(raw.to_networkx(), appendix_dag())
    # minimised, the two Door (and Goal) nodes merge: the appendix DAG again
    assert same_dag(parse_spec("Key1 ; Door ; Goal | Key2 ; Door ; Goal").to_networkx(), appendix_dag())


def test_to_networkx_attributes_and_ids():
    g = parse_spec("(Key1 | Key2) ; Door & !Lava ; Goal ensuring !Water")
    nxg = g.to_networkx()
    assert nxg.nodes[0] == {"initial": True, "accepting": False, "props": frozenset(), "neg": frozenset()}
    assert nxg.nodes[4]["accepting"] and nxg.nodes[4]["props"] == {"Goal"}
    assert nxg.edges[1, 3] == {"props": frozenset({"Door"}), "neg": frozenset({"Lava"}), "id": 2}
    assert [nxg.edges[u, v]["id"] for u, v, _ in g.edges] == list(range(g.num_edges))
    assert g.propositions == ("Door", "Goal", "Key1", "Key2", "Lava", "Water")
    assert "e2: q1 -> q3 [Door & !Lava]" in g.describe()
    assert "avoid throughout: Water" in g.describe()


def test_arrays_and_discard_table_on_appendix():
    g = parse_spec(APPENDIX_TEXTS[0])
    a = g.arrays
    assert a.edge_src.tolist() == [0, 0, 1, 2, 3] and a.edge_dst.tolist() == [1, 2, 3, 3, 4]
    assert a.edge_props.shape == (5, 5) and a.out_edges.shape == (5, 5)
    props = g.propositions
    labels = [props[i] for i in np.argmax(np.asarray(a.edge_props), 1)]
    assert labels == ["Key1", "Key2", "Door", "Door", "Goal"]
    assert np.asarray(a.avoid).tolist() == [p == "Lava" for p in props]
    assert np.asarray(a.out_edges[0]).tolist() == [True, True, False, False, False]
    assert np.asarray(a.in_edges[3]).tolist() == [False, False, True, True, False]
    assert np.asarray(a.accepting).tolist() == [False, False, False, False, True]
    assert a.hops_to_accept.tolist() == [3, 2, 2, 1, 0]
    d = np.asarray(a.discard_on_learn)
    # learning Key2 (into q2) discards only itself; Key1 stays active
    assert np.flatnonzero(d[2]).tolist() == [1]
    assert np.flatnonzero(d[1]).tolist() == [0]
    # converging into q3 discards the Key1 route 0->1, 1->3 (and lists the learned 0->2, 2->3)
    assert np.flatnonzero(d[3]).tolist() == [0, 1, 2, 3]
    assert not d[0].any()


def test_arrays_for_uses_env_order_and_validates():
    g = parse_spec(APPENDIX_TEXTS[0])
    env = ("Lava", "Goal", "Extra", "Door", "Key2", "Key1")
    a = g.arrays_for(env)
    assert a.edge_props.shape == (5, 6)
    labels = [env[i] for i in np.argmax(np.asarray(a.edge_props), 1)]
    assert labels == ["Key1", "Key2", "Door", "Door", "Goal"]
    assert np.asarray(a.avoid).tolist() == [True, False, False, False, False, False]
    assert np.asarray(a.node_props[0]).sum() == 0
    with pytest.raises(SpecError) as err:
        g.arrays_for(("Key1", "Door"))
    msg = str(err.value)
    for atom in ("'Key2'", "'Goal'", "'Lava'"):
        assert atom in msg
    assert "it labels: Key1, Door" in msg and "'Key1'" not in msg
    assert err.value.position == APPENDIX_TEXTS[0].index("Key2")
    g.validate(env)  # no error
    with pytest.raises(ValueError, match="repeated: Door"):
        g.arrays_for(("Door", "Door", "Key1", "Key2", "Goal", "Lava"))


def test_spec_graph_is_hashable_and_frozen():
    g = parse_spec("a ; b")
    assert hash(g) == hash(parse_spec("a ; b"))
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.num_nodes = 3


# ----------------------------------------------------------------------------- nested constructions
def test_precedence_and_conjunction():
    g = parse_spec("a | b ; c", minimise=False)  # = a | (b ; c)
    assert g.num_nodes == 4 and g.accepting == {1, 3}
    assert [(s, d) for s, d, _ in g.edges] == [(0, 1), (0, 2), (2, 3)]
    g = parse_spec("a | b ; c")  # the two accepting sinks merge (renumbered topologically: b's node is q1)
    assert g.num_nodes == 3 and g.accepting == {2}
    assert [(s, d, set(p)) for s, d, p in g.edges] == [(0, 1, {"b"}), (0, 2, {"a"}), (1, 2, {"c"})]
    g = parse_spec("a & !b & c ; d")  # & is one step
    assert g.edges[0] == (0, 1, frozenset({"a", "c"})) and g.edge_neg[0] == frozenset({"b"})
    assert g.num_nodes == 3


def test_nested_choices_and_sequences():
    g = parse_spec("a ; (b | c ; (d | e)) ; f")
    # positions: 1 a, 2 b, 3 c, 4 d, 5 e, 6 f
    assert [sorted(p)[0] if p else "" for p in g.node_props] == ["", "a", "b", "c", "d", "e", "f"]
    assert [(s, d) for s, d, _ in g.edges] == [(0, 1), (1, 2), (1, 3), (2, 6), (3, 4), (3, 5), (4, 6), (5, 6)]
    assert g.accepting == {6}
    assert len(g.paths()) == 3
    g = parse_spec("(a | b) ; (c | d)", minimise=False)
    assert [(s, d) for s, d, _ in g.edges] == [(0, 1), (0, 2), (1, 3), (1, 4), (2, 3), (2, 4)]
    assert g.accepting == {3, 4}
    g = parse_spec("(a | b) ; (c | d)")  # sinks merge: parallel edges q1 -c-> q3, q1 -d-> q3 (a MultiDiGraph)
    assert [(s, d, set(p)) for s, d, p in g.edges] == [
        (0, 1, {"a"}), (0, 2, {"b"}), (1, 3, {"c"}), (1, 3, {"d"}), (2, 3, {"c"}), (2, 3, {"d"})]
    assert g.accepting == {3} and g.has_parallel_edges and isinstance(g.to_networkx(), nx.MultiDiGraph)
    assert g.paths() == [[0, 2], [0, 3], [1, 4], [1, 5]]
    g = parse_spec("((a | b) & X (c) | d) ; e")
    assert [(s, d) for s, d, _ in g.edges] == [(0, 1), (0, 2), (0, 4), (1, 3), (2, 3), (3, 5), (4, 5)]


@pytest.mark.parametrize(
    "text", APPENDIX_TEXTS + ["a ; (b | c ; (d | e)) ; f", "(a | b) ; (c | d)", "a | b ; c | (d ; e | f)"]
)
def test_every_edge_lies_on_a_path(text):
    g = parse_spec(text)
    on_path = {e for p in g.paths() for e in p}
    assert on_path == set(range(g.num_edges))
    assert nx.is_directed_acyclic_graph(g.to_networkx())


# ----------------------------------------------------------- property test: language = q0 -> F paths
@dataclasses.dataclass(frozen=True)
class Step:
    pos: frozenset
    neg: frozenset


@dataclasses.dataclass(frozen=True)
class Seq:
    parts: tuple


@dataclasses.dataclass(frozen=True)
class Alt:
    parts: tuple


ATOMS = ["a", "b", "c", "d"]


@st.composite
def steps(draw):
    atoms = draw(st.lists(st.sampled_from(ATOMS), min_size=1, max_size=2, unique=True))
    negs = draw(st.lists(st.booleans(), min_size=len(atoms), max_size=len(atoms)))
    return Step(frozenset(a for a, n in zip(atoms, negs, strict=True) if not n),
                frozenset(a for a, n in zip(atoms, negs, strict=True) if n))


exprs = st.recursive(
    steps(),
    lambda kids: st.builds(lambda p: Seq(tuple(p)), st.lists(kids, min_size=2, max_size=3))
    | st.builds(lambda p: Alt(tuple(p)), st.lists(kids, min_size=2, max_size=3)),
    max_leaves=7,
)


def language(e) -> set[tuple]:
    """Brute-force set of words (tuples of (pos, neg)) of a star-free expression tree."""
    if isinstance(e, Step):
        return {((e.pos, e.neg),)}
    if isinstance(e, Alt):
        return set().union(*(language(p) for p in e.parts))
    words = {()}
    for p in e.parts:
        words = {w + v for w, v in itertools.product(words, language(p))}
    return words


def leaves(e) -> list[Step]:
    return [e] if isinstance(e, Step) else [x for p in e.parts for x in leaves(p)]


def render(e, rnd: random.Random) -> str:
    """Spec text for a tree; random redundant parentheses and the appendix form 'p & X (phi)'."""
    if isinstance(e, Step):
        lits = sorted(e.pos) + [f"!{a}" for a in sorted(e.neg)]
        rnd.shuffle(lits)
        s = " & ".join(lits)
    elif isinstance(e, Alt):
        s = " | ".join(render(p, rnd) for p in e.parts)
    elif rnd.random() < 0.4:  # appendix form: head & X (rest)
        head = render(e.parts[0], rnd)
        if not isinstance(e.parts[0], Step):
            head = f"({head})"
        rest = e.parts[1] if len(e.parts) == 2 else Seq(e.parts[1:])
        s = f"{head} & X ({render(rest, rnd)})"
    else:
        s = " ; ".join(f"({render(p, rnd)})" if isinstance(p, Alt) else render(p, rnd) for p in e.parts)
    return f"({s})" if rnd.random() < 0.2 else s


def assert_minimal(g: SpecGraph) -> None:
    """No two nodes of a minimised graph are equivalent (re-running the merge would change nothing)."""
    cls: dict[int, int] = {}
    seen: dict[tuple, int] = {}
    for n in range(g.num_nodes - 1, -1, -1):
        out = frozenset((p, g.edge_neg[i], cls[d]) for i, (s, d, p) in enumerate(g.edges) if s == n)
        sig = ("q0",) if n == 0 else (n in g.accepting, (g.node_props[n], g.node_neg[n]) if out else None, out)
        assert sig not in seen, (n, seen.get(sig), g.describe())
        cls[n] = seen[sig] = n


def path_words(g: SpecGraph) -> list[tuple]:
    return [tuple((g.edges[i][2], g.edge_neg[i]) for i in p) for p in g.paths()]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(exprs, st.randoms(use_true_random=False))
def test_random_specs_paths_spell_the_language(expr, rnd):
    text = render(expr, rnd)
    raw = parse_spec(text, minimise=False)
    assert raw.num_nodes == len(leaves(expr)) + 1
    assert list(raw.node_props[1:]) == [s.pos for s in leaves(expr)]  # one node per occurrence, in order
    assert all(props == raw.node_props[d] for _, d, props in raw.edges)  # an edge carries its target's step
    for g in (raw, parse_spec(text)):
        nxg = g.to_networkx()
        assert nx.is_directed_acyclic_graph(nxg)
        assert set(path_words(g)) == language(expr), text
        assert {e for p in g.paths() for e in p} == set(range(g.num_edges))  # trim
        assert all(nxg.out_degree(f) == 0 for f in g.accepting)
        assert all(s < d for s, d, _ in g.edges)  # node ids are a topological order
        assert g.accepting == {f for f in range(g.num_nodes) if nxg.out_degree(f) == 0}
    g = parse_spec(text)
    assert g.num_nodes <= raw.num_nodes and g.num_edges <= raw.num_edges and len(g.accepting) == 1
    assert g.propositions == raw.propositions and g.avoid == raw.avoid  # validates as before
    assert len(set(zip(g.edges, g.edge_neg, strict=True))) == g.num_edges  # no duplicate edges
    # an edge into a node with out-edges carries that node's step (only merged sinks mix in-labels)
    assert all(props == g.node_props[d] for _, d, props in g.edges if d not in g.accepting)
    assert_minimal(g)


@settings(max_examples=60, deadline=None)
@given(exprs, st.randoms(use_true_random=False))
def test_discard_table_matches_definition(expr, rnd):
    """discard[n, e] iff e comes before n on some q0->F path and every q0->F path through e visits n."""
    g = parse_spec(render(expr, rnd))
    table = g.discard_table()
    paths = g.paths()
    dst = [d for _, d, _ in g.edges]
    visits = [[dst[i] for i in p] for p in paths]  # nodes entered along each path, in order
    for n in range(g.num_nodes):
        for e in range(g.num_edges):
            before = any(
                e in p and n in v and p.index(e) <= v.index(n) for p, v in zip(paths, visits, strict=True)
            )
            always = all(n in v for p, v in zip(paths, visits, strict=True) if e in p)
            assert table[n, e] == (before and always), (n, e, g.describe())


def test_hops_unreachable_constant():
    assert NO_PATH > 1000


# -------------------------------------------------------------------------------------- bad input
BAD = [
    ("", 0, "empty"),
    ("   ", 3, "empty"),
    ("(a ; b", 6, "expected ')'"),
    ("a ; b)", 5, "unmatched ')'"),
    ("((a)", 4, "expected ')'"),
    ("a ;", 3, "after ';'"),
    ("; a", 0, "found ';'"),
    ("a | | b", 4, "after '|'"),
    ("a &", 3, "after '&'"),
    ("a $ b", 2, "unknown character '$'"),
    ("a ; b ? c", 6, "unknown character '?'"),
    ("X ; a", 0, "'X' must follow '&'"),
    ("a ; G", 4, "'G' is a keyword"),
    ("ensuring ; a", 0, "'ensuring' is a keyword"),
    ("a ; ensuring", 4, "'ensuring' is a keyword"),
    ("(a ; b) & c", 0, "'&' joins atoms"),
    ("a & (b | c)", 4, "'&' joins atoms"),
    ("a b", 2, "found atom 'b'"),
    ("()", 1, "found ')'"),
    ("a & X b & c", 8, "X part comes last"),
    ("!(a)", 1, "expected an atom"),
    ("a & !a", 0, "contradictory"),
    ("Lava ensuring !Lava", 0, "avoids throughout"),
    ("a ensuring b", 11, "'!atom'"),
    ("G !Lava", 7, "'&'"),
]


@pytest.mark.parametrize(("text", "position", "what"), BAD)
def test_bad_input_raises_spec_error_with_position(text, position, what):
    with pytest.raises(SpecError) as err:
        parse_spec(text)
    assert err.value.position == position
    assert str(err.value).startswith(f"position {position}: ")
    assert what in str(err.value)
    assert isinstance(err.value, ValueError)


def test_message_example_of_the_brief():
    with pytest.raises(SpecError, match=r"^position 7: expected an atom, '!' or '\(' after ';'.* found '\)'"):
        parse_spec("(a ; b;)")
