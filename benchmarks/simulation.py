"""Simulation benchmarks: torch-vs-MuJoCo FK agreement, controller tracking, simulation speed.

    OMP_NUM_THREADS=1 python benchmarks/simulation.py [--out results.json] [--only fk,tracking,speed]

Each benchmark is a function ``() -> dict`` in ``BENCHMARKS``; application benchmarks can be added to
that dict. Numbers are printed as JSON (and written to ``--out``).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

import mujoco
import numpy as np
import torch

from gtn_torch.backends.base import ReferenceTrajectory
from gtn_torch.backends.mujoco import scene as S
from gtn_torch.backends.mujoco.backend import MujocoBackend
from gtn_torch.backends.mujoco.controller import quat_mul_np
from gtn_torch.backends.mujoco.kinematics import PandaKinematics


def min_jerk_reference(p0, p1, q0, T, axis=None, angle=0.0, n=101) -> ReferenceTrajectory:
    ts = np.linspace(0.0, T, n)
    s = ts / T
    mj = 10 * s**3 - 15 * s**4 + 6 * s**5
    pos = p0 + mj[:, None] * (p1 - p0)
    quats = np.repeat(q0[None], n, 0)
    if axis is not None:
        ang = angle * mj
        dq = np.concatenate([np.cos(ang / 2)[:, None], np.sin(ang / 2)[:, None] * axis], 1)
        quats = quat_mul_np(dq, quats)
    poses = torch.tensor(np.concatenate([pos, quats], 1))
    return ReferenceTrajectory(torch.tensor(ts), poses, torch.zeros(n, dtype=torch.float64))


def bench_fk(n: int = 1000) -> dict:
    """Max |torch FK - MuJoCo site pose| over n random configurations, and FK/Jacobian timings."""
    out = {}
    for tool in S.TOOLS:
        kin = PandaKinematics(tool)
        model = S.build_model(S.SceneSpec(tool=tool))
        data = mujoco.MjData(model)
        rng = np.random.default_rng(0)
        Q = rng.uniform(model.jnt_range[:7, 0], model.jnt_range[:7, 1], size=(n, 7))
        t0 = time.perf_counter()
        poses = kin.forward(torch.tensor(Q)).numpy()
        t_fk = time.perf_counter() - t0
        t0 = time.perf_counter()
        kin.jacobian(torch.tensor(Q))
        t_jac = time.perf_counter() - t0
        sid = model.site(S.EE_SITE).id
        err_p, err_q = 0.0, 0.0
        quat = np.zeros(4)
        for i in range(n):
            data.qpos[:7] = Q[i]
            mujoco.mj_kinematics(model, data)
            mujoco.mju_mat2Quat(quat, data.site_xmat[sid])
            quat *= 1.0 if quat[0] >= 0 else -1.0
            err_p = max(err_p, float(np.linalg.norm(poses[i, :3] - data.site_xpos[sid])))
            err_q = max(err_q, float(np.abs(poses[i, 3:] - quat).max()))
        out[tool] = {
            "n": n,
            "max_pos_error_m": err_p,
            "max_quat_error": err_q,
            f"fk_batch{n}_ms": 1e3 * t_fk,
            f"jacobian_batch{n}_ms": 1e3 * t_jac,
        }
    return out


def bench_tracking(n_refs: int = 10) -> dict:
    """Tracking of random min-jerk moves (10-30 cm, up to 0.6 rad, 1.5-3 s) from random reachable poses."""
    out = {}
    for tool in S.TOOLS:
        b = MujocoBackend(S.bare_scene(tool), settle_s=0.0)
        rng = np.random.default_rng(1)
        pos_rmse, rot_rmse, max_err = [], [], []
        for _ in range(n_refs):
            b.go_home()
            start = b.ee_pose()
            d = rng.normal(size=3)
            d *= rng.uniform(0.1, 0.3) / np.linalg.norm(d)
            d[2] = -abs(d[2]) * 0.5  # stay above the floor
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            ref = min_jerk_reference(
                start[:3], start[:3] + d, start[3:], rng.uniform(1.5, 3.0), axis, rng.uniform(0.0, 0.6)
            )
            o = b.execute(ref)
            pos_rmse.append(o.tracking_rmse_m)
            rot_rmse.append(np.degrees(o.info["rot_rmse_rad"]))
            max_err.append(o.info["max_error_m"])
        out[tool] = {
            "n_refs": n_refs,
            "pos_rmse_mm_mean": 1e3 * float(np.mean(pos_rmse)),
            "pos_rmse_mm_max": 1e3 * float(np.max(pos_rmse)),
            "rot_rmse_deg_mean": float(np.mean(rot_rmse)),
            "rot_rmse_deg_max": float(np.max(rot_rmse)),
            "max_pos_error_mm": 1e3 * float(np.max(max_err)),
        }
    return out


def bench_speed(sim_seconds: float = 4.0) -> dict:
    """mj_step/s with the controller in the loop (execute), and plain mj_step/s, bare scenes."""
    out = {}
    for tool in S.TOOLS:
        b = MujocoBackend(S.bare_scene(tool), settle_s=0.0)
        start = b.ee_pose()
        ref = min_jerk_reference(start[:3], start[:3] + np.array([0.0, 0.2, -0.2]), start[3:], sim_seconds)
        t0 = time.perf_counter()
        o = b.execute(ref)
        wall = time.perf_counter() - t0
        steps = o.info["steps"]
        b.go_home()
        t0 = time.perf_counter()
        for _ in range(steps):
            mujoco.mj_step(b.model, b.data)
        plain = time.perf_counter() - t0
        out[tool] = {
            "timestep_s": b.timestep,
            "steps": steps,
            "steps_per_s_with_controller": steps / wall,
            "wall_s_per_sim_s": wall / (steps * b.timestep),
            "steps_per_s_plain_mj_step": steps / plain,
        }
    return out


def _fixtures_move(app, seeds=range(10000, 10005)) -> bool:
    """Whether the problems of ``seeds`` put some fixture at different poses (the default distribution)."""
    names = list(app.fixtures())
    poses = [np.concatenate([app.sample_instance(s).initial.objects[n].numpy() for n in names]) for s in seeds]
    return bool(max(np.abs(p - poses[0]).max() for p in poses) > 1e-6)


def bench_applications(n_tasks: int = 100, demos: bool = True, ood_tasks: int = 50) -> dict:
    """Per application: the expert (rules + scripted skills) on ``n_tasks`` problems of the report seeds
    (and ``ood_tasks`` of the out-of-distribution split) — task success, problems per wall second, wall
    seconds per skill execution — whether the fixtures move, and the time to record all demonstrations."""
    from gtn_torch.backends.mujoco.apps import make_application
    from gtn_torch.backends.mujoco.demonstrator import generate_demonstrations

    out = {}
    for name in ("assembly", "bin_sorting"):
        entry = {"fixture_variation": _fixtures_move(make_application(name))}
        for split, n in (("", n_tasks), ("ood_", ood_tasks)):
            app = make_application(name)
            if split:
                app = make_application(name, {**app.params, **app.ood_params()})
            entry |= {split + k: v for k, v in _expert_runs(app, n).items()}
        if demos:
            t0 = time.perf_counter()
            recorded = generate_demonstrations(make_application(name), seed=0, demos_per_branch=2)
            entry |= {"demo_gen_s": time.perf_counter() - t0, "demos": len(recorded)}
        out[name] = entry
    return out


def _expert_runs(app, n_tasks: int) -> dict:
    """The expert on ``n_tasks`` problems from seed 10000 on (the report range)."""
    from rich.progress import track

    from gtn_torch.backends.application import expert_rollout

    backend = app.make_backend()
    exec_s, solved, failures = [], 0, []
    t_all = time.perf_counter()
    if n_tasks:
        for seed in track(range(10000, 10000 + n_tasks), description=f"expert, {app.name}"):
            inst = app.sample_instance(seed)
            run = expert_rollout(app, backend, inst)
            exec_s += [step.seconds for step in run.steps]
            solved += run.solved
            if not run.solved:
                failures.append({"seed": seed, "case": inst.info.get("case")})
    wall = time.perf_counter() - t_all
    return {
        "expert_task_success": solved / n_tasks if n_tasks else float("nan"),
        "expert_problems": n_tasks,
        "expert_failures": failures,
        "test_problems_per_s": n_tasks / wall if n_tasks else float("nan"),
        "skill_exec_s_median": float(np.median(exec_s)) if exec_s else float("nan"),
        "skill_executions": len(exec_s),
    }


BENCHMARKS: dict[str, Callable[[], dict]] = {
    "fk": bench_fk,
    "tracking": bench_tracking,
    "speed": bench_speed,
    "applications": bench_applications,
}


def headline(results: dict) -> dict:
    """The figures the issue asks for, flat (last line of the output)."""
    out = {}
    if "speed" in results:
        out["steps_per_s"] = min(v["steps_per_s_with_controller"] for v in results["speed"].values())
    if "tracking" in results:
        out["tracking_rmse_mm"] = max(v.get("pos_rmse_mm_mean", float("nan")) for v in results["tracking"].values())
    if "applications" in results:
        apps = results["applications"]
        out["skill_exec_s"] = float(np.median([a["skill_exec_s_median"] for a in apps.values()]))
        out["demo_gen_s"] = {k: a.get("demo_gen_s") for k, a in apps.items()}
        out["expert_task_success"] = {k: a["expert_task_success"] for k, a in apps.items()}
        out["expert_problems"] = {k: a["expert_problems"] for k, a in apps.items()}
        out["ood_expert_task_success"] = {k: a["ood_expert_task_success"] for k, a in apps.items()}
        out["fixture_variation"] = all(a["fixture_variation"] for a in apps.values())
        out["test_problems_per_s"] = {k: a["test_problems_per_s"] for k, a in apps.items()}
    results_dir = Path(__file__).resolve().parents[1] / "docs" / "results"
    # the figures of the longer benchmarks, from their committed result files (re-run them to refresh)
    for key, file, field in (
        ("tmp_solve_s_by_plan_length", "tmp_scaling.json", None),
        ("learned_skill_success", "learned_skills.json", "learned_skill_success"),
    ):
        path = results_dir / file
        if path.exists():
            data = json.loads(path.read_text())
            if field is None:
                data = {c: {k: v["tmp_search_s_median"] for k, v in d.items()} for c, d in data["cells"].items()}
            else:
                data = data[field]
            out[key] = data
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=None)
    parser.add_argument("--only", default=None, help="comma-separated subset of " + ",".join(BENCHMARKS))
    args = parser.parse_args()
    names = args.only.split(",") if args.only else list(BENCHMARKS)
    results = {name: BENCHMARKS[name]() for name in names}
    text = json.dumps(results, indent=2)
    print(text)
    print(json.dumps(headline(results)))
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
