"""HDF5 demonstrations: round trip, schema errors, and the demonstrator's recordings."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from gtn_torch.data import Demonstration, load_demonstrations, read_file_attrs, save_demonstrations
from gtn_torch.errors import GtnInputError, ModelFormatError


def _demo(T=6, seed=3, skill="pick", branch="lying"):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(T, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    ee = np.concatenate([rng.normal(size=(T, 3)), q], axis=1)
    obj = np.concatenate([rng.normal(size=(T, 3)), q[::-1]], axis=1)
    facts = [{"scanned": t > 2, "barcode_face": "top"} for t in range(T)]
    return Demonstration(
        skill,
        branch,
        np.linspace(0, 1, T),
        ee,
        rng.uniform(0, 1, T),
        {"cap": obj},
        facts,
        seed=seed,
        success=True,
    )


def test_round_trip(tmp_path):
    demos = [_demo(seed=1), _demo(T=9, seed=2, skill="drop", branch="from_top")]
    path = tmp_path / "d.h5"
    save_demonstrations(path, demos, application="assembly")
    attrs = read_file_attrs(path)
    assert attrs["format_version"] == 1 and attrs["application"] == "assembly"
    back = load_demonstrations(path)
    assert len(back) == 2
    for a, b in zip(demos, back):
        assert (a.skill, a.branch, a.seed, a.success) == (b.skill, b.branch, b.seed, b.success)
        np.testing.assert_array_equal(a.times, b.times)
        np.testing.assert_array_equal(a.ee_pose, b.ee_pose)
        np.testing.assert_array_equal(a.objects["cap"], b.objects["cap"])
        assert a.facts == b.facts
    states = back[1].states()
    assert len(states) == 9
    np.testing.assert_allclose(states[4].ee_pose.numpy(), demos[1].ee_pose[4], atol=1e-12)
    assert states[4].facts["scanned"] is True
    assert back[0].robot().shape == (6, 8)
    with h5py.File(path) as f:  # the documented layout
        assert set(f["demos/demo_00001"]) == {"times", "ee_pose", "gripper", "objects"}
        assert f["demos/demo_00001/objects/cap"].shape == (9, 7)


def _corrupt(path, fn):
    with h5py.File(path, "a") as f:
        fn(f)


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda f: f.attrs.__setitem__("format_version", 99), "format_version 99"),
        (lambda f: f.attrs.__delitem__("format_version"), "format_version"),
        (
            lambda f: f["demos/demo_00000"].__delitem__("ee_pose"),
            "demo_00000: field 'ee_pose': dataset is missing",
        ),
        (
            lambda f: (
                f["demos/demo_00000"].__delitem__("gripper"),
                f["demos/demo_00000"].create_dataset("gripper", data=np.zeros(5)),
            ),
            "field 'gripper'.*shape",
        ),
        (lambda f: f["demos/demo_00000/ee_pose"].__setitem__((2, 0), np.nan), "field 'ee_pose'.*NaN"),
        (
            lambda f: f["demos/demo_00000/objects/cap"].__setitem__((1, 3), 5.0),
            "objects/cap'.*unit norm at step 1",
        ),
        (lambda f: f["demos/demo_00000"].attrs.__delitem__("branch"), "field 'branch': attribute is missing"),
        (lambda f: f["demos/demo_00000"].attrs.__setitem__("facts", "[{}]"), "facts.*expected 6"),
    ],
)
def test_schema_errors_name_file_group_field(tmp_path, edit, match):
    path = tmp_path / "bad.h5"
    save_demonstrations(path, [_demo()])
    _corrupt(path, edit)
    with pytest.raises(ModelFormatError, match=match) as err:
        load_demonstrations(path)
    assert "bad.h5" in str(err.value)


def test_constructor_validation():
    d = _demo()
    with pytest.raises(GtnInputError, match="times"):
        Demonstration("pick", "lying", d.times[::-1], d.ee_pose, d.gripper, d.objects, d.facts)
    with pytest.raises(GtnInputError, match="gripper"):
        Demonstration("pick", "lying", d.times, d.ee_pose, d.gripper + 2, d.objects, d.facts)
    with pytest.raises(ModelFormatError, match="not a readable HDF5"):
        load_demonstrations(__file__)


def test_demonstrator_records_physical_execution(tmp_path):
    """A recorded expert pick: states at the rate asked, starting at the state before, the cap lifted
    in the hand at the end, the end-effector at the reference's last pose; reproducible from the seed."""
    from gtn_torch.backends.mujoco.apps import Assembly
    from gtn_torch.backends.mujoco.demonstrator import DemoRunStats, generate_demonstrations

    app = Assembly({"p_standing": 1.0, "p_boundary": 0.0})
    be = app.make_backend()
    stats = DemoRunStats()
    demos = generate_demonstrations(
        app, seed=5, demos_per_branch=1, rate_hz=25.0, backend=be, only=[("pick", "standing")], stats=stats
    )
    assert len(demos) == 1 and stats.instances == 1
    d = demos[0]
    inst = app.sample_instance(d.seed)
    np.testing.assert_allclose(d.objects["cap"][0], inst.initial.objects["cap"].numpy(), atol=2e-3)
    dt = np.diff(d.times)
    assert np.all(dt > 0) and np.median(dt) == pytest.approx(0.04, abs=1e-6)
    assert d.gripper[0] == 0.0 and d.gripper[-1] == 1.0
    assert d.objects["cap"][-1][2] > d.objects["cap"][0][2] + 0.05
    assert np.linalg.norm(d.objects["cap"][-1][:3] - d.ee_pose[-1][:3]) < 0.01
    ref = app.expert_reference("pick", "standing", inst.initial, inst.goal, np.random.default_rng([5, 0, 0]))
    assert np.linalg.norm(d.ee_pose[-1][:3] - ref.poses[-1, :3].numpy()) < 0.005
    path = tmp_path / "demo.h5"
    save_demonstrations(path, demos, application="assembly")
    again = load_demonstrations(path)[0]
    np.testing.assert_array_equal(again.ee_pose, d.ee_pose)
    assert again.goal is not None and "cap" in again.goal.objects
