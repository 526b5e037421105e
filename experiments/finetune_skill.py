"""Fine-tune a learned skill's Gaussians by backpropagation through retrieval (a Lightning recipe).

    python experiments/finetune_skill.py [--steps 15] [--lr 3e-3] [--seed 0]

EM learns a TP-HSMM from a few synthetic reaching demos (``make_reaching_dataset``); then a
``LightningModule`` trained by ``Trainer`` lowers the reproduction error of those demos: each one is retrieved
from its own frames and start along its own Viterbi path (computed once from all its observations, so the
retrieval is in phase with the demo; the path is discrete and held fixed), the loss
is the mean squared position error plus the squared orientation angle to the demo, and Adam steps the means
(and with ``--covariances`` the Cholesky factors of the covariances too). After each step the quaternion means
are re-projected onto S^3 (``TPHSMM.project_``). A validation set (new frame pairs of another seed, against
the noise-free reaches) picks the best step and stops early; the error on the data set's own held-out frame
pairs, never used for training or selection, is printed before and after. Lightning is used here only;
``gtn_torch.skills`` does not import it.
"""

from __future__ import annotations

import argparse
import copy
import json
import warnings

import lightning as L
import torch
from lightning.pytorch.callbacks import EarlyStopping
from torch.utils.data import DataLoader

from gtn_torch.geometry.quaternion import quat_angle
from gtn_torch.skills import TPHSMM, make_reaching_dataset, retrieve
from gtn_torch.skills.viterbi import hsmm_viterbi, left_to_right_chain

# The retrieval settings of the skill library (damped LQR, orientation moves dearer than positions).
RETRIEVAL = {"vel_weight": 3.0, "rotation_control_cost": 1e-4}


def reproduction_error(obs: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean over time of squared position error (m^2) + squared orientation angle (rad^2); both (T, 8)."""
    pos = (obs[:, :3] - target[:, :3]).square().sum(-1)
    ang = quat_angle(obs[:, 3:7], target[:, 3:7]).square()
    return (pos + ang).mean()


def held_out_error(model: TPHSMM, ds) -> dict:
    """Mean position error (cm) and final orientation error (deg) over the data set's held-out reaches."""
    pos, ang = [], []
    with torch.no_grad():
        for f, b, gt in zip(ds.test_frames, ds.test_branches, ds.test_trajectories):
            obs = retrieve(model, b, f, gt[0], n_steps=gt.shape[0], **RETRIEVAL).observations
            pos.append(float((obs[:, :3] - gt[:, :3]).norm(dim=-1).mean()))
            ang.append(float(quat_angle(obs[-1, 3:7], gt[-1, 3:7])))
    return {"pos_cm": 100 * sum(pos) / len(pos), "final_deg": 57.29578 * sum(ang) / len(ang)}


def demo_path(model: TPHSMM, demo) -> torch.Tensor:
    """(T,) the demo's Viterbi component sequence given all its observations (its own timing), so the retrieval
    it is compared with step by step is in phase with it."""
    b = model.branch_index(demo.branch)
    log_obs = model.log_emission(demo.frames, b, demo.observations)  # (T, K)
    log_init, log_trans, log_final = left_to_right_chain(model.n_components)
    log_dur = model.log_duration_pmf(b, demo.n_steps)
    return hsmm_viterbi(log_obs, log_init, log_trans, log_dur, log_final)[0]


class SkillFineTuner(L.LightningModule):
    """Refines ``model.mu`` and ``model.raw_chol`` to reproduce ``demos`` (Viterbi paths fixed at the start).

    Args:
        model: a fitted TPHSMM (trained in place; durations stay frozen).
        demos: SkillDemos with ``frames`` as (P, 7) poses.
        lr: Adam learning rate.
    """

    def __init__(self, model: TPHSMM, demos, val_set=None, lr: float = 2e-3, covariances: bool = False):
        super().__init__()
        self.model = model
        self.demos = list(demos)
        self.val_set = val_set
        self.lr = lr
        self.best: tuple[float, dict] | None = None
        with torch.no_grad():  # the fixed paths: each demo's own Viterbi segmentation under the model before
            self.paths = [demo_path(model, d) for d in self.demos]
        self.trained = [model.mu, model.raw_chol] if covariances else [model.mu]
        for p in self.trained:
            p.requires_grad_(True)

    def loss(self, i: int) -> torch.Tensor:
        d = self.demos[i]
        obs = retrieve(self.model, d.branch, d.frames, d.observations[0], components=self.paths[i], **RETRIEVAL)
        return reproduction_error(obs.observations, d.observations)

    def training_step(self, batch, batch_idx):
        loss = torch.stack([self.loss(int(i)) for i in batch]).mean()
        self.log("train_loss", loss, prog_bar=False, batch_size=len(batch))
        return loss

    def on_train_batch_end(self, outputs, batch, batch_idx) -> None:
        self.model.project_()  # quaternion means back onto S^3 after the step

    def validation_step(self, batch, batch_idx):
        err = held_out_error(self.model, self.val_set)["pos_cm"]
        self.log("val_pos_cm", err, batch_size=1)
        if self.best is None or err < self.best[0]:
            self.best = (err, copy.deepcopy(self.model.state_dict()))

    def configure_optimizers(self):
        return torch.optim.Adam(self.trained, lr=self.lr)

    def train_dataloader(self):
        return DataLoader(list(range(len(self.demos))), batch_size=len(self.demos), shuffle=False)

    def val_dataloader(self):
        return DataLoader([0], batch_size=1)


def finetune(model: TPHSMM, demos, val_set, steps: int = 15, lr: float = 2e-3, covariances: bool = False) -> TPHSMM:
    """A fine-tuned copy of ``model``: up to ``steps`` full-batch Adam steps on ``demos``, the step with the lowest
    validation error on ``val_set`` (a ReachingDataset's held-out frames; the untuned model included), frozen."""
    tuned = copy.deepcopy(model)
    module = SkillFineTuner(tuned, demos, val_set, lr, covariances)
    trainer = L.Trainer(
        max_steps=steps,
        max_epochs=steps,
        num_sanity_val_steps=1,  # validates the untuned model first: it is a candidate too
        callbacks=[EarlyStopping("val_pos_cm", patience=3, mode="min")],
        accelerator="cpu",
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*does not have many workers.*")
        warnings.filterwarnings("ignore", message=".*isinstance.treespec, LeafSpec.*")
        trainer.fit(module)
    tuned.load_state_dict(module.best[1])
    tuned.requires_grad_(False)
    return tuned


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=15)
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--covariances", action="store_true", help="train the covariances too (overfits 2 demos)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--demos", type=int, default=4)
    parser.add_argument("--test", type=int, default=4)
    parser.add_argument("--T", type=int, default=100)
    parser.add_argument("--shrinkage", type=float, default=0.5, help="EM's covariance shrinkage (0: plain ML EM)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    L.seed_everything(args.seed, verbose=False)
    ds = make_reaching_dataset(n_demos=args.demos, n_test=args.test, T=args.T, seed=args.seed)
    model = TPHSMM.fit(ds.demos, ds.spec, ds.manifold, shrinkage=args.shrinkage)
    val = make_reaching_dataset(n_demos=2, n_test=args.test, T=args.T, seed=args.seed + 1000)
    before = held_out_error(model, ds)
    tuned = finetune(model, ds.demos, val, args.steps, args.lr, args.covariances)
    after = held_out_error(tuned, ds)
    q = tuned.mu[..., 3:7].norm(dim=-1)
    result = {"before": before, "after": after, "max_unit_norm_error": float((q - 1).abs().max())}
    print(f"held-out mean position error: {before['pos_cm']:.2f} cm -> {after['pos_cm']:.2f} cm")
    print(f"held-out final orientation error: {before['final_deg']:.2f} deg -> {after['final_deg']:.2f} deg")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
