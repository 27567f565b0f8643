"""Evaluation harness shared by every environment: batched rollouts through any chunk policy,
first-behaviour labels, distributions with standard errors, results.json, plots and videos.

Talks to environments and policies only through the ``VecEnv`` / ``ChunkPolicy`` protocols of
``docs/interfaces.md``; imports no model code.
"""

from .report import (
    add_commands,
    bar_plot,
    grouped_bars,
    markdown_table,
    pivot_plot,
    pivot_table,
    stacked_distribution,
    success_stderr,
)
from .results import ResultsFile, make_row, rollout_row
from .rollout import ChunkPolicy, EpisodeStart, RolloutResult, RolloutVideo, VecEnv, rollout
from .stats import NO_BEHAVIOUR, binomial_stderr, mean_sd, summarize
from .video import save_rollout_gif, tile_rollouts, write_gif

__all__ = [
    "NO_BEHAVIOUR",
    "ChunkPolicy",
    "EpisodeStart",
    "ResultsFile",
    "RolloutResult",
    "RolloutVideo",
    "VecEnv",
    "add_commands",
    "bar_plot",
    "binomial_stderr",
    "make_row",
    "mean_sd",
    "rollout_row",
    "grouped_bars",
    "stacked_distribution",
    "markdown_table",
    "pivot_plot",
    "pivot_table",
    "success_stderr",
    "rollout",
    "save_rollout_gif",
    "summarize",
    "tile_rollouts",
    "write_gif",
]
