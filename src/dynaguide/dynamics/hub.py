"""The Hugging Face Hub format of a dynamics model: what is in the repo, where it is found, its card.

A saved model (``EncodedDynamics.save_pretrained(dir)``, ``dynaguide train-dynamics --out dir``,
or a Hub repo) is a directory::

    config.json   {"dynaguide": "encoded-dynamics", "format": 1, "model": "model", "encoder": "encoder"}
    model/        the dynamics artifact (model.safetensors + config.json; training info in its header)
    encoder/      the frozen encoder's artifact (or a DINOv2 directory)
    README.md     the model card: training data, encoder, action space, diagnostics

Everything is safetensors + JSON: nothing is unpickled when a repo is loaded. A name that is not a
directory is a Hub repo id, resolved with ``huggingface_hub.snapshot_download`` (the local cache
first: ``local_files_only`` defaults to True when ``HF_HUB_OFFLINE`` is set, and a repo already in
the cache is used without the network).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from ..atomic import atomic_write_bytes

DESCRIPTOR = "config.json"
CARD = "README.md"
CARD_MARKER = "<!-- written by dynaguide: edits to this file are kept, the next save_pretrained leaves it alone -->"
FORMAT = {"dynaguide": "encoded-dynamics", "format": 1, "model": "model", "encoder": "encoder"}
CARD_TAGS = ["dynaguide", "robotics", "diffusion-policy-guidance", "latent-dynamics"]


def resolve_pretrained(
    name_or_path: str | os.PathLike,
    *,
    revision: str | None = None,
    cache_dir: str | os.PathLike | None = None,
    local_files_only: bool | None = None,
    token: str | bool | None = None,
    force_download: bool = False,
) -> Path:
    """A local directory as is; otherwise the snapshot directory of the Hub repo ``name_or_path``."""
    path = Path(name_or_path).expanduser()
    if path.is_dir():
        return path
    name = str(name_or_path)
    if path.exists() or name.count("/") != 1 or name.startswith((".", "/")):
        raise FileNotFoundError(
            f"No dynamics model at '{name}': pass the directory `dynaguide train-dynamics --out` (or "
            "save_pretrained) wrote, or a Hub repo id such as 'user/repo'."
        )
    from huggingface_hub import constants, snapshot_download
    from huggingface_hub.errors import HFValidationError, HfHubHTTPError, LocalEntryNotFoundError

    if local_files_only is None:
        local_files_only = bool(constants.HF_HUB_OFFLINE)
    try:
        return Path(
            snapshot_download(
                name,
                revision=revision,
                cache_dir=cache_dir,
                local_files_only=local_files_only,
                token=token,
                force_download=force_download,
            )
        )
    except (LocalEntryNotFoundError, HfHubHTTPError, HFValidationError) as error:
        raise FileNotFoundError(
            f"'{name}' is neither a directory nor a Hub repo in the local cache"
            f"{'' if cache_dir is None else f' ({cache_dir})'}, and it could not be downloaded ({error}); "
            "download it while online (`hf download " + name + "`) or pass its directory."
        ) from error


def read_descriptor(directory: Path) -> dict[str, Any]:
    """The root ``config.json``; a directory without one is the layout ``EncodedDynamics.save`` wrote."""
    path = directory / DESCRIPTOR
    if not path.is_file():
        return dict(FORMAT)
    try:
        descriptor = json.loads(path.read_bytes())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"'{path}' is not valid JSON ({error}); re-save the model with save_pretrained.") from error
    if not isinstance(descriptor, dict) or descriptor.get("dynaguide") != FORMAT["dynaguide"]:
        raise ValueError(
            f'\'{path}\' does not describe a dynaguide dynamics model (expected "dynaguide": "encoded-dynamics"); '
            "pass a directory written by save_pretrained or train-dynamics."
        )
    return descriptor


def write_descriptor(directory: Path) -> None:
    atomic_write_bytes(directory / DESCRIPTOR, (json.dumps(FORMAT, indent=2) + "\n").encode())


def write_card(directory: Path, info: dict[str, Any], config: dict[str, Any], encoder: dict[str, Any]) -> bool:
    """Write README.md unless a README.md that dynaguide did not write is there; returns whether it wrote."""
    path = directory / CARD
    if path.is_file() and CARD_MARKER not in path.read_text(encoding="utf-8", errors="replace"):
        return False
    atomic_write_bytes(path, render_card(info, config, encoder).encode())
    return True


def render_card(info: dict[str, Any], config: dict[str, Any], encoder: dict[str, Any]) -> str:
    """The model card: YAML metadata (huggingface_hub.ModelCardData) + what the model was trained on and how well."""
    from huggingface_hub import ModelCardData

    dataset = info.get("dataset") or {}
    repo = dataset.get("repo_id")
    data = ModelCardData(
        library_name="dynaguide",
        tags=list(CARD_TAGS),
        datasets=[repo] if repo and not str(repo).startswith("local/") else None,
    )
    lines = [
        "---",
        data.to_yaml(),
        "---",
        CARD_MARKER,
        "",
        "# DynaGuide latent dynamics model",
        "",
        "A latent dynamics model h(φ(o_t), proprio_t, a_{t:t+H}) → φ(o_{t+H}) for steering a diffusion "
        "policy with DynaGuide (Du & Song 2025), saved by the `dynaguide` library in safetensors + JSON "
        "(nothing pickled).",
        "",
        "```python",
        "from dynaguide.dynamics import EncodedDynamics",
        'model = EncodedDynamics.from_pretrained("<this repo id, or the directory holding this card>")',
        "```",
        "",
        "## Training data",
        "",
    ]
    if dataset:
        lines += [f"- {k.replace('_', ' ')}: `{v}`" for k, v in dataset.items() if v is not None]
    else:
        lines += ["- not recorded (the model was not trained by `dynaguide train-dynamics`)"]
    if info.get("data_fingerprint"):
        lines += [f"- data fingerprint: `{info['data_fingerprint']}`"]
    lines += ["", "## Action space", ""]
    space = info.get("action_space")
    if space:
        normalization = info.get("action_normalization") or {}
        lines += [
            f"- chunks are in the policy's **{space}** action space"
            + (f" ({normalization.get('mode')} with the policy's statistics)" if normalization else ""),
            f"- chunk: {config.get('horizon')} steps × {config.get('action_dim')} action dims "
            f"({info.get('window', 'executed')} window); target: {config.get('target')} steps ahead",
        ]
        policy = info.get("policy") or {}
        if policy:
            lines += [
                f"- policy: `{policy.get('path')}` ({policy.get('type')}, n_obs_steps {policy.get('n_obs_steps')}, "
                f"horizon {policy.get('horizon')}, n_action_steps {policy.get('n_action_steps')})"
            ]
    else:
        lines += ["- not recorded"]
    lines += [
        "",
        "## Encoder",
        "",
        f"- kind: `{encoder.get('kind')}`, latent {encoder.get('latent_shape')} (tokens × dim)",
        "",
        "## Model",
        "",
        f"- architecture `{config.get('architecture')}`, d_model {config.get('d_model')}, "
        f"{config.get('num_layers')} layers, {config.get('num_heads')} heads, proprio {config.get('proprio_dim')} dims",
    ]
    train = info.get("training") or {}
    if train:
        lines += [
            f"- trained {train.get('steps')} steps, batch {train.get('batch_size')}, lr {train.get('lr')}; "
            f"final loss {_fmt(info.get('final_loss'))}"
        ]
    lines += ["", "## Diagnostics", ""]
    diag = info.get("diagnostics") or {}
    if diag:
        sens = diag.get("action_sensitivity") or {}
        lines += [
            f"Measured on {diag.get('split', '?')} windows ({diag.get('windows', '?')}).",
            "",
            f"- action sensitivity: error with the real chunk {_fmt(sens.get('real_error'))}, with another "
            f"window's chunk {_fmt(sens.get('shuffled_error'))}, ratio **{_fmt(sens.get('ratio'))}** "
            "(≈ 1: the model ignores actions and cannot steer)",
            "",
            "| progress | windows | error |",
            "|---|---|---|",
        ]
        lines += [
            f"| {r['progress_from']:.1f}–{r['progress_to']:.1f} | {r['n']} | {_fmt(r['error'])} |"
            for r in diag.get("error_by_progress", [])
        ]
    else:
        lines += ["- none recorded"]
    return "\n".join(lines) + "\n"


def _fmt(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, (int, float)) else str(value)
