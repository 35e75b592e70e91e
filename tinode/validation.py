"""The training validation: raw IK error of a flow on a fixed held-out set, and its one-line summary."""

from __future__ import annotations

import numpy as np
import torch

from .chainflow import ChainSampler
from .metrics import error_summary
from .pose import pose_errors
from .settings import TrainSettings


class Validation:
    """Raw IK error on a fixed held-out set: FK of uniform configurations drawn from ``seed``.

    The same targets and base latents are used at every validation and by any
    run with the same val settings, so numbers compare across runs.
    """

    def __init__(self, robot, space, settings: TrainSettings):
        self.robot, self.space, self.settings = robot, space, settings
        rng = np.random.default_rng(settings.val_seed)
        self.poses = robot.fk(robot.uniform(settings.val_targets, rng))
        gen = torch.Generator().manual_seed(settings.val_seed)
        self.z = torch.randn(settings.val_targets, robot.dof, generator=gen).numpy()

    def run(self, flow) -> list[dict]:
        """Per latent std: {'std', 'pos_mm', 'rot_deg'} error stats (worst end effector per sample)."""
        sampler = ChainSampler(self.robot, self.space, flow, backend="torch")
        out = []
        for std in self.settings.val_stds:
            q = sampler.sample(self.poses, np.float32(std) * self.z, self.settings.val_steps,
                               self.settings.val_method)
            pos, rot = pose_errors(self.poses, self.robot.fk(q))
            out.append({"std": std, "pos_mm": error_summary(pos.max(axis=1)),
                        "rot_deg": error_summary(rot.max(axis=1))})
        return out


def format_raw(raw: list[dict]) -> str:
    """'std 1: 120.3 mm 39.10 deg | std 0.5: ...' (medians)."""
    return " | ".join(f"std {r['std']:g}: {r['pos_mm']['median']:.1f} mm {r['rot_deg']['median']:.2f} deg"
                      for r in raw)
