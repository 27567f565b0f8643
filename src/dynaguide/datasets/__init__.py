"""Reading other people's demonstration datasets into dynamics-model training windows.

Every reader streams the dataset's frames once, in order, to a sink (``train-dynamics`` encodes
them with the frozen encoder as they arrive, so only tokens are kept), and returns
:class:`~dynaguide.datasets.windows.Windows`: for every frame t, the executed action chunk
``a_{t:t+H}`` in the dataset's own (raw) units, the target frame ``t+H``, the proprio state at
``t`` and where ``t`` lies in its episode. Indices past an episode's end are clamped into it (the
last action and frame repeat), which is LeRobot's own rule.

- :mod:`.lerobot` — a LeRobotDataset (v3) directory or a repo id in the local cache, read with
  LeRobot itself (its image and video decoding, its ``delta_timestamps`` windowing).
- :mod:`.robomimic` — a robomimic ``.hdf5`` file, one split of it with ``--filter-key`` (``mask/<key>``).
- :mod:`.replay_buffer` — a Diffusion Policy ``.zarr`` replay buffer (``data/*``, ``meta/episode_ends``;
  the ``zarr`` extra).
- :mod:`.lerobot_policy` — what training needs from a LeRobot policy directory: window sizes, the
  action normalisation statistics, the noise schedule.
- :mod:`.commands` — ``dynaguide train-dynamics`` (and registers ``dynaguide lerobot-eval``).
"""
