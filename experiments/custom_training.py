"""Use gtn_torch's modules in your own script, without Hydra or Lightning.

    python experiments/custom_training.py --task bin_sorting --episodes 5

Records (or loads) demonstrations, learns the skills, teaches a geometric task network with the
simulated operator for a few executions and prints what happened at each one.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from gtn_torch.backends.mujoco.apps import make_application
from gtn_torch.coordination import CoordinatorConfig, SimulatedOperator
from gtn_torch.features.factories import edge_feature, relative_frame_chain
from gtn_torch.pipeline import SkillExecutor, build_coordinator, logistic_selector_factory, prepare_demonstrations
from gtn_torch.skills.library import SkillLibrary


def main(argv: list[str] | None = None) -> list:
    parser = argparse.ArgumentParser(description="gtn_torch without Hydra")
    parser.add_argument("--task", default="bin_sorting", choices=["assembly", "bin_sorting"])
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--demos-per-branch", type=int, default=2)
    parser.add_argument("--cache", type=Path, default=Path("data_cache"))
    parser.add_argument("--executor", default="learned", choices=["learned", "expert"])
    args = parser.parse_args(argv)
    torch.set_num_threads(1)

    app = make_application(args.task)
    demos, _ = prepare_demonstrations(app, args.cache, args.demos_per_branch)
    library = SkillLibrary.fit(app.skills, demos)
    backend = app.make_backend()
    coordinator = build_coordinator(
        app,
        demos,
        SkillExecutor(backend, app, library, args.executor),
        SimulatedOperator(app),
        relative_frame_chain(app.skills, app.fact_schema),
        edge_feature(app.skills, app.fact_schema),
        logistic_selector_factory(l2=0.3),
        edge_selector_params={"l2": 0.3},
        config=CoordinatorConfig(novelty_threshold=3.0),
    )
    results = []
    for episode in range(args.episodes):
        instance = app.sample_instance(seed=episode)
        result = coordinator.run_episode(backend.reset(instance), instance.goal, episode)
        results.append(result)
        plan = " -> ".join(f"{s}({b})" if b and b != "default" else s for s, b in result.plan)
        print(
            f"execution {episode + 1}: {'solved' if result.success else result.reason:8s} "
            f"asked {result.network_queries} skill + {result.branch_queries} branch questions: {plan}"
        )
    print(coordinator.gtn.to_dot())
    return results


if __name__ == "__main__":
    main()
