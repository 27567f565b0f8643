"""One training loop for every model the project trains (policy, dynamics model, toy classifier).

A nanoGPT-style loop, not a framework: sample a batch, compute the loss, step AdamW with a cosine
schedule, update an EMA, log, checkpoint. HF Accelerate places the model and reduces gradients, so
the same loop runs on this CPU and under ``accelerate launch`` on many GPUs or nodes unchanged
(each process draws its own batches from its own seeded generator).

Resuming: ``<out_dir>/train_state.pt`` (weights, EMA, optimiser, step, RNG, history) is written
atomically every ``checkpoint_every`` steps; a new call with the same ``out_dir`` continues from it.
A call with a larger ``steps`` extends a finished run (the cosine schedule is stretched to the new total).
"""

from __future__ import annotations

import copy
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import torch
from tqdm.auto import tqdm

STATE_FILE = "train_state.pt"


@dataclass
class TrainConfig:
    """Optimisation settings shared by all trainers.

    Args:
        steps: optimiser steps in total (a resumed run stops at the same total).
        batch_size: samples per step and process.
        lr: peak learning rate of AdamW.
        schedule: ``"cosine"`` — linear warm-up over ``warmup_steps``, then cosine decay to 10 % at
            ``steps``; ``"constant"`` — ``lr`` throughout (an extended run then continues exactly as
            one longer run would have).
        ema_decay: decay of the weight EMA used for the saved model (None: save raw weights).
        checkpoint_every: steps between resumable checkpoints (and artifact saves).
        seed: seeds the model init (done by the caller) and the batch sampling.
    """

    steps: int = 2000
    batch_size: int = 64
    lr: float = 3e-4
    schedule: str = "cosine"
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    grad_clip: float = 1.0
    ema_decay: float | None = 0.995
    checkpoint_every: int = 500
    log_every: int = 50
    seed: int = 0

    def __post_init__(self) -> None:
        if self.schedule not in ("cosine", "constant"):
            raise ValueError(f"schedule must be 'cosine' or 'constant', got {self.schedule!r}.")
        if self.steps < 0 or self.batch_size < 1 or self.checkpoint_every < 1 or self.log_every < 1:
            raise ValueError("steps must be >= 0 and batch_size, checkpoint_every, log_every >= 1.")


def train(
    model: torch.nn.Module,
    loss_fn: Callable[[torch.nn.Module, Any], torch.Tensor],
    sample_batch: Callable[[torch.Generator], Any],
    config: TrainConfig,
    out_dir: str | os.PathLike,
    save: Callable[[torch.nn.Module, dict], None],
    resume: bool = True,
    progress: bool = True,
    desc: str = "train",
) -> dict:
    """Train ``model`` in place; ``save(ema_or_model, info)`` writes the artifact. Returns the history."""
    from accelerate import Accelerator

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    accelerator = Accelerator(cpu=not torch.cuda.is_available())
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    ema = copy.deepcopy(model).eval().requires_grad_(False) if config.ema_decay else None
    generator = torch.Generator().manual_seed(config.seed + 1000 * accelerator.process_index)
    step, history = 0, {"step": [], "loss": [], "seconds": []}

    state_path = out_dir / STATE_FILE
    if resume and state_path.exists():
        state = torch.load(state_path, map_location="cpu", weights_only=False)
        # fields added since the state was written take their current values; only the total may change
        saved = {**asdict(config), **state["config"], "steps": config.steps}
        if saved != asdict(config):
            changed = sorted(k for k in saved if saved[k] != asdict(config)[k])
            raise ValueError(
                f"{state_path} was written with a different training config ({changed} differ); pass a new "
                "output directory, or the same settings, to resume."
            )
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        if ema is not None:
            ema.load_state_dict(state["ema"])
        generator.set_state(state["generator"])
        step, history = state["step"], state["history"]

    history["start_step"] = step
    model, optimizer = accelerator.prepare(model, optimizer)
    bar = tqdm(total=config.steps, initial=step, desc=desc, disable=not progress or not accelerator.is_main_process)
    start, running = time.time(), []
    while step < config.steps:
        model.train()
        batch = _to_device(sample_batch(generator), accelerator.device)
        for group in optimizer.param_groups:
            group["lr"] = _lr_at(step, config)
        loss = loss_fn(model, batch)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"training loss became {loss.item()} at step {step}; lower --lr.")
        optimizer.zero_grad(set_to_none=True)
        accelerator.backward(loss)
        if config.grad_clip:
            accelerator.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()
        step += 1
        if ema is not None:
            _ema_update(ema, accelerator.unwrap_model(model), min(config.ema_decay, (1 + step) / (10 + step)))
        running.append(loss.item())
        if step % config.log_every == 0 or step == config.steps:
            history["step"].append(step)
            history["loss"].append(sum(running) / len(running))
            history["seconds"].append(time.time() - start)
            bar.set_postfix(loss=f"{history['loss'][-1]:.4f}")
            running = []
        bar.update(1)
        if step % config.checkpoint_every == 0 or step == config.steps:
            accelerator.wait_for_everyone()
            if accelerator.is_main_process:
                raw = accelerator.unwrap_model(model)
                save(ema if ema is not None else raw, {"step": step, "history": history})
                _atomic_torch_save({
                    "model": raw.state_dict(), "optimizer": optimizer.state_dict(),
                    "ema": ema.state_dict() if ema is not None else None, "generator": generator.get_state(),
                    "step": step, "history": history, "config": asdict(config),
                }, state_path)
    bar.close()
    return history


def _lr_at(step: int, config: TrainConfig) -> float:
    if config.schedule == "constant":
        return config.lr
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    progress = (step - config.warmup_steps) / max(1, config.steps - config.warmup_steps)
    return config.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * progress)))


@torch.no_grad()
def _ema_update(ema: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    for e, p in zip(ema.parameters(), model.parameters()):
        e.lerp_(p.detach(), 1 - decay)
    for e, b in zip(ema.buffers(), model.buffers()):
        e.copy_(b)


def _to_device(batch: Any, device: torch.device) -> Any:
    if isinstance(batch, torch.Tensor):
        return batch.to(device)
    if isinstance(batch, dict):
        return {k: _to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(_to_device(v, device) for v in batch)
    return batch


def _atomic_torch_save(obj: Any, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)
