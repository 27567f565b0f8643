"""``load_model(dir)``: any model artifact this project writes, read back by the kind its header records.

policy            -> ReferencePolicy            (dynaguide.policy, the reference policy)
dynamics          -> LatentDynamicsModel        (dynaguide.dynamics)
encoder/<name>    -> the FrozenEncoder <name>   (dynaguide.encoders)
outcome_classifier-> OutcomeClassifier          (dynaguide.baselines.classifier, the toy's)
model/ + encoder/ -> EncodedDynamics            (a dynamics model saved with its encoder)
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from .artifact import read_meta


def load_model(directory: str | os.PathLike) -> Any:
    """The model saved in ``directory``, in eval mode; the error names what was found instead."""
    from .baselines.classifier import load_classifier
    from .dynamics import load_dynamics, load_dynamics_model
    from .encoders import load_encoder
    from .policy import load_policy

    directory = Path(directory)
    if (directory / "model").is_dir() and (directory / "encoder").is_dir():
        return load_dynamics(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"no model directory at '{directory}'.")
    if (directory / "config.json").is_file() and not (directory / "model.safetensors").is_file():
        return load_encoder(directory)  # a HuggingFace DINOv2 checkpoint directory
    kind = read_meta(directory).get("kind", "")
    loaders = {"policy": load_policy, "dynamics": load_dynamics_model, "outcome_classifier": load_classifier}
    if kind.startswith("encoder/"):
        return load_encoder(directory)
    if kind not in loaders:
        raise ValueError(f"'{directory}' holds a {kind!r} artifact; load_model reads {sorted(loaders)} and encoder/*.")
    return loaders[kind](directory)
