"""Configuration of the reference diffusion policy (Chi et al.-style conditional 1-D UNet over chunks)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class PolicyConfig:
    """The reference policy our experiments steer. Defaults follow the paper's CALVIN policy.

    Args:
        action_dim: size of one action.
        horizon: actions per predicted chunk (paper 16). A multiple of 2**(len(down_dims) - 1).
        n_obs_steps: observation history length (paper 2).
        n_action_steps: actions executed before replanning (paper 14).
        image_keys: observation keys holding RGB images (uint8 HWC at the env boundary).
        image_size: side of the (square) images the encoder sees.
        lowdim_keys / lowdim_dims: observation keys holding vectors, and their sizes.
        feature_keys / feature_dims: observation keys holding precomputed frozen-encoder features of an
            image (e.g. cached autoencoder latents, flattened), and their sizes. Each is standardised
            with training statistics and projected per frame to ``image_feature_dim`` by a learned
            linear layer + LayerNorm (the same output head as the CNN image encoder), so a policy on
            cached features trains at low-dimensional cost.
        feature_channels / feature_keypoints: opt-in spatial head on cached features. With
            ``feature_keypoints = K > 0``, each feature vector is read as a square grid of tokens of
            ``feature_channels`` values each (token-major, as the encoders flatten them), and two 3×3
            convolutions to K channels + a spatial softmax (the CNN encoder's head) add the expected
            (x, y) of each channel, linearly projected, to the linear projection before its LayerNorm:
            where something is (a block to grasp) becomes a coordinate instead of a pattern spread
            over many inputs of a linear map. 0 (default) builds exactly the linear projection.
        image_channels: widths of the small GroupNorm CNN, one per stride-2 stage.
        image_feature_dim: image embedding size per frame.
        down_dims: UNet widths per resolution level (Chi et al. use 256/512/1024; 64/128/256 ≈ 5 M params).
        kernel_size / n_groups: UNet convolution kernel and GroupNorm groups.
        diffusion_step_embed_dim: sinusoidal timestep embedding size.
        num_train_timesteps / num_inference_steps / beta_schedule / clip_sample / prediction_type:
            the diffusers DDIM scheduler (paper: 100 / 10 / squaredcos_cap_v2 / True / epsilon).
        goal_key / goal_dim / goal_embed_dim / goal_dropout: opt-in goal conditioning (the GC and CFG
            baselines, ``dynaguide.baselines``). ``goal_key`` names a batch entry holding one goal
            feature vector ``(B, goal_dim)`` per sample (no history axis), e.g. the encoded final frame
            of the segment. It is standardised, projected to ``goal_embed_dim`` (Linear + LayerNorm)
            and appended to the conditioning; a learned null embedding replaces it when the goal is
            ``None`` and, during training, for a random fraction ``goal_dropout`` of the batch (so one
            network is both the conditional and the unconditional model of classifier-free guidance).
            With ``goal_key=None`` (default) the policy builds exactly the modules it always did.
    """

    action_dim: int = 2
    horizon: int = 16
    n_obs_steps: int = 2
    n_action_steps: int = 14
    image_keys: tuple[str, ...] = ("image",)
    image_size: int = 64
    lowdim_keys: tuple[str, ...] = ()
    lowdim_dims: tuple[int, ...] = ()
    feature_keys: tuple[str, ...] = ()
    feature_dims: tuple[int, ...] = ()
    feature_channels: int = 0
    feature_keypoints: int = 0
    image_channels: tuple[int, ...] = (32, 64, 128, 256)
    image_feature_dim: int = 128
    down_dims: tuple[int, ...] = (64, 128, 256)
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 128
    num_train_timesteps: int = 100
    num_inference_steps: int = 10
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: bool = True
    prediction_type: str = "epsilon"
    scheduler: str = "ddim"
    goal_key: str | None = None
    goal_dim: int = 0
    goal_embed_dim: int = 64
    goal_dropout: float = 0.1

    def __post_init__(self) -> None:
        if len(self.lowdim_keys) != len(self.lowdim_dims):
            raise ValueError("lowdim_keys and lowdim_dims must have the same length (one size per key).")
        if len(self.feature_keys) != len(self.feature_dims):
            raise ValueError("feature_keys and feature_dims must have the same length (one size per key).")
        self._check_feature_grid()
        if not self.image_keys and not self.lowdim_keys and not self.feature_keys:
            raise ValueError("the policy needs at least one observation key (image_keys, lowdim_keys or feature_keys).")
        if self.horizon % (2 ** (len(self.down_dims) - 1)):
            raise ValueError(
                f"horizon={self.horizon} must be a multiple of {2 ** (len(self.down_dims) - 1)} "
                f"for a UNet with {len(self.down_dims)} levels."
            )
        if not 1 <= self.n_action_steps <= self.horizon:
            raise ValueError(f"n_action_steps must be in [1, horizon={self.horizon}], got {self.n_action_steps}.")
        if self.scheduler not in ("ddim", "ddpm"):
            raise ValueError(f"scheduler must be 'ddim' or 'ddpm', got {self.scheduler!r}.")
        self._check_goal()

    def _check_feature_grid(self) -> None:
        if not self.feature_keypoints:
            return
        if self.feature_keypoints < 0 or self.feature_channels < 1:
            raise ValueError(
                f"feature_keypoints={self.feature_keypoints} needs feature_channels >= 1 (the values per token "
                f"of the cached features, e.g. the autoencoder's latent channels), got {self.feature_channels}."
            )
        for key, dim in zip(self.feature_keys, self.feature_dims):
            tokens = dim // self.feature_channels
            side = round(tokens**0.5)
            if dim % self.feature_channels or side * side != tokens:
                raise ValueError(
                    f"feature {key!r} has {dim} values, which is not a square grid of tokens of "
                    f"feature_channels={self.feature_channels} values each; set feature_channels to the "
                    "encoder's values per token, or feature_keypoints=0."
                )

    def _check_goal(self) -> None:
        if self.goal_key is None:
            if self.goal_dim:
                raise ValueError(
                    f"goal_dim={self.goal_dim} was given without goal_key: set goal_key (the batch entry "
                    "holding the goal feature) to condition on goals, or leave goal_dim at 0."
                )
            return
        if not isinstance(self.goal_key, str) or not self.goal_key:
            raise ValueError(f"goal_key must be a non-empty string or None, got {self.goal_key!r}.")
        if self.goal_key in self.image_keys + self.lowdim_keys + self.feature_keys:
            raise ValueError(
                f"goal_key {self.goal_key!r} is also an observation key; give the goal its own key (e.g. 'goal')."
            )
        for name in ("goal_dim", "goal_embed_dim"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"with goal_key set, {name} must be an integer >= 1, got {value!r}.")
        p = self.goal_dropout
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0 <= p < 1:
            raise ValueError(f"goal_dropout must be a probability in [0, 1) (CFG: 0.1-0.2), got {p!r}.")

    @property
    def cond_dim(self) -> int:
        per_frame = (len(self.image_keys) + len(self.feature_keys)) * self.image_feature_dim + sum(self.lowdim_dims)
        return per_frame * self.n_obs_steps + (self.goal_embed_dim if self.goal_key is not None else 0)
