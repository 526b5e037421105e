"""Check that the two application cells behave exactly as at another revision (a refactor's guard).

For each cell it records a fingerprint: the cell's declarations (params, skills, facts, tolerances,
fixtures, help texts, the scene's MJCF), for seeds 0-29 the sampled instance, and along the expert's
plan in MuJoCo every decision, success / failure test, console description, scripted reference,
execution outcome and skill-effect verdict; and the demonstrations ``generate_demonstrations(app,
seed=3, demos_per_branch=1)`` records. Floats are compared for exact equality.

    PYTHONPATH=$PWD python benchmarks/app_equivalence.py --against 3e46bad   # record there, compare here
    PYTHONPATH=$PWD python benchmarks/app_equivalence.py --save ref.npz      # record only
    PYTHONPATH=$PWD python benchmarks/app_equivalence.py --compare ref.npz   # compare with a recording

``--against REV`` exports ``gtn_torch`` of ``REV`` with ``git archive`` into a temporary folder and
records there in a subprocess (this script itself uses only the public interface, which both sides
share). The last line printed is a JSON summary; the exit status is 1 when anything differs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

CELLS = ("assembly", "bin_sorting")
SEEDS = range(30)
DEMO_SEED = 3
MAX_STEPS = 10


class Recorder:
    """Named float arrays (compared exactly) and JSON-able values (compared as JSON text)."""

    def __init__(self) -> None:
        self.arrays: dict[str, np.ndarray] = {}
        self.values: dict[str, object] = {}

    def array(self, key: str, value) -> None:
        self.arrays[key] = np.asarray(value, dtype=np.float64)

    def value(self, key: str, value) -> None:
        self.values[key] = json.loads(json.dumps(value, sort_keys=True, default=repr))

    def state(self, key: str, state) -> None:
        self.array(f"{key}/ee_pose", state.ee_pose.detach().cpu().numpy())
        self.array(f"{key}/gripper", [float(state.gripper)])
        for name, p in state.objects.items():
            self.array(f"{key}/objects/{name}", p.detach().cpu().numpy())
        self.value(f"{key}/object_names", list(state.objects))
        self.value(f"{key}/facts", state.facts)

    def reference(self, key: str, ref) -> None:
        self.array(f"{key}/times", ref.times.numpy())
        self.array(f"{key}/poses", ref.poses.numpy())
        self.array(f"{key}/gripper", ref.gripper.numpy())


def record_cell(rec: Recorder, name: str) -> None:
    import dataclasses

    from gtn_torch.backends.application import TaskFailedError
    from gtn_torch.backends.mujoco.apps import make_application
    from gtn_torch.backends.mujoco.demonstrator import generate_demonstrations
    from gtn_torch.backends.mujoco.scene import build_xml, get_scene
    from gtn_torch.errors import GtnInputError

    app = make_application(name)
    rec.value(f"{name}/params", app.params)
    rec.value(f"{name}/skills", {k: dataclasses.asdict(s) for k, s in app.skills.items()})
    rec.value(f"{name}/fact_schema", app.fact_schema)
    rec.value(f"{name}/tolerances", app.tolerances)
    rec.value(f"{name}/describe_skills", app.describe_skills())
    for f, p in app.fixtures().items():
        rec.array(f"{name}/fixtures/{f}", p)
    rec.value(f"{name}/scene_xml", build_xml(get_scene(name)))
    for bad in ({"p_nope": 0.1}, {next(k for k in app.params if k.startswith("p_")): 1.5}):
        try:
            make_application(name, bad)
            rec.value(f"{name}/bad_params/{sorted(bad)}", "accepted")
        except GtnInputError as e:
            rec.value(f"{name}/bad_params/{sorted(bad)}", str(e))

    be = app.make_backend()
    for seed in SEEDS:
        key = f"{name}/seed{seed}"
        inst = app.sample_instance(seed)
        rec.state(f"{key}/initial", inst.initial)
        rec.state(f"{key}/goal", inst.goal)
        rec.value(f"{key}/info", inst.info)
        s = be.reset(inst)
        rec.state(f"{key}/reset", s)
        rng = np.random.default_rng(seed)
        for step in range(MAX_STEPS):
            k = f"{key}/step{step}"
            rec.value(f"{k}/solved_failed", [app.is_solved(s, inst.goal), app.is_failed(s, inst.goal)])
            rec.value(f"{k}/describe", app.describe(s, inst.goal))
            try:
                dec = app.expert_decision(s, inst.goal)
            except TaskFailedError as e:
                rec.value(f"{k}/decision", f"TaskFailedError: {e}")
                break
            rec.value(f"{k}/decision", dec)
            if dec is None:
                break
            ref = app.expert_reference(*dec, s, inst.goal, rng)
            rec.reference(f"{k}/reference", ref)
            nominal = app.expert_reference(*dec, s, inst.goal, None)
            rec.reference(f"{k}/nominal", nominal)
            out = be.execute(ref)
            rec.value(f"{k}/aborted", bool(out.aborted))
            rec.array(f"{k}/tracking", [out.tracking_rmse_m, out.duration_s])
            rec.state(f"{k}/after", out.final_state)
            rec.value(f"{k}/effect", app.skill_effect_reached(*dec, s, out.final_state))
            s = out.final_state
        rec.state(f"{key}/final", s)

    demos = generate_demonstrations(app, seed=DEMO_SEED, demos_per_branch=1, progress=False)
    rec.value(f"{name}/demos/keys", [(d.skill, d.branch, d.seed, d.success) for d in demos])
    for i, d in enumerate(demos):
        k = f"{name}/demos/{i}"
        rec.array(f"{k}/times", d.times)
        rec.array(f"{k}/ee_pose", d.ee_pose)
        rec.array(f"{k}/gripper", d.gripper)
        for o, p in d.objects.items():
            rec.array(f"{k}/objects/{o}", p)
        rec.value(f"{k}/facts", d.facts)
        if d.goal is not None:
            rec.state(f"{k}/goal", d.goal)


def record() -> Recorder:
    import torch

    torch.set_num_threads(1)
    rec = Recorder()
    for name in CELLS:
        record_cell(rec, name)
    return rec


def save(rec: Recorder, path: Path) -> None:
    np.savez(path, **{f"a:{k}": v for k, v in rec.arrays.items()},
             **{"values_json": np.frombuffer(json.dumps(rec.values, sort_keys=True).encode(), dtype=np.uint8)})


def load(path: Path) -> Recorder:
    rec = Recorder()
    with np.load(path, allow_pickle=False) as z:
        for k in z.files:
            if k.startswith("a:"):
                rec.arrays[k[2:]] = z[k]
        rec.values = json.loads(z["values_json"].tobytes().decode())
    return rec


def compare(ref: Recorder, new: Recorder) -> list[str]:
    """Every difference, as a line (empty: identical)."""
    diffs = []
    for kind, a, b in (("array", ref.arrays, new.arrays), ("value", ref.values, new.values)):
        for k in sorted(set(a) ^ set(b)):
            diffs.append(f"{kind} {k}: only in {'reference' if k in a else 'new'}")
    for k in sorted(set(ref.arrays) & set(new.arrays)):
        x, y = ref.arrays[k], new.arrays[k]
        if x.shape != y.shape or not np.array_equal(x, y, equal_nan=True):
            d = float(np.max(np.abs(x - y))) if x.shape == y.shape else float("nan")
            diffs.append(f"array {k}: differs (shapes {x.shape} / {y.shape}, max |diff| {d:.3g})")
    for k in sorted(set(ref.values) & set(new.values)):
        if json.dumps(ref.values[k], sort_keys=True) != json.dumps(new.values[k], sort_keys=True):
            diffs.append(f"value {k}: {ref.values[k]!r} != {new.values[k]!r}"[:400])
    return diffs


def record_at(rev: str, out: Path) -> None:
    """Record with ``gtn_torch`` of git revision ``rev`` (exported to a temporary folder)."""
    root = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        tar_path = Path(tmp) / "src.tar"
        subprocess.run(["git", "-C", str(root), "archive", "-o", str(tar_path), rev, "gtn_torch"], check=True)
        with tarfile.open(tar_path) as t:
            t.extractall(tmp, filter="data")
        env = dict(os.environ, PYTHONPATH=tmp)
        subprocess.run([sys.executable, __file__, "--save", str(out)], check=True, env=env, cwd=tmp)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--against", metavar="REV", help="record at git revision REV, then compare with this tree")
    g.add_argument("--save", type=Path, metavar="NPZ", help="record with this tree into NPZ")
    g.add_argument("--compare", type=Path, metavar="NPZ", help="compare this tree with the recording NPZ")
    args = ap.parse_args()
    if args.save is not None:
        t0 = time.perf_counter()
        rec = record()
        save(rec, args.save)
        print(json.dumps({"saved": str(args.save), "arrays": len(rec.arrays), "values": len(rec.values),
                          "wall_s": round(time.perf_counter() - t0, 1)}))
        return 0
    t0 = time.perf_counter()
    if args.against is not None:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "ref.npz"
            record_at(args.against, path)
            ref = load(path)
    else:
        ref = load(args.compare)
    new = record()
    diffs = compare(ref, new)
    for line in diffs[:50]:
        print(line)
    n_demo = sum(1 for k in new.arrays if "/demos/" in k and k.endswith("/times"))
    print(json.dumps({
        "identical": not diffs, "differences": len(diffs), "arrays": len(new.arrays), "values": len(new.values),
        "float_values": int(sum(a.size for a in new.arrays.values())), "seeds_per_cell": len(SEEDS),
        "demonstrations": n_demo, "wall_s": round(time.perf_counter() - t0, 1),
    }))
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
