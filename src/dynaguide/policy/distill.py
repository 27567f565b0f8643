"""Guidance distillation: a copy of the base policy fine-tuned on its own steered rollouts.

DynaGuide pays at every chunk (M·K denoiser calls and as many dynamics-model gradients). For a goal
set fixed in advance, the behaviour it produces can be moved into the weights instead (beyond the
paper; a CS224R re-implementation reports keeping 78 % of the steered success):

    1. roll out the *steered* policy from seeded resets, recording every episode;
    2. keep the episodes whose first behaviour is a target (the steering's successes);
    3. fine-tune a copy of the base policy on them with its own denoising loss and normalisation.

The distilled policy is sampled like the base one — no dynamics model, no goal images, 1× cost — and
behaves steered only toward the goals it was distilled for. Both stages are resumable: the recorded
store is published atomically when complete, the fine-tuning checkpoints as any training does.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable, Sequence

from ..atomic import atomic_write_json
from ..data.store import EpisodeReader, EpisodeWriter, dataset_fingerprint
from ..eval import rollout
from ..eval.recording import RecordingVecEnv

RECORDED = "steered.hdf5"  # the kept episodes, in the episode store's layout
SUMMARY = "steered.json"  # what was recorded: rollouts, kept, the steered distribution
# fine-tuning of the copy: a tenth of a policy training's learning rate, a few thousand steps
FINE_TUNE = dict(steps=3000, batch_size=64, lr=1e-4, warmup_steps=100, checkpoint_every=500)


def record_steered(
    env: Any,
    steered: Any,
    seeds: Sequence[int],
    targets: Sequence[str],
    out_dir: str | Path,
    env_name: str,
    env_config: dict,
    progress: bool = True,
) -> dict:
    """Roll ``steered`` out once per seed in ``env`` and write the episodes whose first behaviour is one
    of ``targets`` to ``<out_dir>/steered.hdf5`` (skipped when it is there). Returns the summary."""
    out_dir = Path(out_dir)
    path, summary_path = out_dir / RECORDED, out_dir / SUMMARY
    if path.exists() and summary_path.exists():
        summary = json.loads(summary_path.read_text())
        if summary.get("targets") != list(targets) or summary.get("seeds") != [min(seeds), max(seeds)]:
            raise ValueError(
                f"'{out_dir}' holds rollouts recorded toward {summary.get('targets')} from seeds "
                f"{summary.get('seeds')}, not {list(targets)} from {[min(seeds), max(seeds)]}: pass another out directory."
            )
        return summary
    recorder = RecordingVecEnv(env)
    result = rollout(recorder, steered, list(seeds), progress=progress, compact=hasattr(steered, "keep_envs"))
    recorder.flush()
    seen: set[int] = set()
    kept = 0
    # an interrupted recording left its own partial store: the rollouts were all redone, so it starts afresh
    path.with_name(path.name + ".partial").unlink(missing_ok=True)
    with EpisodeWriter(path, env_name, {**env_config, "collection": {"steered": True}}) as writer:
        for episode in recorder.episodes:
            if episode.seed in seen:  # a filler env of a partial batch repeats a seed
                continue
            seen.add(episode.seed)
            if episode.label in targets:
                states = episode.obs.get("state")
                writer.add_episode(episode.actions, episode.obs, states, episode.label, episode.label)
                kept += 1
    if kept == 0:
        raise ValueError(
            f"none of the {len(seeds)} steered rollouts reached {list(targets)}: nothing to distil. "
            "Check the steering first (its success on validation resets)."
        )
    summary = {
        "targets": list(targets),
        "rollouts": len(seeds),
        "kept": kept,
        "seeds": [min(seeds), max(seeds)],
        "steered": result.fractions(),
    }
    atomic_write_json(summary_path, summary)
    return summary


def distill_policy(
    base: Any,
    windows_of: Callable[[EpisodeReader], Any],
    window_transform: Callable | None,
    train_config: Any,
    out_dir: str | Path,
    progress: bool = True,
) -> Any:
    """Fine-tune a copy of ``base`` on the windows of ``<out_dir>/steered.hdf5`` (``windows_of(reader)``,
    mapped by ``window_transform`` as the base policy's own training data was) into ``<out_dir>/policy``."""
    from .training import train_policy

    out_dir = Path(out_dir)
    path = out_dir / RECORDED
    return train_policy(
        base.config,
        windows_of(EpisodeReader(path)),
        train_config,
        out_dir / "policy",
        window_transform=window_transform,
        data_fingerprint=dataset_fingerprint(path),
        progress=progress,
        extra={"distilled_from": "steered rollouts", "kept_episodes": len(EpisodeReader(path))},
        init=base,
    )
