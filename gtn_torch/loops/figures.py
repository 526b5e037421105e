"""Figures for the dashboards: decision regions of a selector (the paper's Fig. 7) and input curves.

Headless runs get matplotlib's Agg backend by its own fallback (no display); the backend is not
forced here, so a notebook that imports this module keeps its inline figures.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import matplotlib.pyplot as plt
import numpy as np
import torch


def plot_decision_regions(
    predict_proba: Callable[[torch.Tensor], torch.Tensor],
    features_at: Callable[[float, float], torch.Tensor],
    x_range: tuple[float, float],
    y_range: tuple[float, float],
    class_names: Sequence[str],
    samples: Sequence[tuple[float, float, str]] = (),
    resolution: int = 60,
    axis_labels: tuple[str, str] = ("x [m]", "y [m]"),
    title: str = "",
) -> plt.Figure:
    """Colour a 2-D slice of state space by the selector's decision and shade it by its confidence.

    Args:
        predict_proba: maps features (N, d) to class probabilities (N, C), C = len(class_names).
        features_at: maps one point (x, y) of the slice to its feature vector (d,).
        x_range, y_range: the slice's extent.
        class_names: names of the C classes, in the order of ``predict_proba``'s columns.
        samples: training samples drawn on top as (x, y, class name).
        resolution: grid points per axis.
    Returns:
        the figure (caller closes it).
    """
    xs = np.linspace(*x_range, resolution)
    ys = np.linspace(*y_range, resolution)
    feats = torch.stack([features_at(float(x), float(y)) for y in ys for x in xs])
    with torch.no_grad():
        proba = predict_proba(feats).reshape(resolution, resolution, -1).cpu().numpy()
    decision = proba.argmax(-1)
    confidence = proba.max(-1)
    cmap = plt.get_cmap("tab10")
    fig, ax = plt.subplots(figsize=(5.0, 4.2), dpi=100)
    rgb = cmap(decision % 10)[..., :3]
    # Low confidence fades to white: where the robot would ask.
    shade = 0.25 + 0.75 * confidence[..., None]
    ax.imshow(1.0 - shade * (1.0 - rgb), origin="lower", extent=(*x_range, *y_range), aspect="auto")
    contour = ax.contour(xs, ys, confidence, levels=[0.8], colors="k", linewidths=0.8)
    ax.clabel(contour, fmt={0.8: "0.8"}, fontsize=7)
    index = {name: i for i, name in enumerate(class_names)}
    for x, y, name in samples:
        ax.scatter([x], [y], color=cmap(index.get(name, 0) % 10), edgecolor="k", s=30, zorder=3)
    handles = [plt.Rectangle((0, 0), 1, 1, color=cmap(i % 10)) for i in range(len(class_names))]
    ax.legend(handles, class_names, fontsize=7, loc="upper right", framealpha=0.8)
    ax.set_xlabel(axis_labels[0])
    ax.set_ylabel(axis_labels[1])
    ax.set_title(title or "selector decision (shade: confidence, line: 0.8)", fontsize=9)
    fig.tight_layout()
    return fig


def plot_inputs_per_block(
    ours: dict[str, Sequence[float]],
    paper: dict[str, Sequence[float]] | None = None,
    block: int = 5,
    title: str = "human inputs per block of executions",
) -> plt.Figure:
    """Bar chart of inputs per block of ``block`` executions, ours beside the paper's (Fig. 8).

    Args:
        ours / paper: series name (e.g. "skill", "branch") -> inputs per block.
    """
    names = list(ours)
    n_blocks = max(len(v) for v in ours.values())
    fig, ax = plt.subplots(figsize=(6.0, 3.5), dpi=100)
    width = 0.8 / (len(names) * (2 if paper else 1))
    x = np.arange(n_blocks)
    offset = 0
    for name in names:
        ax.bar(
            x + offset * width,
            list(ours[name]) + [0] * (n_blocks - len(ours[name])),
            width,
            label=f"ours: {name}",
        )
        offset += 1
        if paper and name in paper:
            vals = list(paper[name])[:n_blocks]
            ax.bar(
                x + offset * width,
                vals + [0] * (n_blocks - len(vals)),
                width,
                alpha=0.5,
                hatch="//",
                label=f"paper: {name}",
            )
            offset += 1
    ax.set_xticks(x + width * (offset - 1) / 2)
    ax.set_xticklabels([f"{i * block + 1}-{(i + 1) * block}" for i in range(n_blocks)])
    ax.set_xlabel("executions")
    ax.set_ylabel("human inputs")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def branch_selector_regions(coordinator, start_states, skill: str | None = None, margin: float = 0.05) -> plt.Figure:
    """Decision regions of one skill's branch selector over the x-y position of its first object.

    Args:
        coordinator: holds ``branch_selectors``, ``branch_feature`` and ``skills``.
        start_states: skill -> [(State, branch)] (e.g. the demonstrations' start states); the first
            state of ``skill`` is the slice's base state, all of them are drawn as samples.
        skill: which skill (default: the one with the most branches).
    """
    import dataclasses

    skills = coordinator.skills
    skill = skill or max(skills, key=lambda s: (len(skills[s].branches), s))
    spec = skills[skill]
    selector = coordinator.branch_selectors[skill]
    pairs = list(start_states.get(skill, ()))
    if not spec.objects or not pairs or getattr(selector, "needs_state", False):
        fig, ax = plt.subplots(figsize=(4, 2))
        ax.text(0.5, 0.5, f"no feature-space slice for {skill!r}", ha="center", va="center")
        ax.axis("off")
        return fig
    obj = spec.objects[0]
    xy = np.array([s.object_pose(obj)[:2].numpy() for s, _ in pairs])
    lo, hi = xy.min(0) - margin, xy.max(0) + margin
    base = pairs[0][0]

    def features_at(x: float, y: float) -> torch.Tensor:
        pose = base.object_pose(obj).clone()
        pose[0], pose[1] = x, y
        moved = dataclasses.replace(base, objects={**base.objects, obj: pose})
        return coordinator.branch_feature(moved, spec)

    def predict(feats: torch.Tensor) -> torch.Tensor:
        return torch.stack([selector.predict_proba(f) for f in feats])

    samples = [(float(s.object_pose(obj)[0]), float(s.object_pose(obj)[1]), b) for s, b in pairs]
    return plot_decision_regions(
        predict,
        features_at,
        (float(lo[0]), float(hi[0])),
        (float(lo[1]), float(hi[1])),
        list(selector.classes),
        samples=samples,
        resolution=40,
        axis_labels=(f"{obj} x [m]", f"{obj} y [m]"),
        title=f"branch selector of {skill!r} ({selector.n_samples} samples)",
    )
