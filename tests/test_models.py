"""load_model(dir): every shipped artifact comes back as the right model, by the kind its header records."""

import pytest
import torch

from dynaguide.baselines.classifier import OutcomeClassifier
from dynaguide.dynamics import EncodedDynamics, LatentDynamicsModel
from dynaguide.encoders import AutoencoderEncoder
from dynaguide.models import load_model
from dynaguide.policy import ReferencePolicy

TOY = "src/dynaguide/assets/touchcubes"


@pytest.mark.parametrize(
    "path, cls",
    [
        ("policy/model", ReferencePolicy),
        ("dynamics/model", LatentDynamicsModel),
        ("encoder", AutoencoderEncoder),
        ("classifier/model", OutcomeClassifier),
    ],
)
def test_each_artifact_kind_loads_as_its_model_in_eval_mode(path, cls):
    model = load_model(f"{TOY}/{path}")
    assert isinstance(model, cls) and not model.training


def test_a_dynamics_model_saved_with_its_encoder_loads_as_encoded_dynamics(tmp_path):
    from dynaguide.encoders import load_encoder

    EncodedDynamics(load_encoder(f"{TOY}/encoder"), load_model(f"{TOY}/dynamics/model")).save(tmp_path / "dyn")
    model = load_model(tmp_path / "dyn")
    assert isinstance(model, EncodedDynamics)
    assert torch.equal(next(model.model.parameters()), next(load_model(f"{TOY}/dynamics/model").parameters()))


def test_what_is_not_a_model_is_refused_by_name(tmp_path):
    with pytest.raises(FileNotFoundError, match="no model directory"):
        load_model(tmp_path / "missing")
    with pytest.raises(FileNotFoundError):
        load_model(tmp_path)  # an empty directory: no artifact header to read
