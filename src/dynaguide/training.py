"""One training loop for every model the project trains (policy, dynamics model, toy classifier).

A nanoGPT-style loop, not a framework: sample a batch, compute the loss, step AdamW with a cosine
schedule, update an EMA, log, checkpoint. HF Accelerate places the model and reduces gradients, so
the same loop runs on this CPU and under ``accelerate launch`` on many GPUs or nodes unchanged
(each process draws its own batches from its own seeded generator).

Resuming: ``<out_dir>/train_state.safetensors`` (weights, EMA, optimiser, step, every process's
RNG, history; see ``train_state.py``) is written atomically every ``checkpoint_every`` steps by the
main process; a new call with the same ``out_dir`` continues from it. A call with a larger
``steps`` extends a finished run (the cosine schedule is stretched to the new total).

Under ``accelerate launch`` the loss is computed inside the wrapped (DDP) module's forward, so
``loss_fn(model, batch)`` gets the plain model (``model.loss`` works) and gradients are still
all-reduced; each process restores its own generator on resume (a state is refused by a run
with another number of processes). On a CPU-only machine ``accelerate launch --multi_gpu
--num_processes 2 script.py`` starts two gloo processes (tests/test_multiprocess.py).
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

from .train_state import STATE_FILE, TrainState, check_no_legacy, load_train_state, save_train_state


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
        for name in ("steps", "batch_size", "warmup_steps", "checkpoint_every", "log_every", "seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeError(f"TrainConfig.{name} must be an integer, got {value!r}.")
        for name in ("lr", "weight_decay", "grad_clip"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"TrainConfig.{name} must be a finite number >= 0, got {value!r}.")
        if self.lr <= 0:
            raise ValueError(f"TrainConfig.lr must be > 0, got {self.lr!r}.")
        if self.ema_decay is not None and not (isinstance(self.ema_decay, (int, float)) and 0 < self.ema_decay < 1):
            raise ValueError(f"TrainConfig.ema_decay must be in (0, 1) or None, got {self.ema_decay!r}.")
        if (
            self.steps < 0
            or self.batch_size < 1
            or self.checkpoint_every < 1
            or self.log_every < 1
            or self.warmup_steps < 0
        ):
            raise ValueError(
                f"steps ({self.steps}) and warmup_steps ({self.warmup_steps}) must be >= 0 and batch_size "
                f"({self.batch_size}), checkpoint_every ({self.checkpoint_every}), log_every ({self.log_every}) >= 1."
            )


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
    from accelerate.utils import DistributedDataParallelKwargs

    out_dir = Path(out_dir)
    # find_unused_parameters: some models leave parts unused for some inputs (e.g. no proprio);
    # it only matters, and only costs, with several processes
    accelerator = Accelerator(
        cpu=not torch.cuda.is_available(), kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=True)]
    )
    if accelerator.is_main_process:
        out_dir.mkdir(parents=True, exist_ok=True)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    ema = copy.deepcopy(model).eval().requires_grad_(False) if config.ema_decay else None
    generator = torch.Generator().manual_seed(config.seed + 1000 * accelerator.process_index)
    step, history = 0, {"step": [], "loss": [], "seconds": []}

    state_path = out_dir / STATE_FILE
    if resume:
        check_no_legacy(out_dir)
    if resume and state_path.exists():
        state = load_train_state(state_path)
        # fields added since the state was written take their current values; only the total may change
        saved = {**asdict(config), **state.config, "steps": config.steps}
        if saved != asdict(config):
            changed = sorted(k for k in saved if saved[k] != asdict(config)[k])
            raise ValueError(
                f"{state_path} was written with a different training config ({changed} differ); pass a new "
                "output directory, or the same settings, to resume."
            )
        if len(state.generators) != accelerator.num_processes:
            raise ValueError(
                f"{state_path} was written by {len(state.generators)} process(es) but this run has "
                f"{accelerator.num_processes}: resume with the same number of processes, or pass a new output directory."
            )
        _load(model, state.model, state_path)
        optimizer.load_state_dict(state.optimizer)
        if ema is not None:
            if state.ema is None:
                raise ValueError(
                    f"{state_path} has no EMA weights but this config uses an EMA; pass a new output directory."
                )
            _load(ema, state.ema, state_path)
        generator.set_state(state.generators[accelerator.process_index])
        step, history = state.step, state.history

    history["start_step"] = step
    # the wrapped module's forward computes the loss: DDP then syncs gradients, and loss_fn sees the plain model
    wrapped, optimizer = accelerator.prepare(_LossModule(model, loss_fn), optimizer)
    if ema is not None:
        ema.to(accelerator.device)  # prepare moved the model; the EMA follows it
    bar = tqdm(total=config.steps, initial=step, desc=desc, disable=not progress or not accelerator.is_main_process)
    start, running = time.time(), []
    while step < config.steps:
        wrapped.train()
        batch = _to_device(sample_batch(generator), accelerator.device)
        for group in optimizer.param_groups:
            group["lr"] = _lr_at(step, config)
        loss = wrapped(batch)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"training loss became {loss.item()} at step {step}; lower --lr.")
        optimizer.zero_grad(set_to_none=True)
        accelerator.backward(loss)
        if config.grad_clip:
            accelerator.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()
        step += 1
        if ema is not None:
            _ema_update(ema, model, min(config.ema_decay, (1 + step) / (10 + step)))
        running.append(loss.item())
        if step % config.log_every == 0 or step == config.steps:
            history["step"].append(step)
            history["loss"].append(sum(running) / len(running))
            history["seconds"].append(time.time() - start)
            bar.set_postfix(loss=f"{history['loss'][-1]:.4f}")
            running = []
        bar.update(1)
        if step % config.checkpoint_every == 0 or step == config.steps:
            # every process's generator goes into the state (a collective: all processes take part)
            generators = _gather_generators(accelerator, generator)
            if accelerator.is_main_process:  # one writer for the artifact and the state
                save(ema if ema is not None else model, {"step": step, "history": history})
                save_train_state(
                    state_path,
                    TrainState(
                        model.state_dict(),
                        optimizer.state_dict(),
                        ema.state_dict() if ema is not None else None,
                        generators,
                        step,
                        history,
                        asdict(config),
                    ),
                )
            accelerator.wait_for_everyone()
    bar.close()
    return history


class _LossModule(torch.nn.Module):
    """``forward(batch) = loss_fn(model, batch)``: what Accelerate wraps, so DDP sees the loss computation."""

    def __init__(self, model: torch.nn.Module, loss_fn: Callable[[torch.nn.Module, Any], torch.Tensor]) -> None:
        super().__init__()
        self.model, self.loss_fn = model, loss_fn

    def forward(self, batch: Any) -> torch.Tensor:
        return self.loss_fn(self.model, batch)


def _gather_generators(accelerator, generator: torch.Generator) -> list[torch.Tensor]:
    state = generator.get_state()
    if accelerator.num_processes == 1:
        return [state]
    gathered = accelerator.gather(state[None].to(accelerator.device)).cpu()  # (processes, state bytes)
    return list(gathered)


def _load(module: torch.nn.Module, state: dict, path: Path) -> None:
    try:
        module.load_state_dict(state)
    except RuntimeError as error:
        raise ValueError(
            f"{path} does not fit this model ({str(error).splitlines()[0]}); pass a new output directory."
        ) from error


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
