"""The geometric task network ``G = (V, E, f)`` (paper Sec. IV-B, eqs. 7-10).

Nodes are skills plus the virtual ``"start"`` and ``"stop"``; ``E`` holds the allowed transitions;
``f(v)`` is an edge selector over v's outgoing edges, fed with the edge feature
``h(s, s_G)`` of :class:`gtn_torch.features.EdgeFeature` computed for node ``v`` (its objects).
The class labels of a node's selector are the successor node names.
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
    """

    def __init__(
        self,
        feature: FeatureExtractor,
        selector_type: str = "LogisticSelector",
        selector_params: Mapping[str, Any] | None = None,
        nodes: Sequence[str] = (),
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
                    sel.set_blocks(self.feature.blocks(node))
                except GtnInputError:
                    pass
        return self.selectors[node]

    # ------------------------------------------------------------- learning
    def edge_feature(self, node: str, state: State, goal: State) -> torch.Tensor:
        """(d,) ``h(state, goal)`` for the outgoing edges of ``node``."""
        return self.feature(state, node, goal)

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
        nodes, states = plan[0::2], plan[1::2]
        for i, s in enumerate(states):
            if not isinstance(s, State):
                raise GtnInputError(f"plan[{2 * i + 1}]: expected a State, got {type(s).__name__}")
        for i, a in enumerate(nodes):
            if not isinstance(a, str):
                raise GtnInputError(f"plan[{2 * i}]: expected a node name (str), got {type(a).__name__}")
        goal = states[-1]
        touched = set()
        for n in range(len(states)):
            src, dst = nodes[n], nodes[n + 1]
            self.add_sample(src, self.edge_feature(src, states[n], goal), dst, refit=False)
            touched.add(src)
        if refit:
            for node in touched:
                self.selectors[node].refit()

    def edge_probabilities(
        self, node: str, state: State, goal: State
    ) -> tuple[dict[str, float], torch.Tensor | None]:
        """``{successor: rho_e}`` over node's outgoing edges and the feature used (None without edges)."""
        succ = self.successors(node)
        if not succ:
            return {}, None
        h = self.edge_feature(node, state, goal)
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

    def draw(self, path_or_ax: Any = None):
        """Draw the network (networkx + matplotlib, Agg). ``path_or_ax``: a file path (saved), an
        Axes (drawn into) or None; returns the matplotlib Figure."""
        import matplotlib

        if isinstance(path_or_ax, (str, os.PathLike)) or path_or_ax is None:
            matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt
        import networkx as nx

        g = self.to_networkx()
        if path_or_ax is None or isinstance(path_or_ax, (str, os.PathLike)):
            fig, ax = plt.subplots(figsize=(6, 4))
        else:
            ax = path_or_ax
            fig = ax.figure
        try:
            pos = nx.nx_agraph.graphviz_layout(g, prog="dot")
        except Exception:  # pygraphviz is optional; fall back to a pure-Python layout
            pos = nx.kamada_kawai_layout(g) if g.number_of_nodes() > 2 else nx.circular_layout(g)
        colors = ["#9ecae1" if n in (START, STOP) else "#fdd49e" for n in g.nodes]
        nx.draw_networkx(g, pos, ax=ax, node_color=colors, node_size=900, font_size=8, arrows=True)
        nx.draw_networkx_edge_labels(
            g, pos, ax=ax, edge_labels=nx.get_edge_attributes(g, "samples"), font_size=7
        )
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
            gtn = cls(feat, state["selector_type"], state["selector_params"])
            gtn.nodes = list(state["nodes"])
            gtn.edges = {k: list(v) for k, v in state["edges"].items()}
            gtn.selectors = {k: selector_from_state(s) for k, s in state["selectors"].items()}
        except KeyError as err:
            raise ModelFormatError(f"GTN state is missing field {err.args[0]!r}") from None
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
        return cls.from_state_dict(state, feature)


def default_gtn(feature: FeatureExtractor, **selector_params: Any) -> GeometricTaskNetwork:
    """A GTN with :class:`LogisticSelector` edge selectors."""
    return GeometricTaskNetwork(feature, LogisticSelector.__name__, selector_params)
