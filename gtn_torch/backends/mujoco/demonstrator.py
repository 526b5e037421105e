"""The scripted demonstrator: runs the expert (rules + scripted skills) on sampled instances and records
timed states of every skill execution.

A recorded execution is tracked in short chunks (``1 / rate_hz`` seconds of the reference each) with the
backend's settling switched off, and the state is observed after every chunk; so the recording holds
the end-effector pose, gripper, object poses and facts at ``rate_hz``. Everything is reproducible from
``seed``: instance ``i`` uses seed ``seed * 100_000 + i`` and the variation of its ``n``-th skill
execution ``np.random.default_rng([seed, i, n])``.

A human demonstrating kinesthetically starts every demonstration wherever the hand happens to be; a
scripted expert run on sampled instances starts most executions of a skill from nearly the same pose
(the home pose, or where the previous skill always ends). Two such demos make the start-pose frame of
a TP-HSMM as confident as the object frames in every phase, and at a new start pose the frames then
disagree. So before each *recorded* execution the hand is first moved (unrecorded) to a randomly
displaced start pose (:class:`StartVariation`, drawn from ``np.random.default_rng([seed, i, n, 1])``),
and the expert's reference is planned from there.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable

import numpy as np
import torch

from gtn_torch.backends.application import Application, TaskFailedError
from gtn_torch.backends.base import Backend, ExecutionOutcome, ReferenceTrajectory
from gtn_torch.data.demonstrations import Demonstration
from gtn_torch.errors import GtnInputError
from gtn_torch.state import State

#: Bumped whenever the scripted demonstrations change (cached demo files carry it in their name).
DEMONSTRATOR_VERSION = 6

#: A further demo of a (skill, branch) is recorded only where each of the skill's goal frames (the task's
#: goal poses of its ``goal_objects``) differs by at least this much (m) along each horizontal axis from
#: that frame in every demo so far.
GOAL_FRAME_MIN_SPREAD_M = 0.03

#: ... and only where the skill's object's horizontal offset to each of its other objects (fixtures, e.g.
#: box vs source_bin) differs by at least this much (m, Euclidean) from that offset in every demo so far
#: (:func:`_new_start_situation`) ...
START_OFFSET_MIN_SPREAD_M = 0.03
#: ... unless that many occasions of the pair were turned down by it since its last demo (a corner
#: leaves the box little room to vary: the pair must not starve).
START_OFFSET_MAX_REJECTS = 8

#: ... and only from perceived facts (the inspection verdict, the barcode's face) that none of the pair's
#: demos so far started from, unless that many instances were sampled since its last demo (a pair met
#: under one set of facts only must not starve: :class:`_FactSituations`).
FACTS_WAIT_INSTANCES = 20


def _generic(backend: Backend):
    """The MujocoBackend inside a CellBackend (or the backend itself)."""
    return getattr(backend, "inner", backend)


def record_execution(
    backend: Backend, reference: ReferenceTrajectory, rate_hz: float = 25.0
) -> tuple[np.ndarray, list[State], ExecutionOutcome]:
    """Execute ``reference`` observing the state every ``1 / rate_hz`` seconds.

    Returns:
        times (T,), the T observed states (the first is the state before the execution) and the outcome
        of the final settling hold (its ``final_state`` is the last recorded state).
    """
    if rate_hz <= 0:
        raise GtnInputError(f"record_execution: rate_hz must be > 0, got {rate_hz}")
    inner = _generic(backend)
    period = 1.0 / rate_hz
    # resample the reference on a uniform grid of period / 2 (linear positions, slerp orientations:
    # what the controller's own densification does between knots), so every chunk ends on the grid
    times_ref, poses_ref, grip_ref = _resample(reference, period / 2)
    states = [backend.observe()]
    times = [0.0]
    settle = inner.settle_s
    inner.settle_s = 0.0
    rmse_sq, n_chunks, aborted, info = 0.0, 0, False, {}
    try:
        k0 = 0
        while k0 < len(times_ref) - 1 and not aborted:
            k1 = min(k0 + 2, len(times_ref) - 1)
            chunk = ReferenceTrajectory(
                times=torch.from_numpy(times_ref[k0 : k1 + 1] - times_ref[k0]),
                poses=torch.from_numpy(poses_ref[k0 : k1 + 1]),
                gripper=torch.from_numpy(grip_ref[k0 : k1 + 1]),
            )
            out = backend.execute(chunk)
            rmse_sq += out.tracking_rmse_m**2
            n_chunks += 1
            aborted = out.aborted
            info = out.info
            times.append(float(times_ref[k1]))
            states.append(out.final_state)
            k0 = k1
    finally:
        inner.settle_s = settle
    if not aborted and settle > 0:
        inner.hold(settle)
        times.append(times[-1] + settle)
        states.append(backend.observe())
    outcome = ExecutionOutcome(
        final_state=states[-1],
        tracking_rmse_m=float(np.sqrt(rmse_sq / max(n_chunks, 1))),
        duration_s=times[-1],
        aborted=aborted,
        info=info,
    )
    return np.asarray(times), states, outcome


def _resample(reference: ReferenceTrajectory, step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N,), (N, 7), (N,) samples of ``reference`` at ``k * step`` (and at its last time)."""
    from scipy.spatial.transform import Rotation, Slerp

    t = reference.times.numpy().astype(np.float64)
    P = reference.poses.numpy().astype(np.float64)
    g = reference.gripper.numpy().astype(np.float64)
    grid = np.arange(0.0, t[-1] - 1e-9, step)
    grid = np.append(grid, t[-1]) if grid.size else np.array([t[0], t[-1]])
    grid = np.clip(grid, t[0], t[-1])
    pos = np.stack([np.interp(grid, t, P[:, i]) for i in range(3)], axis=1)
    q = Slerp(t, Rotation.from_quat(P[:, 3:], scalar_first=True))(grid).as_quat(scalar_first=True)
    # the gripper command is a step signal: hold the value of the knot at or before each sample
    idx = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, len(t) - 1)
    return grid, np.concatenate([pos, q], axis=1), g[idx]


@dataclasses.dataclass(frozen=True)
class StartVariation:
    """Random displacement of the hand before a recorded demonstration (see the module docstring).

    The hand first rises by ``U(*rise_m)`` (clear of bins and fixtures), then moves sideways by
    ``U(-xy_m, xy_m)`` per axis and turns about the world vertical by ``U(-yaw_rad, yaw_rad)``; with
    the gripper closed (an object held) the ranges are scaled by ``held_scale``. Heights are capped
    at ``z_max_m``.

    Attributes:
        rise_m: (low, high) upward displacement in metres.
        xy_m: half-range of the horizontal displacement in metres.
        yaw_rad: half-range of the turn about the vertical in radians.
        held_scale: factor on all ranges while the gripper is closed.
        z_max_m: highest start height in metres.
        duration_s: seconds for each of the two moves (min-jerk).
    """

    rise_m: tuple[float, float] = (0.0, 0.14)
    xy_m: float = 0.07
    yaw_rad: float = 0.35
    held_scale: float = 0.5
    z_max_m: float = 0.56
    duration_s: float = 1.0

    def reference(self, state: State, rng: np.random.Generator) -> ReferenceTrajectory:
        """The (unrecorded) move from ``state``'s hand pose to a displaced start pose."""
        from scipy.spatial.transform import Rotation

        from gtn_torch.backends.mujoco.apps.scripting import Waypoint, waypoints_to_reference

        ee = state.ee_pose.numpy().astype(np.float64)
        g = float(state.gripper)
        k = self.held_scale if g > 0.5 else 1.0
        rise = k * float(rng.uniform(*self.rise_m))
        dxy = k * rng.uniform(-self.xy_m, self.xy_m, 2)
        yaw = k * float(rng.uniform(-self.yaw_rad, self.yaw_rad))
        z = min(ee[2] + rise, max(self.z_max_m, ee[2]))
        up = np.concatenate([[ee[0], ee[1], z], ee[3:]])
        r = Rotation.from_euler("z", yaw) * Rotation.from_quat(ee[3:], scalar_first=True)
        side = np.concatenate([[ee[0] + dxy[0], ee[1] + dxy[1], z], r.as_quat(scalar_first=True)])
        wps = [Waypoint(up, self.duration_s, g), Waypoint(side, self.duration_s, g, dwell=0.2)]
        return waypoints_to_reference(ee, g, wps)


@dataclasses.dataclass
class DemoRunStats:
    """What a demonstration run did: instances used, executions, skill-effect outcomes."""

    instances: int = 0
    executions: int = 0
    effect_ok: dict[str, int] = dataclasses.field(default_factory=dict)
    effect_total: dict[str, int] = dataclasses.field(default_factory=dict)
    tasks_solved: int = 0
    wall_s: float = 0.0


def generate_demonstrations(
    app: Application,
    seed: int = 0,
    demos_per_branch: int = 2,
    rate_hz: float = 25.0,
    max_instances: int = 200,
    max_steps: int = 10,
    backend: Backend | None = None,
    only: Iterable[tuple[str, str]] | None = None,
    stats: DemoRunStats | None = None,
    start_variation: StartVariation | None = StartVariation(),
    progress: bool = True,
) -> list[Demonstration]:
    """Record ``demos_per_branch`` successful demonstrations of every (skill, branch) of ``app``.

    Instances are sampled in order; the expert's plan is followed on each and an execution is recorded
    whenever its (skill, branch) still lacks demonstrations (others are executed without recording).
    Stops when every pair is covered or after ``max_instances``.

    Args:
        only: restrict to these (skill, branch) pairs.
        stats: filled with counts if given.
        start_variation: how the hand is displaced before each recorded execution (None: not at all,
            every demo starts where the previous skill ended).
        progress: show a progress bar (recorded demos of the total, elapsed and remaining time): the
            recording is a one-off of minutes before the first run of a cell, then it is cached.

    Returns:
        the demonstrations, grouped by skill and branch in ``app.skill_branches()`` order.
    """
    import time

    t0 = time.perf_counter()
    wanted = list(only) if only is not None else app.skill_branches()
    for s, b in wanted:
        app.check_skill(s, b)
    goal_frames: dict[tuple[str, str], list[np.ndarray]] = {pair: [] for pair in wanted}
    starts = _StartSituations()
    fact_sets = _FactSituations()
    need = {pair: demos_per_branch for pair in wanted}
    got: dict[tuple[str, str], list[Demonstration]] = {pair: [] for pair in wanted}
    be = backend if backend is not None else app.make_backend()
    stats = stats if stats is not None else DemoRunStats()
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    bar = Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
        TextColumn("left"), TimeRemainingColumn(), disable=not progress, transient=False,
    )
    task = bar.add_task(f"recording {app.name} demos", total=sum(need.values()))
    with bar:
        _record(app, seed, rate_hz, max_instances, max_steps, be, stats, start_variation, need, got, goal_frames,
                lambda: bar.advance(task), starts, fact_sets)
    stats.wall_s = time.perf_counter() - t0
    return [d for pair in wanted for d in got[pair]]


def _record(app, seed, rate_hz, max_instances, max_steps, be, stats, start_variation, need, got, goal_frames,
            on_demo, starts: _StartSituations | None = None, fact_sets: _FactSituations | None = None) -> None:
    """The recording loop of :func:`generate_demonstrations`; ``on_demo()`` after each kept demo."""
    starts = starts if starts is not None else _StartSituations()
    fact_sets = fact_sets if fact_sets is not None else _FactSituations()
    for i in range(max_instances):
        if all(v <= 0 for v in need.values()):
            break
        inst = app.sample_instance(seed * 100_000 + i)
        state = be.reset(inst)
        stats.instances += 1
        for n in range(max_steps):
            try:
                decision = app.expert_decision(state, inst.goal)
            except TaskFailedError:
                break
            if decision is None:
                stats.tasks_solved += 1
                break
            record = (need.get(decision, 0) > 0 and _new_goal_situation(app, decision, inst.goal, goal_frames)
                      and starts.new(app, decision, state) and fact_sets.new(decision, state, i))
            if record and start_variation is not None:
                moved = be.execute(start_variation.reference(state, np.random.default_rng([seed, i, n, 1])))
                if moved.aborted:
                    break
                state = moved.final_state
                try:
                    again = app.expert_decision(state, inst.goal)
                except TaskFailedError:
                    break
                if again != decision:  # the move disturbed the scene: no recording from here
                    break
            rng = np.random.default_rng([seed, i, n])
            ref = app.expert_reference(*decision, state, inst.goal, rng)
            if record:
                times, states, outcome = record_execution(be, ref, rate_hz)
            else:
                outcome = be.execute(ref)
                states = None
            after = outcome.final_state
            ok = (not outcome.aborted) and app.skill_effect_reached(*decision, state, after, inst.goal)
            key = f"{decision[0]}/{decision[1]}"
            stats.executions += 1
            stats.effect_total[key] = stats.effect_total.get(key, 0) + 1
            stats.effect_ok[key] = stats.effect_ok.get(key, 0) + int(ok)
            if states is not None and ok:
                got[decision].append(
                    Demonstration.from_states(
                        decision[0],
                        decision[1],
                        times,
                        states,
                        seed=int(inst.seed),
                        success=True,
                        goal=inst.goal,
                    )
                )
                need[decision] -= 1
                goal_frames[decision].append(_goal_positions(app, decision[0], inst.goal))
                starts.add(app, decision, state)
                fact_sets.add(decision, state, i)
                on_demo()
            state = after


def _goal_positions(app: Application, skill: str, goal: State) -> np.ndarray:
    """(G, 3) positions of the goal frames of ``skill`` (its ``goal_objects`` in ``goal``)."""
    objs = app.skills[skill].goal_objects
    return np.array([goal.object_pose(o).numpy()[:3] for o in objs], dtype=np.float64).reshape(len(objs), 3)


def _new_goal_situation(
    app: Application, pair: tuple[str, str], goal: State, seen: dict[tuple[str, str], list[np.ndarray]]
) -> bool:
    """Whether a demo of ``pair`` towards ``goal`` shows a new situation for its goal frames.

    Two demos with the same goal pose (e.g. both sorts into one row slot) give a TP-HSMM no way to
    tell the goal frame from the fixed table frame: both are equally confident, and at a new slot the
    reproduction lands between them. So, like a teacher showing a skill in different situations, a
    further demo is recorded only where every goal frame differs from all earlier demos' along both
    horizontal axes (by at least GOAL_FRAME_MIN_SPREAD_M each: a frame is told apart only along the axes
    the demos vary it in); skills without goal frames are unaffected.
    """
    if not seen.get(pair):
        return True
    g = _goal_positions(app, pair[0], goal)
    if g.shape[0] == 0:
        return True
    return all(np.abs(g - prev)[:, :2].min() >= GOAL_FRAME_MIN_SPREAD_M for prev in seen[pair])


def _start_offsets(app: Application, skill: str, state: State) -> np.ndarray:
    """(K, 2) horizontal offsets of the skill's other objects from its object (its first one) in ``state``,
    e.g. source_bin - box for pick_bin; (0, 2) for a skill of one object."""
    objs = app.skills[skill].objects
    xy = np.array([state.object_pose(o).numpy()[:2] for o in objs], dtype=np.float64).reshape(len(objs), 2)
    return xy[1:] - xy[:1]


class _StartSituations:
    """The start rule of :func:`generate_demonstrations`, the start-state twin of :func:`_new_goal_situation`.

    Two demos with the object at nearly the same place on its fixture (e.g. both boxes 6 mm apart in the
    bin) give a TP-HSMM no way to tell the object's frame from the fixture's: both are equally confident,
    and for an object elsewhere on the fixture the reproduction lands between them (a 4.4 cm miss of the
    grasp). So a further demo of a pair is recorded only where the skill's object's horizontal offset to
    each of its other objects (:func:`_start_offsets`) differs by at least START_OFFSET_MIN_SPREAD_M
    (Euclidean) from that offset in every earlier demo of the pair; after START_OFFSET_MAX_REJECTS
    occasions turned down since the pair's last demo the next one is taken anyway (a branch never
    starves). Skills of one object are unaffected.
    """

    def __init__(self) -> None:
        self.seen: dict[tuple[str, str], list[np.ndarray]] = {}
        self.rejected: dict[tuple[str, str], int] = {}

    def new(self, app: Application, pair: tuple[str, str], state: State) -> bool:
        """Whether a demo of ``pair`` from ``state`` is a new start situation (counts a turned-down one)."""
        seen = self.seen.get(pair)
        if not seen or self.rejected.get(pair, 0) >= START_OFFSET_MAX_REJECTS:
            return True
        d = _start_offsets(app, pair[0], state)
        if d.shape[0] == 0 or all(np.linalg.norm(d - prev, axis=-1).min() >= START_OFFSET_MIN_SPREAD_M
                                  for prev in seen):
            return True
        self.rejected[pair] = self.rejected.get(pair, 0) + 1
        return False

    def add(self, app: Application, pair: tuple[str, str], state: State) -> None:
        """A demo of ``pair`` from ``state`` was recorded."""
        self.seen.setdefault(pair, []).append(_start_offsets(app, pair[0], state))
        self.rejected[pair] = 0


class _FactSituations:
    """The fact rule of :func:`generate_demonstrations`: a teacher shows a branch under each set of facts
    it is met under, not only under the commonest.

    Three demos of ``pick/standing`` that all happen to be bound for the peg (most of its occasions are
    lying caps turned upright for the peg), beside ``pick/boundary`` demos that are all bound for the
    pallet (it is only taken for the pallet), let the verdict alone explain the branch: a sparse branch
    selector then keeps the verdict, drops the cap's position and is sure of ``boundary`` for every
    standing cap bound for the pallet. So a further demo of a pair is recorded only from facts
    (``State.facts``) that none of its demos so far started from, unless FACTS_WAIT_INSTANCES instances
    were sampled since the pair's last demo: a pair met under one set of facts only (``pick/boundary``)
    takes its next occasion after that wait, which a rare pair's occasions are apart anyway.
    """

    def __init__(self) -> None:
        self.seen: dict[tuple[str, str], set[tuple]] = {}
        self.last_demo: dict[tuple[str, str], int] = {}

    @staticmethod
    def _key(state: State) -> tuple:
        return tuple(sorted((k, repr(v)) for k, v in state.facts.items()))

    def new(self, pair: tuple[str, str], state: State, instance: int) -> bool:
        """Whether a demo of ``pair`` from ``state`` in the ``instance``-th sampled instance is to be recorded."""
        if self._key(state) not in self.seen.get(pair, set()):
            return True
        return instance - self.last_demo[pair] >= FACTS_WAIT_INSTANCES

    def add(self, pair: tuple[str, str], state: State, instance: int) -> None:
        """A demo of ``pair`` from ``state`` was recorded in the ``instance``-th sampled instance."""
        self.seen.setdefault(pair, set()).add(self._key(state))
        self.last_demo[pair] = instance


def states_tensor(states: list[State]) -> torch.Tensor:
    """(T, 8) robot vectors of ``states``."""
    return torch.stack([s.robot_vector() for s in states])
