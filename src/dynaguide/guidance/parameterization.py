"""Conversions between a diffusion model's output types and ε, at a fixed noisy sample x_t.

With x_t = sqrt(ᾱ) x₀ + sqrt(1−ᾱ) ε (DDPM forward process) and v = sqrt(ᾱ) ε − sqrt(1−ᾱ) x₀
(Salimans & Ho, 2022), each parameterisation determines the others. Guidance is defined on ε
(Eq. 3), so the sampler converts the model output to ε, adds guidance, and converts back before the
unchanged scheduler step.
"""

from __future__ import annotations

import torch

PREDICTION_TYPES = ("epsilon", "sample", "v_prediction")


def check_prediction_type(prediction_type: str) -> None:
    if prediction_type not in PREDICTION_TYPES:
        raise ValueError(
            f"prediction_type {prediction_type!r} cannot be converted to ε for guidance; supported: {PREDICTION_TYPES}."
        )


def to_epsilon(output: torch.Tensor, x_t: torch.Tensor, alpha_bar: float, prediction_type: str) -> torch.Tensor:
    check_prediction_type(prediction_type)
    a, s = alpha_bar**0.5, (1 - alpha_bar) ** 0.5
    if prediction_type == "epsilon":
        return output
    if prediction_type == "sample":
        return (x_t - a * output) / s  # ε = (x_t − sqrt(ᾱ) x₀) / sqrt(1−ᾱ)
    return a * output + s * x_t  # ε = sqrt(ᾱ) v + sqrt(1−ᾱ) x_t


def from_epsilon(eps: torch.Tensor, x_t: torch.Tensor, alpha_bar: float, prediction_type: str) -> torch.Tensor:
    check_prediction_type(prediction_type)
    a, s = alpha_bar**0.5, (1 - alpha_bar) ** 0.5
    if prediction_type == "epsilon":
        return eps
    x0 = (x_t - s * eps) / a  # x₀ = (x_t − sqrt(1−ᾱ) ε) / sqrt(ᾱ)
    if prediction_type == "sample":
        return x0
    return a * eps - s * x0  # v = sqrt(ᾱ) ε − sqrt(1−ᾱ) x₀
