"""Small LeRobot datasets and policies that the LeRobot tests build offline (no hub, no downloads).

A point agent on a plane: ``state`` is its position, ``action`` its velocity command, the camera
shows it as a bright square on a dark 32 px image. Episodes move towards a random corner, so where
the square ends up depends on the actions: a dynamics model can learn that.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from dynaguide.adapters.lerobot_compat import lerobot_importing

SIZE, FPS, STEP = 32, 10, 0.15
IMAGE_KEY, STATE_KEY = "observation.image", "observation.state"


def render(position: np.ndarray) -> np.ndarray:
    """uint8 (SIZE, SIZE, 3): a 6 px square centred at ``position`` in [-1, 1]^2."""
    image = np.full((SIZE, SIZE, 3), 20, dtype=np.uint8)
    cx, cy = ((position + 1) / 2 * (SIZE - 7)).round().astype(int) + 3
    image[cy - 3 : cy + 3, cx - 3 : cx + 3] = (230, 200, 60)
    return image


def episodes(count: int = 4, length: int = 16, seed: int = 0) -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        position = rng.uniform(-0.3, 0.3, 2)
        goal = rng.choice([-0.9, 0.9], 2)
        states, actions, images = [], [], []
        for _ in range(length):
            action = np.clip((goal - position) / STEP + rng.normal(0, 0.3, 2), -1, 1)
            states.append(position.copy())
            actions.append(action)
            images.append(render(position))
            position = np.clip(position + STEP * action, -1, 1)
        out.append(
            {
                "state": np.asarray(states, np.float32),
                "action": np.asarray(actions, np.float32) * 2.0,
                "image": np.stack(images),
            }
        )  # actions ×2: raw units differ from the normalised ones
    return out


def create_dataset(root: Path, storage: str = "image", repo_id: str | None = None, **kwargs) -> Path:
    """A LeRobotDataset v3 made with ``LeRobotDataset.create`` (``storage``: "image" or "video")."""
    with lerobot_importing():
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        IMAGE_KEY: {"dtype": storage, "shape": (SIZE, SIZE, 3), "names": ["height", "width", "channels"]},
        STATE_KEY: {"dtype": "float32", "shape": (2,), "names": ["x", "y"]},
        "action": {"dtype": "float32", "shape": (2,), "names": ["vx", "vy"]},
    }
    dataset = LeRobotDataset.create(
        repo_id or f"test/points_{storage}", fps=FPS, features=features, root=root, use_videos=storage == "video"
    )
    for episode in episodes(**kwargs):
        for state, action, image in zip(episode["state"], episode["action"], episode["image"]):
            dataset.add_frame({IMAGE_KEY: image, STATE_KEY: state, "action": action, "task": "reach a corner"})
        dataset.save_episode()
    dataset.finalize()
    return Path(root)


def make_policy(dataset_root: Path, out: Path | None = None, seed: int = 0, **overrides):
    """A small DiffusionPolicy for the dataset, with its pre/post-processors (the dataset's stats), saved
    to ``out`` as lerobot-train saves a checkpoint when ``out`` is given. Returns (policy, pre, post)."""
    with lerobot_importing():
        from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
        from lerobot.datasets.utils import dataset_to_policy_features
        from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
        from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
        from lerobot.policies.factory import make_pre_post_processors

    meta = LeRobotDatasetMetadata("local/points", root=dataset_root)
    features = dataset_to_policy_features(meta.features)
    settings = dict(
        n_obs_steps=2,
        horizon=8,
        n_action_steps=4,
        down_dims=(16, 32),
        kernel_size=3,
        n_groups=4,
        diffusion_step_embed_dim=16,
        spatial_softmax_num_keypoints=4,
        noise_scheduler_type="DDIM",
        num_inference_steps=5,
        device="cpu",
    )
    settings.update(overrides)
    torch.manual_seed(seed)
    config = DiffusionConfig(
        input_features={k: v for k, v in features.items() if k != "action"},
        output_features={"action": features["action"]},
        **settings,
    )
    policy = DiffusionPolicy(config).eval()
    pre, post = make_pre_post_processors(config, dataset_stats=meta.stats)
    if out is not None:
        for thing in (policy, pre, post):
            thing.save_pretrained(out)
    return policy, pre, post


def make_encoder(out: Path) -> Path:
    """An (untrained, seeded) convolutional autoencoder encoder artifact: 16 tokens × 8 for 32 px images."""
    from dynaguide.encoders import build_encoder

    build_encoder("autoencoder", image_size=SIZE, downsample=8).save(out)
    return out
