"""Headless rendering of MuJoCo scenes: PNG snapshots, MP4 recordings and a command line.

MuJoCo picks its GL backend when it is first imported, from ``MUJOCO_GL``; the package sets
``MUJOCO_GL=egl`` when it is unset and there is no display (EGL works on the CPU via Mesa llvmpipe).
When mujoco was imported earlier with the default (GLFW) backend and there is no display, the
renderer switches MuJoCo's offscreen context class to EGL, else OSMesa, on first use. When none
works, ``RenderUnavailableError`` names the options.

Command line::

    python -m gtn_torch.backends.mujoco.render --scene bare_suction --out scene.png [--camera overview]
    python -m gtn_torch.backends.mujoco.render --list
    python -m gtn_torch.backends.mujoco.render --scene assembly --problem 10001 --out p.png  # one problem

Scenes come from ``scene.register_scene``; the applications register theirs when
``gtn_torch.backends.mujoco.apps`` is importable.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import importlib  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from gtn_torch.backends.mujoco import scene as scene_mod  # noqa: E402
from gtn_torch.errors import GtnInputError  # noqa: E402


class RenderUnavailableError(RuntimeError):
    """No OpenGL context could be created (no EGL/OSMesa)."""


def _ensure_headless_context() -> None:
    """Without a display, make mujoco.Renderer use an EGL (else OSMesa) context instead of GLFW.

    ``mujoco.Renderer`` reads ``mujoco.rendering.classic.gl_context.GLContext`` when it is built, so
    replacing that attribute is enough; it is a no-op when EGL/OSMesa was selected at import time.
    """
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return
    from mujoco.rendering.classic import gl_context

    current = getattr(gl_context, "GLContext", None)
    module = getattr(current, "__module__", "") or ""
    if module.startswith(("mujoco.egl", "mujoco.osmesa")):
        return
    for name in ("mujoco.egl", "mujoco.osmesa"):
        try:
            cls = importlib.import_module(name).GLContext
            probe = cls(1, 1)
            probe.free()
        except Exception:  # a missing library shows up as ImportError, OSError or a GL error
            continue
        gl_context.GLContext = cls
        return


def _model_data(target: Any) -> tuple[mujoco.MjModel, mujoco.MjData]:
    if hasattr(target, "model") and hasattr(target, "data"):
        return target.model, target.data
    if isinstance(target, tuple) and len(target) == 2:
        return target
    raise GtnInputError(
        f"render: expected a MujocoBackend or a (MjModel, MjData) pair, got {type(target).__name__}"
    )


class Camera:
    """A reusable offscreen renderer; ``frame()`` returns (H, W, 3) uint8 of the current data."""

    def __init__(self, model: mujoco.MjModel, width: int = 640, height: int = 480, camera: str | int = -1):
        if width <= 0 or height <= 0:
            raise GtnInputError(f"render: width and height must be positive, got {width}x{height}")
        # The offscreen buffer must be at least the image size.
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        _ensure_headless_context()
        try:
            self.renderer = mujoco.Renderer(model, height=height, width=width)
        except Exception as err:  # mujoco raises several types depending on the GL failure
            raise RenderUnavailableError(
                f"cannot create an OpenGL context with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r} ({err}); "
                "try MUJOCO_GL=egl (Mesa) or MUJOCO_GL=osmesa (apt-get install libosmesa6)"
            ) from err
        if isinstance(camera, str) and camera not in ("", "free"):
            if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
                raise GtnInputError(f"render: model has no camera {camera!r}")
        self.camera = -1 if camera in ("", "free") else camera

    def frame(self, data: mujoco.MjData) -> np.ndarray:
        self.renderer.update_scene(data, camera=self.camera)
        return self.renderer.render().copy()

    def close(self) -> None:
        self.renderer.close()


def _default_camera(model: mujoco.MjModel) -> str | int:
    return "overview" if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "overview") >= 0 else -1


def snapshot(target: Any, path: str | Path, width: int = 640, height: int = 480,
             camera: str | int | None = None) -> np.ndarray:
    """Render the current state of ``target`` (a MujocoBackend or ``(model, data)``) to a PNG.

    Returns the (height, width, 3) uint8 image. ``camera`` defaults to "overview" when the model has it.
    """
    from PIL import Image

    model, data = _model_data(target)
    cam = Camera(model, width, height, _default_camera(model) if camera is None else camera)
    try:
        mujoco.mj_forward(model, data)
        image = cam.frame(data)
    finally:
        cam.close()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(path)
    return image


def record(backend: Any, reference: Any, path: str | Path, width: int = 640, height: int = 480,
           camera: str | int | None = None, fps: int = 30) -> Any:
    """Execute ``reference`` on ``backend`` while writing an MP4 of it; returns the ExecutionOutcome.

    Frames are taken every ``1 / fps`` simulated seconds by splitting the reference into chunks.
    Needs ``imageio`` with ``imageio-ffmpeg`` (``pip install imageio imageio-ffmpeg``).
    """
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401
    except ImportError as err:
        raise RenderUnavailableError(
            "record() needs the packages imageio and imageio-ffmpeg "
            f"(pip install imageio imageio-ffmpeg): {err}"
        ) from err
    import torch

    from gtn_torch.backends.base import ExecutionOutcome, ReferenceTrajectory

    model, data = _model_data(backend)
    cam = Camera(model, width, height, _default_camera(model) if camera is None else camera)
    times = reference.times
    frame_dt = 1.0 / fps
    edges = torch.arange(0.0, float(times[-1]) + 1e-9, frame_dt, dtype=torch.float64)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    settle = backend.settle_s
    outcomes = []
    try:
        with imageio.get_writer(str(path), fps=fps) as writer:
            writer.append_data(cam.frame(data))
            backend.settle_s = 0.0
            for i, t0 in enumerate(edges.tolist()):
                t1 = min(t0 + frame_dt, float(times[-1]))
                if t1 <= t0 and i > 0:
                    break
                # Knots of this chunk, with interpolated end points, shifted to start at 0.
                inside = (times > t0) & (times < t1)
                ends = torch.tensor([t0, t1], dtype=torch.float64)
                ts = torch.cat([ends, times[inside]]).unique(sorted=True)
                poses = torch.stack([_interp_pose(reference, t) for t in ts.tolist()])
                grip = torch.from_numpy(np.interp(ts.numpy(), times.numpy(), reference.gripper.numpy()))
                if ts.numel() == 1:
                    ts = torch.cat([ts, ts + backend.timestep])
                    poses, grip = poses.repeat(2, 1), grip.repeat(2)
                chunk = ReferenceTrajectory(ts - ts[0], poses, grip)
                outcomes.append(backend.execute(chunk))
                writer.append_data(cam.frame(data))
                if outcomes[-1].aborted:
                    break
            backend.settle_s = settle
            n_settle = int(round(settle * fps))
            for _ in range(n_settle):
                backend.hold(frame_dt)
                writer.append_data(cam.frame(data))
    finally:
        backend.settle_s = settle
        cam.close()
    rmse = float(np.sqrt(np.mean([o.tracking_rmse_m**2 for o in outcomes]))) if outcomes else 0.0
    return ExecutionOutcome(
        final_state=backend.observe(),
        tracking_rmse_m=rmse,
        duration_s=sum(o.duration_s for o in outcomes) + settle,
        aborted=any(o.aborted for o in outcomes),
        info={"frames": len(outcomes) + 1, "video": str(path)},
    )


def _interp_pose(reference: Any, t: float) -> Any:
    """Pose of ``reference`` at time ``t`` (linear position, slerp orientation) as a (7,) tensor."""
    import torch

    from gtn_torch.backends.mujoco.controller import quat_slerp_np

    times = reference.times.numpy()
    poses = reference.poses.numpy()
    k = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 1))
    if k >= len(times) - 1:
        return reference.poses[-1].clone()
    s = float(np.clip((t - times[k]) / (times[k + 1] - times[k]), 0.0, 1.0))
    q0, q1 = poses[k, 3:], poses[k + 1, 3:]
    q1 = -q1 if np.dot(q0, q1) < 0 else q1
    quat = quat_slerp_np(q0[None], q1[None], np.array([s]))[0]
    pos = (1 - s) * poses[k, :3] + s * poses[k + 1, :3]
    return torch.from_numpy(np.concatenate([pos, quat]))


def _import_apps() -> None:
    """Import the applications so that they register their scenes (absent in a bare install)."""
    try:
        importlib.import_module("gtn_torch.backends.mujoco.apps")
    except ModuleNotFoundError as err:
        if err.name is None or not err.name.startswith("gtn_torch.backends.mujoco.apps"):
            raise


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Render a registered MuJoCo scene to a PNG.")
    parser.add_argument("--scene", default="bare_suction", help="registered scene name")
    parser.add_argument("--out", default="scene.png", help="output PNG path")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--camera", default=None, help="camera name (default: overview, else free)")
    parser.add_argument("--list", action="store_true", help="list registered scenes and exit")
    parser.add_argument(
        "--problem", type=int, default=None,
        help="lay out this problem seed of the application named by --scene (its fixtures where it puts them)",
    )
    args = parser.parse_args(argv)
    _import_apps()
    if args.list:
        print("\n".join(scene_mod.scene_names()))
        return 0
    from gtn_torch.backends.mujoco.backend import MujocoBackend

    if args.problem is None:
        backend = MujocoBackend(scene_mod.get_scene(args.scene), settle_s=0.0)
        what = f"scene {args.scene}"
    else:
        from gtn_torch.backends.mujoco.apps import make_application

        app = make_application(args.scene)
        cell = app.make_backend()
        cell.reset(app.sample_instance(args.problem))
        backend = cell.inner
        what = f"{args.scene} problem {args.problem}"
    snapshot(backend, args.out, args.width, args.height, args.camera)
    print(f"wrote {args.out} ({args.width}x{args.height}, {what})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
