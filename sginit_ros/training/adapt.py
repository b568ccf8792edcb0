"""Offline adaptation (`sginit run --adapt-priors STEPS`, beyond the paper):
fine-tune a priors checkpoint self-supervised on the recording about to be
processed (its own frames, no labels), before the VO runs on it."""
from __future__ import annotations

import time
from pathlib import Path

from sginit_ros.priors.checkpoint import load_checkpoint
from sginit_ros.training.trainer import TrainConfig, train

ADAPT_LR = 5e-5  # half the training rate: small steps away from what the priors already know


def adapt_priors(source, priors_path: str, out: Path, steps: int, device: str = "cpu", log=print) -> dict:
    """Fine-tune for `steps` steps; writes `out` (the adapted checkpoint) and its CSV log."""
    if steps <= 0:
        raise ValueError(f"--adapt-priors needs a positive number of steps, got {steps}")
    meta = load_checkpoint(priors_path).meta
    cfg = TrainConfig(inputs=[str(getattr(source, "name", "recording"))], out=str(out),
                      size=(meta.height, meta.width), epochs=10 ** 6, max_steps=steps, lr=ADAPT_LR,
                      lr_step_epochs=10 ** 6, device=device, init_from=str(priors_path),
                      checkpoint_every_epoch=False)
    t = time.perf_counter()
    summary = train(cfg, log=log, sources=[source])
    summary["adapt_seconds"] = round(time.perf_counter() - t, 1)
    return summary
