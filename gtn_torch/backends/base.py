"""The backend interface: what a robot (simulated or real) must offer the coordination layer.

Nothing here imports MuJoCo. A real-robot backend implements the same five methods: ``observe`` reads
the state estimate (robot pose from the arm's controller, object poses and facts from perception),
``execute`` streams a Cartesian reference to the arm's impedance controller and reports what happened,
``reset`` asks an operator (or a fixture) to lay out a problem instance, and ``save_state`` /
``restore_state`` may raise ``NotImplementedError`` on hardware (search baselines then cannot run).
"""

from __future__ import annotations

import abc
import dataclasses
from typing import Any

from gtn_torch.state import State
from gtn_torch.trajectory import ReferenceTrajectory  # re-exported: backends' own imports keep working


@dataclasses.dataclass
class TaskInstance:
    """A problem ``(s_0, s_G)`` of a task family, reproducible from ``seed``."""

    initial: State
    goal: State
    seed: int
    info: dict[str, Any] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class ExecutionOutcome:
    """What the backend observed while executing one reference.

    Attributes:
        final_state: the state observed after the execution settled.
        tracking_rmse_m: RMS position error between reference and achieved end-effector path.
        duration_s: simulated (or real) seconds the execution took.
        aborted: True when the backend stopped early (collision limit, joint limit, timeout).
        info: backend-specific diagnostics.
    """

    final_state: State
    tracking_rmse_m: float
    duration_s: float
    aborted: bool = False
    info: dict[str, Any] = dataclasses.field(default_factory=dict)


class Backend(abc.ABC):
    """A robot cell the coordinator can act on."""

    @abc.abstractmethod
    def observe(self) -> State:
        """The current state estimate."""

    @abc.abstractmethod
    def execute(self, reference: ReferenceTrajectory) -> ExecutionOutcome:
        """Track ``reference`` with the low-level controller and report the outcome."""

    @abc.abstractmethod
    def reset(self, instance: TaskInstance) -> State:
        """Lay out ``instance.initial`` and return the observed state."""

    def save_state(self) -> Any:
        """An opaque snapshot that ``restore_state`` accepts (simulators only)."""
        raise NotImplementedError(f"{type(self).__name__} cannot save its state (a real robot cannot)")

    def restore_state(self, snapshot: Any) -> None:
        raise NotImplementedError(f"{type(self).__name__} cannot restore a state (a real robot cannot)")
