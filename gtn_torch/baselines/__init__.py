"""Non-learning baselines of the paper's Table I, reporting ``EpisodeResult`` like the coordinator.

* :class:`TmpPlanner` (TMP): per-task breadth-first search over (skill, branch) sequences with
  simulated rollouts from saved simulator states; the plan found is then executed for real.
* :class:`ManualPolicy` (MAN): hand-written YAML rules (position thresholds, Euler-angle bounds,
  facts); first match wins. Rule files: ``gtn_torch/baselines/rules/<application>.yaml`` (shipped with the package).

Also here, beyond the paper: :func:`bootstrap_from_planner` teaches the coordinator TMP's solutions of
simulated problems before the operator answers anything (``bootstrap.problems`` of the main job).

Both baselines report ``network_queries = branch_queries = 0`` (they never ask), the plan, one ``StepRecord``
per execution with its decision time, and method-specific numbers in ``EpisodeResult.info``.
"""

from gtn_torch.baselines.bootstrap import BootstrapProblem, bootstrap_from_planner, problems_done
from gtn_torch.baselines.manual import ManualPolicy, RuleSet, agreement
from gtn_torch.baselines.tmp import SearchResult, TmpPlanner, state_changed, state_key

__all__ = [
    "BootstrapProblem",
    "ManualPolicy",
    "RuleSet",
    "SearchResult",
    "TmpPlanner",
    "agreement",
    "bootstrap_from_planner",
    "problems_done",
    "state_changed",
    "state_key",
]
