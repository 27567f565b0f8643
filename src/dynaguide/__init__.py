"""dynaguide: steer pretrained diffusion policies at inference time with a latent dynamics model."""

__version__ = "0.1.0"
