"""``PlayTableProcessVecEnv``: the play table's envs stepped in worker processes, in parallel.

A :class:`PlayTableVecEnv` steps its envs one after another in the caller's process; with a large
batch the MuJoCo steps and renders dominate a rollout of a cheap policy. This splits the batch over
``workers`` processes (spawned, each with its own model and GL context) that step their shares at the
same time; the caller sees the same VecEnv protocol and the same observations, env for env.

Spawned workers import the caller's main module: a script that builds one must keep its work under
``if __name__ == "__main__":`` (Python's rule for the spawn start method), or every worker reruns it.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Sequence

import numpy as np

from .config import BEHAVIOURS, PlayTableConfig
from .env import ACTION_DIM, check_action
from .vec_env import PlayTableVecEnv, check_seeds, check_targets


def _worker(conn, num_envs: int, config: PlayTableConfig) -> None:
    env = PlayTableVecEnv(num_envs, config)
    try:
        while True:
            command, payload = conn.recv()
            if command == "close":
                break
            try:
                if command == "reset":
                    result = env.reset(*payload)
                elif command == "step":
                    result = env.step(*payload)
                elif command == "set_targets":
                    result = env.set_targets(payload)
                else:  # an attribute: render / valid / first_behaviours
                    value = getattr(env, command)
                    result = value() if callable(value) else value
                conn.send(("ok", result))
            except Exception as error:  # any failure is re-raised in the caller's process
                conn.send(("error", error))
    finally:
        env.close()
        conn.close()


class PlayTableProcessVecEnv:
    """``num_envs`` play-table envs split over ``workers`` processes (``PlayTableVecEnv``'s arguments).

    Env ``i`` lives in the worker of its contiguous share; reset seeds and targets, actions and
    observations keep the batch order, so a rollout is the one a ``PlayTableVecEnv`` gives.
    """

    behaviours: tuple[str, ...] = BEHAVIOURS
    action_dim: int = ACTION_DIM
    reports_invalid: bool = True

    def __init__(
        self,
        num_envs: int,
        config: PlayTableConfig | None = None,
        targets: str | Sequence[str | None] | None = None,
        workers: int = 2,
    ):
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        self.num_envs = int(num_envs)
        self.config = config or PlayTableConfig()
        self.max_steps = self.config.max_steps
        self.shares = [s for s in np.array_split(np.arange(self.num_envs), min(workers, self.num_envs)) if len(s)]
        context = mp.get_context("spawn")  # a forked MuJoCo / GL state is not safe to reuse
        self._conns, self._procs = [], []
        for share in self.shares:
            parent, child = context.Pipe()
            proc = context.Process(target=_worker, args=(child, len(share), self.config), daemon=True)
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)
        if targets is not None:
            self.set_targets(targets)

    def _call(self, command: str, payloads: list | None = None) -> list:
        for i, conn in enumerate(self._conns):
            conn.send((command, None if payloads is None else payloads[i]))
        results = [conn.recv() for conn in self._conns]
        for status, value in results:
            if status == "error":
                raise value
        return [value for _, value in results]

    def _split(self, values: Sequence) -> list:
        return [[values[i] for i in share] for share in self.shares]

    def set_targets(self, targets: str | Sequence[str | None] | None) -> None:
        """As ``PlayTableVecEnv.set_targets``: one target for all, or one per env."""
        self._call("set_targets", self._split(check_targets(targets, self.num_envs)))

    def reset(self, seeds: Sequence[int], targets: str | Sequence[str | None] | None = None) -> dict[str, np.ndarray]:
        seeds = check_seeds(seeds, self.num_envs)
        if targets is not None:
            self.set_targets(targets)
        return _concat(self._call("reset", [(s, None) for s in self._split(seeds)]))

    def step(
        self, actions: np.ndarray, observe: bool = True
    ) -> tuple[dict[str, np.ndarray], np.ndarray, list[str | None]]:
        """As ``PlayTableVecEnv.step`` (``observe=False``: this step's images are not rendered)."""
        actions = check_action(actions, batch=self.num_envs)
        parts = self._call("step", [(actions[share], observe) for share in self.shares])
        obs = _concat([p[0] for p in parts])
        done = np.concatenate([p[1] for p in parts])
        behaviours = [b for p in parts for b in p[2]]
        return obs, done, behaviours

    def render(self) -> np.ndarray:
        return np.concatenate(self._call("render"))

    @property
    def valid(self) -> np.ndarray:
        return np.concatenate(self._call("valid"))

    @property
    def first_behaviours(self) -> list[str]:
        return [b for part in self._call("first_behaviours") for b in part]

    def close(self) -> None:
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
        self._conns, self._procs = [], []

    def __del__(self) -> None:
        if getattr(self, "_procs", None):
            self.close()


def _concat(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
