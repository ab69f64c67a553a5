"""Specification compiler: formula text -> SpecGraph (a DAG) -> static arrays for jitted code.

Grammar (precedence tightest first: ``&``, ``;``, ``|``)::

    spec     := ("G" avoid "&")* choice ("ensuring" avoid)?
    avoid    := "!" atom ("&" "!" atom)*   |   "(" avoid ")"
    choice   := seq ("|" seq)*                      a | b      choice
    seq      := conj (";" conj)*                    a ; b      a, later b
    conj     := unit ("&" unit)* ("&" "X" primary)?
    unit     := literal | "(" choice ")"
    literal  := atom | "!" atom                     atoms: [A-Za-z_][A-Za-z0-9_]*

``&`` joins literals into ONE step (all hold in one state); ``phi & X psi`` is the appendix (SPECTRL) form of
``phi ; psi``. Any other ``&`` between non-atomic parts is an error. The star-free expression is compiled in
two steps:

1. Position (Glushkov) construction: node 0 = q0, one node per occurrence of a step in left-to-right order,
   edges q0 -> first positions and p -> follow(p), accepting = last positions. Such an automaton is acyclic
   and trim (every edge lies on a q0 -> F path; accepting nodes are exactly its sinks), and each edge
   carries the literals of its target step.
2. Minimisation (``_minimise``, a bisimulation from the sinks backwards): in reverse topological order each
   node gets the signature (accepting, own step if it has out-edges else None, set of (edge literals,
   successor class)); equal signatures merge. So all accepting sinks become one node F (``(p1 ; p2) |
   (p2 ; p1)`` is the paper's 4-node diamond) and a node with out-edges merges only with one of the same
   step and the same future (``Key1 ; Door ; Goal | Key2 ; Door ; Goal`` becomes the appendix DAG, but
   ``(Key1 | Key2) ; Door`` keeps q1 and q2 apart: their Door edges start from different states). Merged
   classes are renumbered in a deterministic topological order (Kahn, smallest first position first), so
   q0 stays 0, src < dst on every edge, and a graph where nothing merges keeps its position ids and edge
   order exactly. Edges that become identical (same src, dst and literals) collapse to one (``a | a`` has one
   edge). Every edge keeps its own literals: after merging, the in-edges of F may carry different ones (A -p2->
   F, B -p1-> F), and two edges may share (src, dst) with different literals (``(a | b) ; (c | d)``: q1 -c->
   F and q1 -d-> F; ``to_networkx`` is then a MultiDiGraph). Only merged sinks mix in-edge literals: an edge
   into a node with out-edges still carries that node's step. ``parse_spec(text, minimise=False)`` skips
   step 2.

All graph logic (reachability, discard table, hop distances) runs here once with networkx; jitted code only
indexes the resulting arrays.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import re
from collections.abc import Sequence

import flax.struct
import jax.numpy as jnp
import networkx as nx
import numpy as np

__all__ = [
    "KEYWORDS",
    "MAX_DEPTH",
    "MAX_EDGES",
    "MAX_POSITIONS",
    "MAX_TEXT",
    "NO_PATH",
    "SpecArrays",
    "SpecError",
    "SpecGraph",
    "parse_spec",
]

KEYWORDS = frozenset({"X", "G", "ensuring"})
#: ``hops_to_accept`` of a node from which no accepting node is reachable.
NO_PATH = 1 << 20

# Limits of what the compiler accepts: beyond them a spec is refused with a SpecError naming the limit,
# instead of a RecursionError (the parser recurses once per parenthesis) or a program of thousands of
# stacked edge policies that no device holds.
#: characters of specification text
MAX_TEXT = 10_000
#: levels of nested parentheses
MAX_DEPTH = 64
#: step occurrences (nodes of the position automaton besides q0)
MAX_POSITIONS = 512
#: edges of the compiled DAG (one learner per edge)
MAX_EDGES = 1024


class SpecError(ValueError):
    """Bad specification text (or a spec the environment cannot label); ``position`` is a 0-based offset."""

    def __init__(self, position: int, message: str):
        self.position = int(position)
        self.detail = message
        super().__init__(f"position {self.position}: {message}")


# --------------------------------------------------------------------------------------------- tokens
_TOKEN_RE = re.compile(r"\s*(?:([A-Za-z_][A-Za-z0-9_]*)|([!&;|()]))")
_PUNCT_NAMES = {"!": "'!'", "&": "'&'", ";": "';'", "|": "'|'", "(": "'('", ")": "')'"}


@dataclasses.dataclass(frozen=True)
class _Tok:
    kind: str  # "atom", "kw", one of "!&;|()", or "eof"
    text: str
    pos: int

    def describe(self) -> str:
        if self.kind == "eof":
            return "end of input"
        if self.kind == "atom":
            return f"atom {self.text!r}"
        if self.kind == "kw":
            return f"keyword {self.text!r}"
        return _PUNCT_NAMES[self.kind]


def _tokenize(text: str) -> list[_Tok]:
    toks: list[_Tok] = []
    i = 0
    while True:
        while i < len(text) and text[i].isspace():
            i += 1
        if i >= len(text):
            toks.append(_Tok("eof", "", len(text)))
            return toks
        m = _TOKEN_RE.match(text, i)
        if m is None:
            raise SpecError(
                i,
                f"unknown character {text[i]!r}: expected an atom ([A-Za-z_][A-Za-z0-9_]*), "
                "'!', '&', ';', '|', '(' or ')'",
            )
        if m.group(1) is not None:
            word = m.group(1)
            toks.append(_Tok("kw" if word in KEYWORDS else "atom", word, m.start(1)))
        else:
            toks.append(_Tok(m.group(2), m.group(2), m.start(2)))
        i = m.end()


# ------------------------------------------------------------------------------------------------ AST
@dataclasses.dataclass(frozen=True)
class _Step:
    pos: frozenset[str]
    neg: frozenset[str]
    offset: int


@dataclasses.dataclass(frozen=True)
class _Seq:
    parts: tuple


@dataclasses.dataclass(frozen=True)
class _Alt:
    parts: tuple


def _seq(parts: list) -> object:
    flat: list = []
    for p in parts:
        flat.extend(p.parts if isinstance(p, _Seq) else (p,))
    return flat[0] if len(flat) == 1 else _Seq(tuple(flat))


def _alt(parts: list) -> object:
    flat: list = []
    for p in parts:
        flat.extend(p.parts if isinstance(p, _Alt) else (p,))
    return flat[0] if len(flat) == 1 else _Alt(tuple(flat))


class _Parser:
    """Recursive-descent parser; every error names the offending position and what was expected."""

    _OPERAND = "an atom, '!' or '('"

    def __init__(self, text: str):
        self.text = text
        self.toks = _tokenize(text)
        self.i = 0
        self.depth = 0
        self.atom_offsets: dict[str, int] = {}

    # helpers
    @property
    def tok(self) -> _Tok:
        return self.toks[self.i]

    def _peek(self, k: int = 1) -> _Tok:
        return self.toks[min(self.i + k, len(self.toks) - 1)]

    def _next(self) -> _Tok:
        t = self.toks[self.i]
        self.i += 1
        return t

    def _fail(self, expected: str, after: _Tok | None = None) -> SpecError:
        t = self.tok
        if t.kind == "kw":
            return SpecError(
                t.pos,
                f"{t.text!r} is a keyword and cannot be used as an atom here (keywords: "
                f"{', '.join(sorted(KEYWORDS))}); expected {expected}",
            )
        where = f" after {after.describe()} at position {after.pos}" if after is not None else ""
        return SpecError(t.pos, f"expected {expected}{where} but found {t.describe()}")

    @contextlib.contextmanager
    def _nested(self, lp: _Tok):
        """One more level of parentheses (each is a few Python frames of this recursive parser)."""
        if self.depth >= MAX_DEPTH:
            raise SpecError(lp.pos, f"parentheses nested deeper than {MAX_DEPTH} levels (MAX_DEPTH)")
        self.depth += 1
        try:
            yield
        finally:
            self.depth -= 1

    def _atom(self, after: _Tok | None = None) -> _Tok:
        if self.tok.kind != "atom":
            raise self._fail("an atom", after)
        t = self._next()
        self.atom_offsets.setdefault(t.text, t.pos)
        return t

    # grammar
    def parse(self):
        if self.tok.kind == "eof":
            raise SpecError(self.tok.pos, "empty specification: expected an atom, '!' or '('")
        avoid: dict[str, int] = {}
        while self.tok.kind == "kw" and self.tok.text == "G":
            g = self._next()
            self._avoid_list(avoid, g)
            if self.tok.kind != "&":
                raise self._fail("'&' followed by the specification ('G !atom & phi')")
            amp = self._next()
            if self.tok.kind == "eof":
                raise self._fail(self._OPERAND, amp)
        expr = self._choice()
        if self.tok.kind == "kw" and self.tok.text == "ensuring":
            ens = self._next()
            self._avoid_list(avoid, ens)
        if self.tok.kind == ")":
            raise SpecError(self.tok.pos, "unmatched ')': no '(' is open here")
        if self.tok.kind != "eof":
            raise self._fail("'&', ';', '|', 'ensuring' or end of input")
        return expr, avoid

    def _avoid_list(self, avoid: dict[str, int], kw: _Tok) -> None:
        """``!a & !b ...`` (optionally parenthesised) after G / ensuring."""
        if self.tok.kind == "(":
            lp = self._next()
            with self._nested(lp):
                self._avoid_list(avoid, lp)
            if self.tok.kind != ")":
                raise SpecError(
                    self.tok.pos,
                    f"expected ')' to close '(' at position {lp.pos} but found {self.tok.describe()}",
                )
            self._next()
            return
        while True:
            if self.tok.kind != "!":
                raise self._fail(f"'!atom' (a negated atom to avoid) after {kw.text!r}", None)
            bang = self._next()
            a = self._atom(bang)
            avoid.setdefault(a.text, a.pos)
            # after 'ensuring', '& !b' continues the list; after 'G' the next '&' starts the spec
            # (write 'G !a & G !b & phi' or 'G (!a & !b) & phi' to avoid several atoms)
            if kw.text != "G" and self.tok.kind == "&" and self._peek().kind == "!":
                self._next()
                continue
            return

    def _choice(self, after: _Tok | None = None):
        parts = [self._seq(after)]
        while self.tok.kind == "|":
            op = self._next()
            parts.append(self._seq(op))
        return _alt(parts)

    def _seq(self, after: _Tok | None = None):
        parts = [self._conj(after)]
        while self.tok.kind == ";":
            op = self._next()
            parts.append(self._conj(op))
        return _seq(parts)

    def _conj(self, after: _Tok | None = None):
        first_tok = self.tok
        units = [self._unit(after)]
        while self.tok.kind == "&":
            amp = self._next()
            if self.tok.kind == "kw" and self.tok.text == "X":
                x = self._next()
                nxt = self._primary(x)
                if self.tok.kind == "&":
                    raise SpecError(
                        self.tok.pos,
                        "'&' after 'X (...)': in the appendix form 'p & X (phi)' the X part comes last; "
                        "expected ';', '|', ')' or end of input",
                    )
                return _seq([self._merge(units, first_tok), nxt])
            units.append(self._unit(amp))
        return self._merge(units, first_tok)

    def _merge(self, units: list, first_tok: _Tok):
        """Join the operands of ``&`` into one step; they must all be single steps (literals)."""
        if len(units) == 1:
            return units[0][0]
        pos: set[str] = set()
        neg: set[str] = set()
        for u, off in units:
            if not isinstance(u, _Step):
                raise SpecError(
                    off,
                    "'&' joins atoms or negated atoms into one step; this operand is a sequence or a "
                    "choice (write 'p & X (phi)' or 'p ; phi' for 'p, then phi')",
                )
            pos |= u.pos
            neg |= u.neg
        clash = sorted(pos & neg)
        if clash:
            raise SpecError(first_tok.pos, f"contradictory step: {clash[0]!r} and '!{clash[0]}' in one step")
        return _Step(frozenset(pos), frozenset(neg), first_tok.pos)

    def _unit(self, after: _Tok | None = None):
        t = self.tok
        return (self._primary(after), t.pos)

    def _primary(self, after: _Tok | None = None):
        t = self.tok
        if t.kind == "atom":
            self._atom()
            return _Step(frozenset({t.text}), frozenset(), t.pos)
        if t.kind == "!":
            bang = self._next()
            a = self._atom(bang)
            return _Step(frozenset(), frozenset({a.text}), t.pos)
        if t.kind == "(":
            lp = self._next()
            with self._nested(lp):
                inner = self._choice_in_parens(lp)
            if self.tok.kind != ")":
                raise SpecError(
                    self.tok.pos,
                    f"expected ')' to close '(' at position {lp.pos} (or '&', ';', '|') but found "
                    f"{self.tok.describe()}",
                )
            self._next()
            return inner
        if t.kind == "kw" and t.text == "X":
            raise SpecError(t.pos, "'X' must follow '&': the appendix form is 'p & X (phi)'")
        raise self._fail(self._OPERAND, after)

    def _choice_in_parens(self, lp: _Tok):
        if self.tok.kind == ")":
            raise SpecError(
                self.tok.pos, f"expected {self._OPERAND} after '(' at position {lp.pos} but found ')'"
            )
        return self._choice(lp)


# ------------------------------------------------------------------------------------ Glushkov automaton
def _glushkov(expr) -> tuple[list[_Step], list[int], list[int], dict[int, set[int]]]:
    """Positions (1-based, textual order), first, last and follow sets of a star-free, epsilon-free expr."""
    steps: list[_Step] = []
    follow: dict[int, set[int]] = {}

    def go(e) -> tuple[list[int], list[int]]:
        if isinstance(e, _Step):
            steps.append(e)
            p = len(steps)
            follow[p] = set()
            return [p], [p]
        if isinstance(e, _Alt):
            first: list[int] = []
            last: list[int] = []
            for part in e.parts:
                f, la = go(part)
                first += f
                last += la
            return first, last
        first, last = go(e.parts[0])
        for part in e.parts[1:]:
            f, la = go(part)
            for p in last:
                follow[p].update(f)
            last = la
        return first, last

    first, last = go(expr)
    return steps, first, last, follow


# ----------------------------------------------------------------------------------------------- arrays
@flax.struct.dataclass
class SpecArrays:
    """Static arrays of a SpecGraph for jitted code; props are indexed in one proposition order (P)."""

    edge_src: jnp.ndarray  # i32[E]
    edge_dst: jnp.ndarray  # i32[E]
    edge_props: jnp.ndarray  # bool[E, P]  positive literals of the edge (its own; not a node property)
    edge_neg: jnp.ndarray  # bool[E, P]  negated literals of the edge
    avoid: jnp.ndarray  # bool[P]  must not hold at any time
    out_edges: jnp.ndarray  # bool[N, E]
    in_edges: jnp.ndarray  # bool[N, E]
    discard_on_learn: jnp.ndarray  # bool[N, E]  edges to discard when an edge into n converges
    accepting: jnp.ndarray  # bool[N]
    hops_to_accept: jnp.ndarray  # i32[N]  min edges to an accepting node (NO_PATH if none)
    node_props: jnp.ndarray  # bool[N, P]  each node's step, positive (q0: none; merged sink: its first position's)
    node_neg: jnp.ndarray  # bool[N, P]  each node's step, negated (as node_props)

    @property
    def num_nodes(self) -> int:
        """Number of DAG nodes N."""
        return self.out_edges.shape[0]

    @property
    def num_edges(self) -> int:
        """Number of DAG edges E."""
        return self.out_edges.shape[1]

    @property
    def num_props(self) -> int:
        """Number of environment propositions P the arrays are laid out for."""
        return self.avoid.shape[0]


# -------------------------------------------------------------------------------------------- SpecGraph
@dataclasses.dataclass(frozen=True)
class SpecGraph:
    """The compiled DAG. Node 0 is q0; edge ids are positions in ``edges``; every array uses these ids."""

    text: str
    num_nodes: int
    edges: tuple[tuple[int, int, frozenset[str]], ...]  # (src, dst, positive props)
    edge_neg: tuple[frozenset[str], ...]  # negated literals per edge
    #: positive literals of each node's step (q0: empty). A node with out-edges was entered by exactly this
    #: step; a merged accepting sink may be entered by other literals too (read ``edges``): this is the step
    #: of its first position. Nothing in the training loop reads node labels, only edge labels.
    node_props: tuple[frozenset[str], ...]
    avoid: frozenset[str]
    accepting: frozenset[int]
    initial: int = 0
    node_neg: tuple[frozenset[str], ...] = ()
    #: first text offset of every atom (for error messages); not part of equality
    atom_offsets: tuple[tuple[str, int], ...] = dataclasses.field(default=(), compare=False)

    # basic views --------------------------------------------------------------------------------
    @property
    def num_edges(self) -> int:
        """Number of DAG edges E."""
        return len(self.edges)

    @property
    def propositions(self) -> tuple[str, ...]:
        """Every atom of the spec (positive, negated and avoided), sorted."""
        atoms: set[str] = set(self.avoid)
        for _, _, props in self.edges:
            atoms |= props
        for neg in self.edge_neg:
            atoms |= neg
        return tuple(sorted(atoms))

    @property
    def has_parallel_edges(self) -> bool:
        """Two edges with the same (src, dst) and different literals (only after merging, into a sink)."""
        pairs = [(s, d) for s, d, _ in self.edges]
        return len(set(pairs)) != len(pairs)

    def to_networkx(self) -> nx.DiGraph:
        """The DAG as an ``nx.DiGraph`` (node attrs initial / accepting / props, edge attrs props / neg / id).

        If the minimised DAG has parallel edges (``has_parallel_edges``, e.g. ``(a | b) ; (c | d)``: q1 -c-> F
        and q1 -d-> F), an ``nx.MultiDiGraph`` whose edge keys are the edge ids, so no edge is lost.
        """
        g = nx.MultiDiGraph() if self.has_parallel_edges else nx.DiGraph()
        for n in range(self.num_nodes):
            neg = self.node_neg[n] if self.node_neg else frozenset()
            g.add_node(
                n,
                initial=(n == self.initial),
                accepting=(n in self.accepting),
                props=self.node_props[n],
                neg=neg,
            )
        for i, (s, d, props) in enumerate(self.edges):
            if isinstance(g, nx.MultiDiGraph):
                g.add_edge(s, d, key=i, props=props, neg=self.edge_neg[i], id=i)
            else:
                g.add_edge(s, d, props=props, neg=self.edge_neg[i], id=i)
        return g

    def paths(self) -> list[list[int]]:
        """Every q0 -> F path, as a list of edge ids (sorted); parallel edges give distinct paths."""
        out_of: dict[int, list[int]] = {n: [] for n in range(self.num_nodes)}
        for i, (s, _, _) in enumerate(self.edges):
            out_of[s].append(i)
        out: list[list[int]] = []

        def walk(node: int, path: list[int]) -> None:  # a DAG: every walk is a simple path
            if node in self.accepting and path:
                out.append(list(path))
            for i in out_of[node]:
                path.append(i)
                walk(self.edges[i][1], path)
                path.pop()

        walk(self.initial, [])
        return sorted(out)

    def describe(self) -> str:
        """Human-readable edge list, e.g. ``e0: q0 -> q1 [Key1]``."""
        lines = [f"spec: {self.text}", f"nodes: {self.num_nodes}  edges: {self.num_edges}  "
                 f"accepting: {{{', '.join(f'q{a}' for a in sorted(self.accepting))}}}"]
        if self.avoid:
            lines.append(f"avoid throughout: {', '.join(sorted(self.avoid))}")
        for i, (s, d, props) in enumerate(self.edges):
            lits = sorted(props) + [f"!{a}" for a in sorted(self.edge_neg[i])]
            lines.append(f"e{i}: q{s} -> q{d} [{' & '.join(lits)}]")
        return "\n".join(lines)

    # validation against an environment ----------------------------------------------------------
    def validate(self, propositions: Sequence[str]) -> None:
        """Raise SpecError naming every atom the environment cannot label (and the ones it can)."""
        env = tuple(propositions)
        missing = [a for a in self.propositions if a not in set(env)]
        if not missing:
            return
        offsets = dict(self.atom_offsets)
        pos = min((offsets.get(a, 0) for a in missing), default=0)
        raise SpecError(
            pos,
            f"the environment cannot label {', '.join(repr(a) for a in missing)}; "
            f"it labels: {', '.join(env) if env else '(nothing)'}",
        )

    # arrays ---------------------------------------------------------------------------------------
    @functools.cached_property
    def arrays(self) -> SpecArrays:
        """SpecArrays with props in the spec's own sorted proposition order."""
        return self._build_arrays(self.propositions)

    def arrays_for(self, propositions: Sequence[str]) -> SpecArrays:
        """SpecArrays with props indexed in the ENVIRONMENT's proposition order (what jitted code uses)."""
        env = tuple(propositions)
        dup = sorted({p for p in env if env.count(p) > 1})
        if dup:
            raise ValueError(f"environment propositions must be unique; repeated: {', '.join(dup)}")
        self.validate(env)
        return self._build_arrays(env)

    def discard_table(self) -> np.ndarray:
        """bool[N, E]: edge e is discarded when an edge into n converges (see module docstring of teacher).

        e = (u, v) qualifies iff it lies before n on some q0 -> F path (q0 ->* u, v ->* n, n ->* F) and on
        no q0 -> F path that avoids n (checked on the graph with n removed).
        """
        g = self.to_networkx()
        n_nodes, q0 = self.num_nodes, self.initial
        acc = set(self.accepting)
        from_q0 = nx.descendants(g, q0) | {q0}
        to_f = set(acc)
        for f in acc:
            to_f |= nx.ancestors(g, f)
        table = np.zeros((n_nodes, self.num_edges), dtype=bool)
        for n in range(n_nodes):
            if n == q0 or n not in from_q0 or n not in to_f:
                continue
            h = g.copy()
            h.remove_node(n)
            h_from_q0 = nx.descendants(h, q0) | {q0}
            h_to_f = {f for f in acc if f != n}
            for f in list(h_to_f):
                h_to_f |= nx.ancestors(h, f)
            reach_n = nx.ancestors(g, n) | {n}  # nodes from which n is reachable
            for i, (u, v, _) in enumerate(self.edges):
                before = u in from_q0 and v in reach_n
                avoids = u != n and v != n and u in h_from_q0 and v in h_to_f
                table[n, i] = before and not avoids
        return table

    def _build_arrays(self, props: tuple[str, ...]) -> SpecArrays:
        idx = {p: i for i, p in enumerate(props)}
        n_nodes, n_edges, n_props = self.num_nodes, self.num_edges, len(props)

        def mask(atoms: frozenset[str]) -> np.ndarray:
            m = np.zeros(n_props, dtype=bool)
            m[[idx[a] for a in atoms]] = True
            return m

        src = np.array([s for s, _, _ in self.edges], dtype=np.int32).reshape(n_edges)
        dst = np.array([d for _, d, _ in self.edges], dtype=np.int32).reshape(n_edges)
        edge_props = np.stack([mask(p) for _, _, p in self.edges]).reshape(n_edges, n_props)
        edge_neg = np.stack([mask(p) for p in self.edge_neg]).reshape(n_edges, n_props)
        node_neg = self.node_neg or tuple(frozenset() for _ in range(n_nodes))
        node_props = np.stack([mask(p) for p in self.node_props]).reshape(n_nodes, n_props)
        node_negs = np.stack([mask(p) for p in node_neg]).reshape(n_nodes, n_props)
        out_edges = np.zeros((n_nodes, n_edges), dtype=bool)
        in_edges = np.zeros((n_nodes, n_edges), dtype=bool)
        out_edges[src, np.arange(n_edges)] = True
        in_edges[dst, np.arange(n_edges)] = True
        accepting = np.zeros(n_nodes, dtype=bool)
        accepting[sorted(self.accepting)] = True
        hops = np.full(n_nodes, NO_PATH, dtype=np.int32)
        rev = self.to_networkx().reverse(copy=True)
        for f in self.accepting:
            for node, d in nx.single_source_shortest_path_length(rev, f).items():
                hops[node] = min(hops[node], d)
        return SpecArrays(
            edge_src=jnp.asarray(src),
            edge_dst=jnp.asarray(dst),
            edge_props=jnp.asarray(edge_props),
            edge_neg=jnp.asarray(edge_neg),
            avoid=jnp.asarray(mask(self.avoid)),
            out_edges=jnp.asarray(out_edges),
            in_edges=jnp.asarray(in_edges),
            discard_on_learn=jnp.asarray(self.discard_table()),
            accepting=jnp.asarray(accepting),
            hops_to_accept=jnp.asarray(hops),
            node_props=jnp.asarray(node_props),
            node_neg=jnp.asarray(node_negs),
        )


# ---------------------------------------------------------------------------------------- minimisation
_Label = tuple[frozenset[str], frozenset[str]]  # (positive, negated) literals of an edge


def _minimise(
    num_nodes: int,
    edges: Sequence[tuple[int, int, _Label]],
    steps: Sequence[_Label],
    accepting: set[int],
) -> tuple[list[int], int]:
    """Merge equivalent nodes of the position DAG bottom-up; returns (class of each node, number of classes).

    ``edges`` must satisfy src < dst (position ids are a topological order), ``steps[n]`` is node n's own
    step (q0: empty). Nodes are visited in reverse topological order (highest id first); a node's signature
    is (accepting, its step if it has out-edges else None, the set of (edge label, successor class)) and
    nodes with equal signatures share a class. The step is part of the signature of a node with out-edges
    because its out-edges are sub-tasks that start where its step has just held (the teacher, the roll-in
    and the hand-built ``reset`` starts all tell ``Key1 ; Door`` from ``Key2 ; Door``): merging such nodes
    would merge distinct sub-tasks (the appendix DAG keeps q1 and q2 apart). A node without out-edges (every
    one of them is accepting) starts nothing, so all accepting sinks merge whatever step entered them:
    ``(p1 ; p2) | (p2 ; p1)`` gets one accepting node. q0 is never merged.
    """
    out: dict[int, list[tuple[int, _Label]]] = {n: [] for n in range(num_nodes)}
    for s, d, lab in edges:
        out[s].append((d, lab))
    sig_class: dict[tuple, int] = {}
    cls = [-1] * num_nodes
    for n in range(num_nodes - 1, -1, -1):
        succ = frozenset((lab, cls[d]) for d, lab in out[n])
        sig = ("q0",) if n == 0 else (n in accepting, steps[n] if out[n] else None, succ)
        cls[n] = sig_class.setdefault(sig, len(sig_class))
    return cls, len(sig_class)


def _renumber(cls: list[int], num_classes: int, edges: Sequence[tuple[int, int, _Label]]) -> list[int]:
    """New id of each class: deterministic topological order of the merged DAG, smallest first position
    first (Kahn's algorithm on a min-heap). Where nothing merged this is the identity, so such graphs keep
    their position ids; q0 stays 0 and every edge still has src < dst."""
    import heapq

    first = [min(n for n, c in enumerate(cls) if c == k) for k in range(num_classes)]
    succ: dict[int, set[int]] = {k: set() for k in range(num_classes)}
    for s, d, _ in edges:
        succ[cls[s]].add(cls[d])
    indeg = [0] * num_classes
    for k in range(num_classes):
        for j in succ[k]:
            indeg[j] += 1
    heap = [(first[k], k) for k in range(num_classes) if indeg[k] == 0]
    heapq.heapify(heap)
    new_id = [-1] * num_classes
    nxt = 0
    while heap:
        _, k = heapq.heappop(heap)
        new_id[k] = nxt
        nxt += 1
        for j in succ[k]:
            indeg[j] -= 1
            if indeg[j] == 0:
                heapq.heappush(heap, (first[j], j))
    return new_id


# ------------------------------------------------------------------------------------------------ entry
def parse_spec(text: str, *, minimise: bool = True) -> SpecGraph:
    """Compile specification text to its minimised position-automaton DAG; bad text raises SpecError.

    ``minimise=False`` keeps the raw position (Glushkov) automaton: one node per step occurrence.
    """
    if not isinstance(text, str):
        raise TypeError(f"spec must be a str, got {type(text).__name__}")
    if len(text) > MAX_TEXT:
        raise SpecError(MAX_TEXT, f"specification longer than {MAX_TEXT} characters (MAX_TEXT): {len(text)}")
    parser = _Parser(text)
    expr, avoid = parser.parse()
    steps, first, last, follow = _glushkov(expr)
    if len(steps) > MAX_POSITIONS:
        raise SpecError(steps[MAX_POSITIONS].offset, f"more than {MAX_POSITIONS} steps (MAX_POSITIONS): "
                        f"{len(steps)}")
    for s in steps:
        clash = sorted(s.pos & set(avoid))
        if clash:
            raise SpecError(
                s.offset, f"step requires {clash[0]!r}, which the spec avoids throughout (!{clash[0]})"
            )
    pairs = sorted({(0, p) for p in first} | {(p, q) for p, qs in follow.items() for q in qs})
    node_step: list[_Label] = [(frozenset(), frozenset())] + [(s.pos, s.neg) for s in steps]
    edges = [(s, d, node_step[d]) for s, d in pairs]  # Glushkov: an edge carries its target's step
    num_nodes = len(node_step)
    accepting = set(last)
    if minimise:
        cls, k = _minimise(num_nodes, edges, node_step, accepting)
        new_id = _renumber(cls, k, edges)
        node_of = [new_id[c] for c in cls]
        rep = [min(n for n in range(num_nodes) if node_of[n] == m) for m in range(k)]
        merged: dict[tuple, int] = {}
        for i, (s, d, lab) in enumerate(edges):  # identical edges (same src, dst, label) collapse
            merged.setdefault((node_of[s], node_of[d], lab), i)
        edges = sorted(merged, key=lambda e: (e[0], e[1], merged[e]))
        node_step = [node_step[r] for r in rep]  # a merged sink: the step of its first position
        accepting = {node_of[n] for n in accepting}
        num_nodes = k
    if len(edges) > MAX_EDGES:
        raise SpecError(0, f"the spec compiles to {len(edges)} edges, more than {MAX_EDGES} (MAX_EDGES)")
    offsets = dict(parser.atom_offsets)
    for a, off in avoid.items():
        offsets.setdefault(a, off)
    return SpecGraph(
        text=text,
        num_nodes=num_nodes,
        edges=tuple((s, d, lab[0]) for s, d, lab in edges),
        edge_neg=tuple(lab[1] for _, _, lab in edges),
        node_props=tuple(st[0] for st in node_step),
        avoid=frozenset(avoid),
        accepting=frozenset(accepting),
        initial=0,
        node_neg=tuple(st[1] for st in node_step),
        atom_offsets=tuple(sorted(offsets.items(), key=lambda kv: kv[1])),
    )
