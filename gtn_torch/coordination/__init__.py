"""Coordination: the geometric task network, the coordinator of Alg. 1, operators, journal."""

from gtn_torch.coordination.coordinator import (
    Coordinator,
    CoordinatorConfig,
    EpisodeResult,
    StepRecord,
    build_branch_selectors,
)
from gtn_torch.coordination.gtn import START, STOP, GeometricTaskNetwork, default_gtn
from gtn_torch.coordination.journal import Journal, ResumeState, read_journal, resume
from gtn_torch.coordination.operators import (
    CorrectiveOperator,
    NoisyOperator,
    Operator,
    OperatorAborted,
    ReplayOperator,
    SimulatedOperator,
    TerminalOperator,
)

__all__ = [
    "START",
    "STOP",
    "Coordinator",
    "CoordinatorConfig",
    "CorrectiveOperator",
    "EpisodeResult",
    "GeometricTaskNetwork",
    "Journal",
    "NoisyOperator",
    "Operator",
    "OperatorAborted",
    "ReplayOperator",
    "ResumeState",
    "SimulatedOperator",
    "StepRecord",
    "TerminalOperator",
    "build_branch_selectors",
    "default_gtn",
    "read_journal",
    "resume",
]
