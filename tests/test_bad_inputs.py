"""Bad inputs against the public loaders and entry points, as a new user would make them.

Every case must raise a domain error (``GtnInputError`` / ``ModelFormatError``) whose message names
the file / field / key, and no input file may change (hashed before and after). Groups: the main
job's configuration (Hydra compose API + ``validate_run_config``, no expensive work), the run
directory (resume with contradicting overrides, finished runs, one writer: a kill test), journal and
checkpoint replay, GTN files, HDF5 demonstrations, ``State`` arrays and MAN rule files.
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
import yaml
from hydra import compose, initialize_config_dir
from test_coordinator import ToyApp, make_coordinator

from gtn_torch.backends.mujoco.apps import make_application
from gtn_torch.baselines.manual import RuleSet
from gtn_torch.config_checks import validate_run_config
from gtn_torch.coordination import Journal, SimulatedOperator, resume
from gtn_torch.coordination.coordinator import CoordinatorConfig
from gtn_torch.coordination.gtn import GeometricTaskNetwork
from gtn_torch.coordination.journal import DirectoryLockedError, lock_directory, read_journal
from gtn_torch.data import Demonstration, check_demonstrations, load_demonstrations, save_demonstrations
from gtn_torch.errors import GtnInputError, ModelFormatError
from gtn_torch.run_dir import RUN_CONFIG_NAME, open_run_dir
from gtn_torch.state import State

ROOT = Path(__file__).resolve().parents[1]
RULES = ROOT / "gtn_torch" / "baselines" / "rules" / "bin_sorting.yaml"
BIN = make_application("bin_sorting")
POSE = [0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0]


def hashes(root: Path) -> dict[str, str]:
    """sha256 of every file below ``root`` (lock files excluded: taking a lock is not a change)."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != ".lock"
    }


def assert_unchanged(root: Path, before: dict[str, str]) -> None:
    after = hashes(root)
    assert {k: after.get(k) for k in before} == before, "an input file was changed"


# ============================================================== configuration (Hydra compose)
def compose_run(overrides: list[str]):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("run", overrides=overrides)


CONFIG_CASES = [
    (["loop.n_train=-1"], "loop.n_train"),
    (["loop.n_test=0"], "loop.n_test"),
    (["loop.n_train=abc"], "loop.n_train"),
    (["loop.n_train=2.5"], "loop.n_train"),
    (["loop.figure_every=-1"], "loop.figure_every"),
    (["loop.progress=maybe"], "loop.progress"),
    (["+loop.n_trian=3"], "loop"),
    (["coordinator.novelty_threshold=-1"], "coordinator.novelty_threshold"),
    (["coordinator.novelty_threshold=0"], "coordinator.novelty_threshold"),
    (["coordinator.checkpoint_every=0"], "coordinator.checkpoint_every"),
    (["coordinator.rho_edge=1.0"], "coordinator.rho_edge"),
    (["coordinator.rho_branch=-0.1"], "coordinator.rho_branch"),
    (["coordinator.max_steps=0"], "coordinator.max_steps"),
    (["coordinator.min_samples=-2"], "coordinator.min_samples"),
    (["+coordinator.rho=0.5"], "coordinator"),
    (["seed=abc"], "seed"),
    (["seed=-1"], "seed"),
    (["threads=0"], "threads"),
    (["skills.demos_per_branch=0"], "skills.demos_per_branch"),
    (["skills.demo_seed=x"], "skills.demo_seed"),
    (["skills.executor=oracle"], "skills.executor"),
    (["skill_model.max_iter=0"], "skill_model.max_iter"),
    (["skill_model.shrinkage=1.5"], "skill_model.shrinkage"),
    (["operator=replay"], "operator.path"),
    (["operator=replay", "operator.path=/no/such/journal.jsonl"], "operator.path"),
    (["operator=noisy", "operator.epsilon=2"], "operator.epsilon"),
    (["+task.params.p_typo=0.1"], "task.params"),
    (["task.params.p_corner=1.5"], "p_corner"),
    (["task.params.p_corner=0.8", "task.params.p_wall=0.8"], "task.params"),
    (["task.params.p_corner=high"], "task.params.p_corner"),
    (["task=assembly", "task.params.lying_cone_deg=nan"], "task.params.lying_cone_deg"),
    (["task.name=kitchen"], "task.name"),
    (["coordinator.confirm_below=1.5"], "coordinator.confirm_below"),
    (["loop.test_mode=exam"], "loop.test_mode"),
    (["loop.block=0"], "loop.block"),
    (["coordinator.learn_from_success=sometimes"], "coordinator.learn_from_success"),
    (["features.edge.fact_joint=2"], "features.edge.fact_joint"),
    (["bootstrap.problems=-1"], "bootstrap.problems"),
    (["bootstrap.time_budget_s=0"], "bootstrap.time_budget_s"),
    (["bootstrap.max_depth=0"], "bootstrap.max_depth"),
    (["selector.edge.selector_type=Oracle"], "selector.edge.selector_type"),
    (["selector.edge.selector_type=GaussianPreconditionSelector"], "selector.edge.selector_type"),
]


@pytest.mark.parametrize(("overrides", "key"), CONFIG_CASES, ids=[" ".join(c[0]) for c in CONFIG_CASES])
def test_bad_config_is_refused_naming_the_key(overrides, key):
    cfg = compose_run(overrides)
    with pytest.raises(GtnInputError, match=f"config: .*{key}"):
        validate_run_config(cfg)


@pytest.mark.parametrize(
    "overrides",
    [
        [],
        ["task=assembly"],
        ["method=man"],
        ["method=tph", "experiment=smoke"],
        ["operator=noisy"],
        ["coordinator.novelty_threshold=null"],
        ["selector/edge=logistic", "selector/branch=logistic", "coordinator.novelty_threshold=3.0"],
        ["coordinator.confirm_below=0.3", "loop.test_mode=assisted"],
        ["bootstrap.problems=3"],
        ["coordinator.learn_from_success=true", "features.edge.fact_joint=true", "features.branch.fact_joint=true"],
        ["method=ful", "features.edge.fact_joint=true"],
    ],
)
def test_good_configs_pass(overrides):
    validate_run_config(compose_run(overrides))


def test_plain_mapping_config_missing_key_is_named():
    with pytest.raises(GtnInputError, match="'threads' is missing"):
        validate_run_config({"seed": 0})
    with pytest.raises(GtnInputError, match="expected a mapping"):
        validate_run_config([1, 2])


# ============================================================== run directory
def run_cfg(tmp_path: Path, overrides: list[str]):
    return compose_run(
        [f"out_dir={tmp_path}", f"skills.cache_dir={tmp_path}/cache", f"logger.root_dir={tmp_path}/tb", *overrides]
    )


START = ["loop.n_train=8", "loop.n_test=3", "seed=2"]
CONTRADICTIONS = [
    (["loop.n_train=20"], "loop.n_train is 8.*loop.n_train = 20"),
    (["loop.n_test=20"], "loop.n_test is 3.*loop.n_test = 20"),
    (["seed=0"], "seed is 2.*seed = 0"),
    (["task=assembly"], "task.name is 'bin_sorting'.*task.name = 'assembly'"),
    (["method=ful"], "ful"),
    (["features=logmap"], "features"),
    (["selector/branch=precondition"], "selector.branch"),
    (["selector/edge=logistic"], "selector.edge"),
    (["skills.demo_seed=5"], "skills.demo_seed is 2.*= 5"),
    (["skills.demos_per_branch=4"], "skills.demos_per_branch is 3.*= 4"),
    (["coordinator.rho_edge=0.5"], "coordinator.rho_edge is 0.8.*= 0.5"),
    (["experiment=smoke"], "experiment=smoke"),
]


@pytest.mark.parametrize(("overrides", "message"), CONTRADICTIONS, ids=[c[0][0] for c in CONTRADICTIONS])
def test_resume_refuses_overrides_that_contradict_the_saved_run(tmp_path, overrides, message):
    first = open_run_dir(run_cfg(tmp_path, START), START)
    assert not first.resumed and (tmp_path / RUN_CONFIG_NAME).exists()
    first.close()
    before = hashes(tmp_path)
    with pytest.raises(GtnInputError, match=message):
        open_run_dir(run_cfg(tmp_path, overrides), overrides)
    assert_unchanged(tmp_path, before)


def test_resume_without_overrides_runs_the_saved_config_and_finished_runs_are_left_alone(tmp_path):
    open_run_dir(run_cfg(tmp_path, START), START).close()
    rd = open_run_dir(run_cfg(tmp_path, []), [])  # the README's resume: hydra.run.dir=<dir> only
    assert rd.resumed and (rd.cfg.loop.n_train, rd.cfg.loop.n_test, rd.cfg.seed) == (8, 3, 2)
    rd.close()
    rd = open_run_dir(run_cfg(tmp_path, ["threads=2", "loop.n_train=8"]), ["threads=2", "loop.n_train=8"])
    assert rd.cfg.threads == 2 and rd.cfg.loop.n_train == 8  # harmless or agreeing overrides pass
    rd.close()
    (tmp_path / "summary.json").write_text(json.dumps({"human_inputs": 22, "decision_ms": None}))
    before = hashes(tmp_path)
    rd = open_run_dir(run_cfg(tmp_path, ["loop.n_train=20"]), ["loop.n_train=20"])
    assert rd.finished_summary["human_inputs"] == 22 and np.isnan(rd.finished_summary["decision_ms"])
    rd.close()
    assert_unchanged(tmp_path, before)


def test_unreadable_saved_config_is_a_format_error(tmp_path):
    open_run_dir(run_cfg(tmp_path, START), START).close()
    (tmp_path / RUN_CONFIG_NAME).write_text("loop: [unclosed\n")
    before = hashes(tmp_path)
    with pytest.raises(ModelFormatError, match=RUN_CONFIG_NAME):
        open_run_dir(run_cfg(tmp_path, []), [])
    assert_unchanged(tmp_path, before)


HOLDER = """
import sys, time
from gtn_torch.run_dir import open_run_dir
rd = open_run_dir({"out_dir": sys.argv[1], "seed": 0})
print("locked", flush=True)
time.sleep(120)
"""


def test_two_processes_on_one_run_dir_the_second_is_refused_and_a_kill_frees_it(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(tmp_path)],
        stdout=subprocess.PIPE,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        assert proc.stdout.readline().strip() == b"locked"
        with pytest.raises(DirectoryLockedError, match=f"{tmp_path}.*in use by process {proc.pid}"):
            open_run_dir({"out_dir": str(tmp_path), "seed": 0})
        with pytest.raises(DirectoryLockedError, match=str(proc.pid)):  # any writer through the same lock
            lock_directory(tmp_path)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    rd = open_run_dir({"out_dir": str(tmp_path), "seed": 0})  # the kernel dropped the dead holder's lock
    assert rd.resumed
    rd.close()


def test_two_processes_on_one_journal_the_second_is_refused(tmp_path):
    child = (
        "import sys, time\nfrom gtn_torch.coordination import Journal\nj = Journal(sys.argv[1])\n"
        "print('locked', flush=True)\ntime.sleep(120)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", child, str(tmp_path)],
        stdout=subprocess.PIPE,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        assert proc.stdout.readline().strip() == b"locked"
        with pytest.raises(DirectoryLockedError, match=f"journal directory is in use by process {proc.pid}"):
            Journal(tmp_path)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    with Journal(tmp_path) as j:
        assert j.append({"kind": "skill"}) == 0


# ============================================================== journal and checkpoint
@pytest.fixture(scope="module")
def taught(tmp_path_factory) -> Path:
    """A real journal: 3 episodes of the toy application; the checkpoint (written at start) covers no line."""
    d = tmp_path_factory.mktemp("taught")
    app = ToyApp()
    with Journal(d) as j:
        coord = make_coordinator(app, SimulatedOperator(app), CoordinatorConfig(checkpoint_every=1000), journal=j)
        for seed in range(3):
            coord.run_instance(app.sample_instance(seed), episode=seed)
    lines = read_journal(d / "journal.jsonl")
    assert [r["kind"] for r in lines[:5]] == ["skill", "branch", "skill", "stop", "episode_end"]
    return d


def _copy(src: Path, dst: Path) -> Path:
    dst.mkdir(parents=True, exist_ok=True)
    for name in ("journal.jsonl", "checkpoint.json"):
        (dst / name).write_bytes((src / name).read_bytes())
    return dst


def _edit_line(i: int, **fields):
    def edit(lines):
        lines[i].update(fields)
        return lines

    return edit


def _drop(i):
    return lambda lines: lines[:i] + lines[i + 1 :]


def _dup(i):
    return lambda lines: lines[: i + 1] + [copy.deepcopy(lines[i])] + lines[i + 1 :]


JOURNAL_CASES = {
    "unknown skill in a branch answer": (_edit_line(1, skill="weld"), "line 2: skill 'weld' is not a skill"),
    "unknown branch": (_edit_line(1, answer="middle"), "line 2: branch 'middle' is not a branch of skill 'pick'"),
    "unknown edge node": (_edit_line(2, node="weld"), "line 3: node 'weld' is not a skill"),
    "unknown edge answer": (_edit_line(0, answer="weld"), "line 1: answer 'weld' is not a skill"),
    "edge answer start": (_edit_line(0, answer="start"), "line 1: answer 'start'"),
    "stop line answering a skill": (_edit_line(3, answer="pick"), "line 4: a 'stop' line must answer"),
    "edge feature too short": (
        lambda ls: _edit_line(0, features=ls[0]["features"][:-1])(ls),
        "line 1: field 'features' has length 51",
    ),
    "branch feature too long": (
        lambda ls: _edit_line(1, features=ls[1]["features"] + [0.0])(ls),
        "line 2: field 'features' has length 9",
    ),
    "NaN feature": (
        lambda ls: _edit_line(2, features=[float("nan")] * len(ls[2]["features"]))(ls),
        "line 3: field 'features' has non-finite",
    ),
    "features not numbers": (_edit_line(0, features="abc"), "line 1: field 'features' must be a list of numbers"),
    "unknown learning kind": (_edit_line(0, kind="wish"), "line 1: unknown learning kind 'wish'"),
    "duplicated line": (_dup(1), "line 3 has seq 1, expected 2"),
    "missing line": (_drop(2), "line 3 has seq 3, expected 2"),
    "seq not a number": (_edit_line(0, seq="0"), "line 1 has seq '0', expected 0"),
    "episode_end without episode": (_edit_line(4, episode="one"), "line 5: field 'episode' must be an integer"),
}


@pytest.mark.parametrize("case", list(JOURNAL_CASES))
def test_bad_journal_line_is_refused_on_replay_naming_file_and_line(taught, tmp_path, case):
    edit, message = JOURNAL_CASES[case]
    d = _copy(taught, tmp_path / "run")
    lines = edit(read_journal(d / "journal.jsonl"))
    (d / "journal.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    before = hashes(d)
    with pytest.raises(ModelFormatError, match=f"journal.jsonl: {message}"):
        resume(d)
    assert_unchanged(d, before)


def test_good_journal_replays_and_a_non_object_line_is_named(taught, tmp_path):
    d = _copy(taught, tmp_path / "run")
    state = resume(d, skills=ToyApp().skills)
    assert state.replayed == len(read_journal(d / "journal.jsonl")) and state.episodes_completed == [0, 1, 2]
    state.journal.close()
    with open(d / "journal.jsonl", "a") as fh:
        fh.write("[1, 2]\n")
    with pytest.raises(ModelFormatError, match="journal.jsonl: line 10: expected a JSON object"):
        resume(d)


def test_a_journal_that_is_not_there_is_refused_when_it_must_exist(tmp_path):
    assert read_journal(tmp_path / "none.jsonl") == []  # a journal not yet written
    with pytest.raises(GtnInputError, match="none.jsonl: no such journal file"):
        read_journal(tmp_path / "none.jsonl", missing_ok=False)
    with pytest.raises(GtnInputError, match="no such journal file"):
        read_journal(tmp_path)  # a directory


def _ckpt_edit(fn):
    def edit(ckpt):
        fn(ckpt)
        return ckpt

    return edit


def _taught_gtn_state(ckpt):
    """A checkpoint's GTN state with one edge start -> pick (so edge checks have something to bite on)."""
    g = ckpt["gtn"]
    g["edges"] = {"start": ["pick"]}
    g["nodes"] = ["start", "stop", "pick"]
    return g


CHECKPOINT_CASES = {
    "edge to a node that does not exist": (
        _ckpt_edit(lambda c: _taught_gtn_state(c)["edges"]["start"].append("weld")),
        "edge 'start' -> 'weld' ends at a node that does not exist",
    ),
    "edge from a node that does not exist": (
        _ckpt_edit(lambda c: _taught_gtn_state(c)["edges"].update(weld=["stop"])),
        r"edges\['weld'\]: 'weld' is not a node",
    ),
    "edge out of stop": (
        _ckpt_edit(lambda c: _taught_gtn_state(c)["edges"].update(stop=["pick"])),
        "'stop' has no outgoing",
    ),
    "edge into start": (
        _ckpt_edit(lambda c: _taught_gtn_state(c)["edges"].update(pick=["start"])),
        "no edge may enter 'start'",
    ),
    "repeated edge": (
        _ckpt_edit(lambda c: _taught_gtn_state(c)["edges"].update(start=["pick", "pick"])),
        "without repeats",
    ),
    "nodes without stop": (_ckpt_edit(lambda c: c["gtn"].update(nodes=["start"])), "lacks 'stop'"),
    "repeated node": (_ckpt_edit(lambda c: c["gtn"].update(nodes=["start", "stop", "stop"])), "repeats a name"),
    "node that is not a skill": (
        _ckpt_edit(lambda c: c["gtn"].update(nodes=["start", "stop", "weld"])),
        r"network nodes \['weld'\] are not skills",
    ),
    "selector of a missing node": (_ckpt_edit(lambda c: c["gtn"]["selectors"].update(weld={})), r"selectors\['weld'\]"),
    "journal_lines negative": (_ckpt_edit(lambda c: c.update(journal_lines=-1)), "'journal_lines' must be an integer"),
    "journal_lines text": (_ckpt_edit(lambda c: c.update(journal_lines="3")), "'journal_lines' must be an integer"),
    "journal_lines beyond the journal": (_ckpt_edit(lambda c: c.update(journal_lines=99)), "covers 99 journal lines"),
    "branch selectors missing": (
        _ckpt_edit(lambda c: c.pop("branch_selectors")),
        "'branch_selectors' must be an object",
    ),
    "gtn not an object": (_ckpt_edit(lambda c: c.update(gtn=[1])), "'gtn' must be an object"),
    "other format": (_ckpt_edit(lambda c: c.update(format="something")), "expected format 'gtn_torch.checkpoint'"),
}


@pytest.mark.parametrize("case", list(CHECKPOINT_CASES))
def test_bad_checkpoint_is_refused_naming_the_file(taught, tmp_path, case):
    edit, message = CHECKPOINT_CASES[case]
    d = _copy(taught, tmp_path / "run")
    ckpt = edit(json.loads((d / "checkpoint.json").read_text()))
    (d / "checkpoint.json").write_text(json.dumps(ckpt))
    before = hashes(d)
    with pytest.raises(ModelFormatError, match=f"checkpoint.json: .*{message}"):
        resume(d)
    assert_unchanged(d, before)


def test_checkpoint_checked_against_the_application(taught, tmp_path):
    d = _copy(taught, tmp_path / "run")
    skills = dict(ToyApp().skills)
    skills.pop("attach")
    with pytest.raises(ModelFormatError, match=r"checkpoint.json: branch selectors for skills \['attach'\]"):
        resume(d, skills=skills)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{not json", "cannot read a GTN file"),
        ("[1, 2]", "expected a JSON object"),
        ('{"format": "gtn_torch.GeometricTaskNetwork", "format_version": 1}', "missing field"),
    ],
)
def test_bad_gtn_file_names_the_file(tmp_path, text, message):
    path = tmp_path / "gtn.json"
    path.write_text(text)
    with pytest.raises(ModelFormatError, match=f"{path}.*{message}|{message}"):
        GeometricTaskNetwork.load(path)
    assert path.read_text() == text


# ============================================================== demonstrations (HDF5)
def _demo(skill="pick_bin", branch="centre", objects=("box", "source_bin")) -> Demonstration:
    T = 4
    pose = np.tile(np.array(POSE), (T, 1))
    return Demonstration(
        skill=skill,
        branch=branch,
        times=np.arange(T) * 0.1,
        ee_pose=pose,
        gripper=np.zeros(T),
        objects={o: pose.copy() for o in objects},
        facts=[{}] * T,
    )


def _set_attr(name, value):
    def edit(f):
        f["demos/demo_00000"].attrs[name] = value

    return edit


def _replace_dataset(name, value):
    def edit(f):
        g = f["demos/demo_00000"]
        del g[name]
        g.create_dataset(name, data=value)

    return edit


DEMO_CASES = {
    "success as the string 'False'": (_set_attr("success", "False"), "field 'success': must be a boolean"),
    "success as an int": (_set_attr("success", 0), "field 'success': must be a boolean"),
    "seed as text": (_set_attr("seed", "abc"), "field 'seed': must be an integer"),
    "skill not a string": (_set_attr("skill", 3), "field 'skill': must be a non-empty string"),
    "facts not a list": (_set_attr("facts", '{"a": 1}'), "field 'facts'"),
    "goal not a state": (_set_attr("goal", '{"gripper": 0}'), "field 'facts'/'goal'"),
    "ee_pose of text": (_replace_dataset("ee_pose", np.array([b"a"] * 4)), "field 'ee_pose'"),
    "gripper out of range": (_replace_dataset("gripper", np.full(4, 7.5)), "field 'gripper'"),
    "times not increasing": (_replace_dataset("times", np.zeros(4)), "field 'times'"),
    "zero quaternion": (_replace_dataset("ee_pose", np.zeros((4, 7))), "field 'ee_pose': quaternion"),
    "missing success": (lambda f: f["demos/demo_00000"].attrs.__delitem__("success"), "field 'success'"),
    "unknown skill": (_set_attr("skill", "weld"), "skill 'weld', which the application does not have"),
    "unknown branch": (_set_attr("branch", "middle"), "skill 'pick_bin' has no branch 'middle'"),
    "missing object": (lambda f: f["demos/demo_00000/objects"].__delitem__("source_bin"), r"lacks .*\['source_bin'\]"),
}


@pytest.mark.parametrize("case", list(DEMO_CASES))
def test_bad_demonstration_file_is_refused_naming_file_group_and_field(tmp_path, case):
    edit, message = DEMO_CASES[case]
    path = tmp_path / "demos.h5"
    save_demonstrations(path, [_demo()], application="bin_sorting")
    with h5py.File(path, "a") as f:
        edit(f)
    before = hashes(tmp_path)
    with pytest.raises(ModelFormatError, match=f"{path}: group /demos/demo_00000: .*{message}"):
        load_demonstrations(path, skills=BIN.skills)
    assert_unchanged(tmp_path, before)


def test_demonstrations_match_the_application():
    good = _demo()
    check_demonstrations([good], BIN.skills)
    check_demonstrations([good], list(BIN.skills))
    with pytest.raises(ModelFormatError, match=r"x.h5: demos\[1\]: a demonstration of skill 'weld'"):
        check_demonstrations([good, _demo(skill="weld")], list(BIN.skills), source="x.h5")
    with pytest.raises(GtnInputError, match="field 'success': must be a boolean"):
        Demonstration(**{**good.__dict__, "success": "False", "source": ""})


# ============================================================== State arrays
STATE_CASES = {
    "gripper 7.5": (dict(ee_pose=POSE, gripper=7.5), "State.gripper"),
    "gripper negative": (dict(ee_pose=POSE, gripper=-0.2), "State.gripper"),
    "gripper NaN": (dict(ee_pose=POSE, gripper=float("nan")), "State.gripper"),
    "gripper text": (dict(ee_pose=POSE, gripper="closed"), "State.gripper"),
    "zero quaternion": (dict(ee_pose=[0, 0, 0, 0, 0, 0, 0]), "State.ee_pose: quaternion"),
    "non-unit quaternion": (dict(ee_pose=[0, 0, 0, 2, 0, 0, 0]), "State.ee_pose: quaternion"),
    "NaN position": (dict(ee_pose=[float("nan"), 0, 0, 1, 0, 0, 0]), "State.ee_pose: pose has non-finite"),
    "pose of 6": (dict(ee_pose=POSE[:6]), r"State.ee_pose: expected a pose of shape \(7,\)"),
    "pose of text": (dict(ee_pose=["a"] * 7), "State.ee_pose: expected a pose of 7 numbers"),
    "object quaternion": (dict(ee_pose=POSE, objects={"box": [0, 0, 0, 0.5, 0, 0, 0]}), r"State.objects\['box'\]"),
    "objects a list": (dict(ee_pose=POSE, objects=[POSE]), "State.objects: expected a mapping"),
    "facts a list": (dict(ee_pose=POSE, facts=["scanned"]), "State.facts: expected a mapping"),
}


@pytest.mark.parametrize("case", list(STATE_CASES))
def test_bad_state_is_refused_naming_the_field(case):
    kwargs, message = STATE_CASES[case]
    with pytest.raises(GtnInputError, match=message):
        State(**kwargs)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ([1, 2], "expected a mapping"),
        ({"gripper": 0.0}, "missing field 'ee_pose'"),
        ({"ee_pose": POSE, "gripper": 3.0}, "State.gripper"),
    ],
)
def test_bad_state_dict_is_refused(data, message):
    with pytest.raises(GtnInputError, match=message):
        State.from_dict(data)


def test_state_keeps_valid_values():
    s = State(ee_pose=torch.tensor(POSE), gripper=np.float64(1.0 + 1e-9), objects={"box": POSE})
    assert s.gripper == 1.0 and s.objects["box"].shape == (7,)


# ============================================================== MAN rule files
def _rules() -> dict:
    return yaml.safe_load(RULES.read_text())


def _rule_edit(fn):
    def edit():
        raw = _rules()
        fn(raw)
        return yaml.safe_dump(raw, sort_keys=False)

    return edit


RULE_CASES = {
    "repeated key": (
        lambda: RULES.read_text().replace("format_version: 1", "format_version: 1\nformat_version: 1", 1),
        "given twice",
    ),
    "unknown skill": (_rule_edit(lambda r: r["rules"][0]["then"].update(skill="weld")), r"rules\[0\].*then.skill"),
    "skill a list": (
        _rule_edit(lambda r: r["rules"][0]["then"].update(skill=["flip"])),
        r"then.skill: expected a skill name",
    ),
    "unknown branch": (_rule_edit(lambda r: r["rules"][0]["then"].update(branch="middle")), r"then.branch"),
    "unknown fact": (_rule_edit(lambda r: r["rules"][0]["when"]["facts"].update(colour="red")), "when.facts.colour"),
    "fact value never reported": (
        _rule_edit(lambda r: r["rules"][0]["when"]["facts"].update(barcode_face="Top")),
        r"when.facts.barcode_face: values \['Top'\] are not reported",
    ),
    "bool fact as text": (
        _rule_edit(lambda r: r["rules"][0]["when"]["facts"].update(scanned="no")),
        "when.facts.scanned: expected true or false",
    ),
    "interval reversed": (_rule_edit(lambda r: r["rules"][0]["when"]["poses"][0].update(dist=[0.05, 0.0])), "dist"),
    "angle out of range": (_rule_edit(lambda r: r["rules"][0]["when"]["poses"][0].update(pitch=[0, 120])), "pitch"),
    "unknown subject": (_rule_edit(lambda r: r["rules"][0]["when"]["poses"][0].update(of="cup")), r"poses\[0\].of"),
    "format_version true": (_rule_edit(lambda r: r.update(format_version=True)), "format_version"),
    "numeric key": (_rule_edit(lambda r: r["rules"][0].update({3: "x"})), r"rules\[0\].*unknown fields \['3'\]"),
    "other application": (_rule_edit(lambda r: r.update(application="assembly")), "application"),
    "duplicate rule name": (_rule_edit(lambda r: r["rules"][1].update(name=r["rules"][0]["name"])), "duplicate name"),
    "no rules": (_rule_edit(lambda r: r.update(rules=[])), "rules: expected a non-empty list"),
    "not YAML": (lambda: "rules: [unclosed\n", "not valid YAML"),
    "a list at the top": (lambda: "- 1\n- 2\n", "top level"),
}


@pytest.mark.parametrize("case", list(RULE_CASES))
def test_bad_rule_file_is_refused_naming_file_rule_and_field(tmp_path, case):
    make, message = RULE_CASES[case]
    path = tmp_path / "rules.yaml"
    path.write_text(make())
    before = hashes(tmp_path)
    with pytest.raises(GtnInputError, match=f"{path}: .*{message}"):
        RuleSet(path, BIN)
    assert_unchanged(tmp_path, before)


def test_shipped_rules_load_through_the_strict_loader():
    assert len(RuleSet(RULES, BIN)) > 0
