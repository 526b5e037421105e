"""The geometric task network ``G = (V, E, f)`` (paper Sec. IV-B, eqs. 7-10).

Nodes are skills plus the virtual ``"start"`` and ``"stop"``; ``E`` holds the allowed transitions;
``f(v)`` is an edge selector over v's outgoing edges, fed with the edge feature
``h(s, s_G)`` of :class:`gtn_torch.features.EdgeFeature` computed for node ``v`` (its objects).
The class labels of a node's selector are the successor node names.

Beyond the paper, ``node_branches`` lets a node's selector also see which branch of the node's skill
has just run: ``h`` gets a one-hot over the skill's branches (block ``branch/<node>``; zeros when not
known). What a skill just did often decides what comes next (a cap picked from its side goes on the peg
another way than one picked from the top), and one number per branch says it without the selector
having to read it back from the poses.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from gtn_torch.errors import GtnInputError, ModelFormatError
from gtn_torch.features.extractors import FeatureExtractor, extractor_from_config
from gtn_torch.selectors.base import SELECTORS, Selector, selector_from_state
from gtn_torch.selectors.logistic import LogisticSelector
from gtn_torch.state import State

START = "start"
STOP = "stop"
FORMAT_VERSION = 1


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file, fsync and ``os.replace`` (never half-written)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    try:  # make the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


class GeometricTaskNetwork:
    """Nodes, edges and one edge selector per node with outgoing edges.

    Args:
        feature: edge feature extractor, called as ``feature(state, node, goal)``.
        selector_type: registered selector class name for new nodes (default ``"LogisticSelector"``).
        selector_params: keyword arguments for new selectors (JSON-able; saved with the network).
        nodes: skill names to create up front (``start`` and ``stop`` always exist).
        node_branches: ``{node: branch names}``: these nodes' edge features end with a one-hot of the
            branch their skill just ran (module docstring); saved with the network.
    """

    def __init__(
        self,
        feature: FeatureExtractor,
        selector_type: str = "LogisticSelector",
        selector_params: Mapping[str, Any] | None = None,
        nodes: Sequence[str] = (),
        node_branches: Mapping[str, Sequence[str]] | None = None,
    ) -> None:
        selector_params = dict(selector_params or {})
        # a config's edge_params may name the type (configs/selector/*.yaml): it wins over the default
        selector_type = str(selector_params.pop("selector_type", selector_type))
        if selector_type not in SELECTORS:
            raise GtnInputError(f"selector_type: expected one of {sorted(SELECTORS)}, got {selector_type!r}")
        if SELECTORS[selector_type].needs_state:
            raise GtnInputError(f"selector_type: {selector_type} needs states, edge selectors take features")
        self.feature = feature
        self.selector_type = selector_type
        self.selector_params = dict(selector_params or {})
        self.nodes: list[str] = [START, STOP]
        self.edges: dict[str, list[str]] = {}
        self.selectors: dict[str, Selector] = {}
        self.node_branches = _check_node_branches(node_branches)
        for n in nodes:
            self.add_node(n)

    # ---------------------------------------------------------------- graph
    def add_node(self, node: str) -> None:
        if not isinstance(node, str) or not node:
            raise GtnInputError(f"node: expected a non-empty str, got {node!r}")
        if node not in self.nodes:
            self.nodes.append(node)

    def add_edge(self, src: str, dst: str) -> bool:
        """Add edge ``(src, dst)``; True if it is new."""
        if src == STOP:
            raise GtnInputError("add_edge: 'stop' has no outgoing edges")
        if dst == START:
            raise GtnInputError("add_edge: no edge may enter 'start'")
        self.add_node(src)
        self.add_node(dst)
        out = self.edges.setdefault(src, [])
        if dst in out:
            return False
        out.append(dst)
        self.selector(src).add_class(dst)
        return True

    def successors(self, node: str) -> list[str]:
        return list(self.edges.get(node, []))

    def edge_list(self) -> list[tuple[str, str]]:
        return [(u, v) for u, vs in self.edges.items() for v in vs]

    def selector(self, node: str) -> Selector:
        """The edge selector of ``node`` (created empty on first use)."""
        if node not in self.selectors:
            self.selectors[node] = sel = SELECTORS[self.selector_type](**self.selector_params)
            if hasattr(sel, "set_blocks") and hasattr(self.feature, "blocks"):
                try:  # named feature blocks (ARD, explanations); a node the feature does not know has none
                    sel.set_blocks(self.feature_blocks(node))
                except GtnInputError:
                    pass
        return self.selectors[node]

    # ------------------------------------------------------------- learning
    def edge_feature(self, node: str, state: State, goal: State, branch: str | None = None) -> torch.Tensor:
        """(d,) ``h(state, goal)`` for the outgoing edges of ``node``; ``branch``: the branch of ``node``'s
        skill that just ran (used by ``node_branches``' nodes, ignored by the others)."""
        h = self.feature(state, node, goal)
        branches = self.node_branches.get(node)
        if branches is None:
            return h
        one_hot = torch.zeros(len(branches), dtype=h.dtype)
        if branch is not None:
            if branch not in branches:
                raise GtnInputError(f"branch: {branch!r} is not a branch of node {node!r} {list(branches)}")
            one_hot[branches.index(branch)] = 1.0
        return torch.cat([h, one_hot])

    def feature_dim(self, node: str) -> int:
        """Length of :meth:`edge_feature` at ``node``."""
        return int(self.feature.dim(node)) + len(self.node_branches.get(node, ()))

    def feature_blocks(self, node: str) -> list[tuple[str, int]]:
        """``[(block name, size)]`` of :meth:`edge_feature` at ``node``: the extractor's, then ``branch/{node}``."""
        branches = self.node_branches.get(node)
        return list(self.feature.blocks(node)) + ([(f"branch/{node}", len(branches))] if branches else [])

    def add_sample(self, node: str, features: torch.Tensor, next_node: str, refit: bool = True) -> bool:
        """Add edge ``(node, next_node)`` if new and the sample ``(features, next_node)`` to ``f(node)``.

        Returns True if the edge was new.
        """
        new = self.add_edge(node, next_node)
        self.selector(node).add_sample(features, next_node, refit=refit)
        return new

    def learn_from_plan(self, plan: Sequence[Any], refit: bool = True) -> None:
        """Learn from a complete plan ``[start, s_0, a_0, s_1, a_1, ..., s_G, stop]`` (eq. 7).

        Every triple ``(a_n, s_{n+1}, a_{n+1})`` adds edge ``(a_n, a_{n+1})`` and the sample
        ``(h(s_{n+1}, s_G), a_{n+1})`` to ``f(a_n)`` (with ``a_{-1} = start``, ``s_G`` = last state).
        An action ``a_n`` is a skill name or a ``(skill, branch)`` pair; with ``node_branches`` a node
        listed there needs the pair (its feature holds the branch).
        """
        plan = list(plan)
        if len(plan) < 3 or len(plan) % 2 == 0:
            raise GtnInputError(
                f"plan: expected [start, s_0, a_0, ..., s_G, stop] (odd length >= 3), got length {len(plan)}"
            )
        if plan[0] != START or plan[-1] != STOP:
            raise GtnInputError(
                f"plan: must begin with {START!r} and end with {STOP!r}, got {plan[0]!r} ... {plan[-1]!r}"
            )
        actions, states = plan[0::2], plan[1::2]
        for i, s in enumerate(states):
            if not isinstance(s, State):
                raise GtnInputError(f"plan[{2 * i + 1}]: expected a State, got {type(s).__name__}")
        nodes, branches = [], []
        for i, a in enumerate(actions):
            if isinstance(a, tuple) and len(a) == 2 and all(isinstance(x, str) for x in a):
                a, b = a
            elif isinstance(a, str):
                b = None
            else:
                raise GtnInputError(f"plan[{2 * i}]: expected a node name or a (skill, branch) pair, got {a!r:.60}")
            if b is None and a in self.node_branches:
                raise GtnInputError(f"plan[{2 * i}]: node {a!r} has node_branches; give ({a!r}, branch)")
            nodes.append(a)
            branches.append(b)
        goal = states[-1]
        touched = set()
        for n in range(len(states)):
            src, dst = nodes[n], nodes[n + 1]
            self.add_sample(src, self.edge_feature(src, states[n], goal, branches[n]), dst, refit=False)
            touched.add(src)
        if refit:
            for node in touched:
                self.selectors[node].refit()

    def edge_probabilities(
        self, node: str, state: State, goal: State, branch: str | None = None
    ) -> tuple[dict[str, float], torch.Tensor | None]:
        """``{successor: rho_e}`` over node's outgoing edges and the feature used (None without edges);
        ``branch`` as for :meth:`edge_feature`."""
        succ = self.successors(node)
        if not succ:
            return {}, None
        h = self.edge_feature(node, state, goal, branch)
        return self.selector(node).proba_dict(h), h

    def refit_all(self) -> None:
        for sel in self.selectors.values():
            if sel.n_samples:
                sel.refit()

    # -------------------------------------------------------------- display
    def to_dot(self) -> str:
        """Graphviz text: nodes, edges labelled with their sample counts."""
        lines = ["digraph GTN {", "  rankdir=LR;"]
        for n in self.nodes:
            shape = "doublecircle" if n in (START, STOP) else "box"
            lines.append(f'  "{n}" [shape={shape}];')
        for u, v in self.edge_list():
            count = self.selectors[u].class_counts().get(v, 0) if u in self.selectors else 0
            lines.append(f'  "{u}" -> "{v}" [label="{count}"];')
        lines.append("}")
        return "\n".join(lines) + "\n"

    def to_networkx(self):
        import networkx as nx

        g = nx.DiGraph()
        g.add_nodes_from(self.nodes)
        for u, v in self.edge_list():
            g.add_edge(u, v, samples=self.selectors[u].class_counts().get(v, 0))
        return g

    def layers(self) -> dict[str, int]:
        """Layer of each node for drawing: the longest path from ``start`` over the network with the
        edges that close a cycle left out (depth-first from ``start``); ``stop`` is last, and nodes
        not reachable from ``start`` follow it."""
        g = {n: [v for v in self.successors(n)] for n in self.nodes}
        acyclic: dict[str, list[str]] = {n: [] for n in self.nodes}
        colour: dict[str, int] = {}  # 1: on the DFS stack, 2: done

        def visit(u: str) -> None:
            colour[u] = 1
            for v in g.get(u, []):
                if colour.get(v) == 1:
                    continue  # a back edge: drawn, but not used for the layers
                acyclic[u].append(v)
                if v not in colour:
                    visit(v)
            colour[u] = 2

        order = [START, *[n for n in self.nodes if n != START]]
        for n in order:
            if n not in colour and n in g:
                visit(n)
        layer = {n: 0 for n in self.nodes}
        changed = True
        while changed:  # longest path on a DAG: relax until no change (at most |V| rounds)
            changed = False
            for u in self.nodes:
                for v in acyclic[u]:
                    if layer[v] < layer[u] + 1:
                        layer[v], changed = layer[u] + 1, True
        if STOP in layer:
            layer[STOP] = max([layer[n] + 1 for n in self.nodes if n != STOP] + [layer[STOP]])
        return layer

    def draw(self, path_or_ax: Any = None, edge_values: Mapping[tuple[str, str], str] | None = None):
        """Draw the network left to right in layers (:meth:`layers`), nodes as labelled boxes that do
        not overlap, each edge labelled with its sample count (or ``edge_values[(u, v)]``).

        ``path_or_ax``: a file path (saved), an Axes (drawn into) or None; returns the Figure.
        """
        import matplotlib

        if isinstance(path_or_ax, (str, os.PathLike)) or path_or_ax is None:
            matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        layer = self.layers()
        columns: dict[int, list[str]] = {}
        for n in self.nodes:
            columns.setdefault(layer[n], []).append(n)
        # order each column by the mean row of its predecessors (fewer crossings), then by name
        row: dict[str, float] = {}
        preds: dict[str, list[str]] = {n: [] for n in self.nodes}
        for u, v in self.edge_list():
            preds[v].append(u)
        for k in sorted(columns):
            def key(n: str) -> tuple[float, str]:
                placed = [row[p] for p in preds[n] if p in row]
                return (sum(placed) / len(placed) if placed else 0.0, n)

            col = sorted(columns[k], key=key)
            for i, n in enumerate(col):
                row[n] = i - (len(col) - 1) / 2
        pos = {n: (2.0 * layer[n], -1.2 * row[n]) for n in self.nodes}
        n_cols = max(columns) + 1 if columns else 1
        n_rows = max((len(c) for c in columns.values()), default=1)
        if path_or_ax is None or isinstance(path_or_ax, (str, os.PathLike)):
            fig, ax = plt.subplots(figsize=(max(4.0, 1.9 * n_cols), max(2.5, 1.0 * n_rows + 1.2)))
        else:
            ax = path_or_ax
            fig = ax.figure
        ax.set_xlim(-1.0, 2.0 * (n_cols - 1) + 1.0)
        ys = [y for _, y in pos.values()] or [0.0]
        ax.set_ylim(min(ys) - 0.9, max(ys) + 0.9)
        counts = {u: self.selectors[u].class_counts() if u in self.selectors else {} for u in self.nodes}
        boxes = {}
        for n, (x, y) in pos.items():
            fc = "#9ecae1" if n in (START, STOP) else "#fdd49e"
            boxes[n] = ax.text(x, y, n, fontsize=8, ha="center", va="center", zorder=4,
                               bbox=dict(boxstyle="round,pad=0.4", fc=fc, ec="#444444"))
        for u, v in self.edge_list():
            (x0, y0), (x1, y1) = pos[u], pos[v]
            back = layer[v] <= layer[u]
            skip = not back and layer[v] - layer[u] > 1 and abs(y1 - y0) < 1e-9  # would run through a box
            rad = 0.35 if back else (0.25 if skip else 0.0)
            # the arrow is clipped at the two node boxes, so it always shows between them
            ax.annotate("", xy=(x1, y1), xytext=(x0, y0), zorder=2, arrowprops=dict(
                arrowstyle="-|>", connectionstyle=f"arc3,rad={rad}", patchA=boxes[u].get_bbox_patch(),
                patchB=boxes[v].get_bbox_patch(), shrinkA=2, shrinkB=2, lw=1.0,
                color="#b35806" if back else "#555555"))
            label = edge_values.get((u, v)) if edge_values else None
            label = str(counts[u].get(v, 0)) if label is None else label
            # the midpoint of the quadratic arc (arc3 bends in display space): the chord's midpoint
            # moved by rad / 2 of the chord across it
            (p0x, p0y), (p1x, p1y) = ax.transData.transform([(x0, y0), (x1, y1)])
            mid = ((p0x + p1x) / 2 + 0.5 * rad * (p1y - p0y), (p0y + p1y) / 2 - 0.5 * rad * (p1x - p0x))
            mx, my = ax.transData.inverted().transform(mid)
            ax.text(mx, my, label, fontsize=7, ha="center", va="center", zorder=3,
                    bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none"))
        ax.set_title("task network (edge label: samples of the source node's selector)", fontsize=8)
        ax.set_axis_off()
        if isinstance(path_or_ax, (str, os.PathLike)):
            fig.savefig(path_or_ax, bbox_inches="tight")
            plt.close(fig)
        return fig

    # ---------------------------------------------------------- persistence
    def state_dict(self) -> dict:
        return {
            "format": "gtn_torch.GeometricTaskNetwork",
            "format_version": FORMAT_VERSION,
            "feature": self.feature.config(),
            "selector_type": self.selector_type,
            "selector_params": dict(self.selector_params),
            "nodes": list(self.nodes),
            "edges": {k: list(v) for k, v in self.edges.items()},
            "selectors": {k: s.to_json_dict() for k, s in self.selectors.items()},
            "node_branches": {k: list(v) for k, v in self.node_branches.items()},
        }

    @classmethod
    def from_state_dict(cls, state: Mapping, feature: FeatureExtractor | None = None) -> GeometricTaskNetwork:
        if (
            state.get("format") != "gtn_torch.GeometricTaskNetwork"
            or state.get("format_version") != FORMAT_VERSION
        ):
            raise ModelFormatError(
                f"GTN state: expected format 'gtn_torch.GeometricTaskNetwork' version {FORMAT_VERSION}, got "
                f"{state.get('format')!r} version {state.get('format_version')!r}"
            )
        try:
            feat = feature if feature is not None else extractor_from_config(state["feature"])
            # node_branches: absent in files written before it existed (none)
            gtn = cls(feat, state["selector_type"], state["selector_params"],
                      node_branches=state.get("node_branches"))
            nodes, edges, selectors = state["nodes"], state["edges"], state["selectors"]
        except KeyError as err:
            raise ModelFormatError(f"GTN state is missing field {err.args[0]!r}") from None
        except (TypeError, GtnInputError) as err:
            if isinstance(err, ModelFormatError):
                raise
            raise ModelFormatError(f"GTN state: {err}") from None
        _check_graph(nodes, edges, selectors)
        try:
            gtn.nodes = list(nodes)
            gtn.edges = {k: list(v) for k, v in edges.items()}
            gtn.selectors = {k: selector_from_state(s) for k, s in selectors.items()}
        except KeyError as err:
            raise ModelFormatError(f"GTN state is missing field {err.args[0]!r}") from None
        for node, sel in gtn.selectors.items():
            extra = sorted(set(sel.classes) - set(gtn.edges.get(node, [])))
            if extra:
                raise ModelFormatError(
                    f"GTN state: selectors[{node!r}] has classes {extra} that are not edges of {node!r} "
                    f"{gtn.edges.get(node, [])}"
                )
        return gtn

    def save(self, path: str | os.PathLike) -> None:
        """JSON file (atomic write)."""
        atomic_write_text(path, json.dumps(self.state_dict()))

    @classmethod
    def load(cls, path: str | os.PathLike, feature: FeatureExtractor | None = None) -> GeometricTaskNetwork:
        try:
            state = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as err:
            raise ModelFormatError(f"{path}: cannot read a GTN file: {err}") from None
        if not isinstance(state, Mapping):
            raise ModelFormatError(f"{path}: expected a JSON object, got {type(state).__name__}")
        try:
            return cls.from_state_dict(state, feature)
        except ModelFormatError as err:
            raise ModelFormatError(f"{path}: {err}") from None


def _check_graph(nodes: Any, edges: Any, selectors: Any) -> None:
    """Nodes are unique non-empty names with start and stop; edges join existing nodes (none out of
    stop, none into start); selectors belong to existing nodes."""
    if not isinstance(nodes, list) or not all(isinstance(n, str) and n for n in nodes):
        raise ModelFormatError(f"GTN state: field 'nodes' must be a list of non-empty names, got {nodes!r:.80}")
    if len(set(nodes)) != len(nodes):
        raise ModelFormatError(f"GTN state: field 'nodes' repeats a name: {nodes}")
    for n in (START, STOP):
        if n not in nodes:
            raise ModelFormatError(f"GTN state: field 'nodes' lacks {n!r}: {nodes}")
    if not isinstance(edges, Mapping):
        raise ModelFormatError(f"GTN state: field 'edges' must be an object, got {type(edges).__name__}")
    for src, dsts in edges.items():
        if src not in nodes:
            raise ModelFormatError(f"GTN state: edges[{src!r}]: {src!r} is not a node {nodes}")
        if src == STOP:
            raise ModelFormatError("GTN state: edges['stop']: 'stop' has no outgoing edges")
        if not isinstance(dsts, list) or len(set(map(str, dsts))) != len(dsts):
            raise ModelFormatError(f"GTN state: edges[{src!r}] must be a list without repeats, got {dsts!r:.80}")
        for dst in dsts:
            if dst not in nodes:
                raise ModelFormatError(f"GTN state: edge {src!r} -> {dst!r} ends at a node that does not exist")
            if dst == START:
                raise ModelFormatError(f"GTN state: edge {src!r} -> 'start': no edge may enter 'start'")
    if not isinstance(selectors, Mapping):
        raise ModelFormatError(f"GTN state: field 'selectors' must be an object, got {type(selectors).__name__}")
    for node in selectors:
        if node not in nodes:
            raise ModelFormatError(f"GTN state: selectors[{node!r}]: {node!r} is not a node {nodes}")


def _check_node_branches(node_branches: Any) -> dict[str, tuple[str, ...]]:
    if node_branches is None:
        return {}
    if not isinstance(node_branches, Mapping):
        raise GtnInputError(f"node_branches: expected {{node: [branch, ...]}}, got {type(node_branches).__name__}")
    out = {}
    for node, branches in node_branches.items():
        if (
            not isinstance(node, str) or node in (START, STOP) or isinstance(branches, str)
            or not isinstance(branches, Sequence) or not branches
            or not all(isinstance(b, str) and b for b in branches) or len(set(branches)) != len(branches)
        ):
            raise GtnInputError(
                f"node_branches[{node!r}]: expected a skill node and a list of distinct branch names, "
                f"got {branches!r:.80}"
            )
        out[node] = tuple(branches)
    return out


def default_gtn(feature: FeatureExtractor, **selector_params: Any) -> GeometricTaskNetwork:
    """A GTN with :class:`LogisticSelector` edge selectors."""
    return GeometricTaskNetwork(feature, LogisticSelector.__name__, selector_params)
