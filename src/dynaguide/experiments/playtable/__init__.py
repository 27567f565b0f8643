"""The play-table experiments: a pixel-observing base policy on cached encoder features, a latent
dynamics model and DynaGuide steering on the CALVIN-like MuJoCo desk (``dynaguide.envs.playtable``).

    config.py       PlayTablePipelineConfig: every size of the pipeline, saved with its artifacts
    pipeline.py     collect -> encoder -> feature cache -> base policy -> dynamics -> goal images
    diagnostics.py  per-behaviour dynamics checks and goal retrieval (confusion matrix)
    runs.py         base / DynaGuide / baseline runs, batched evaluation on seeded resets
    commands.py     the `dynaguide playtable-*` commands
    paper.py        the paper's experiments (`dynaguide experiment expN`): validation, evaluation, report
"""

from .config import PlayTablePipelineConfig
from .pipeline import PlayTableModels, run_pipeline

__all__ = ["PlayTablePipelineConfig", "PlayTableModels", "run_pipeline"]
