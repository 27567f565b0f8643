"""Scripted play data into the episode store (``dynaguide.data.store``).

Episodes: one scripted behaviour per episode, reset with that behaviour as the target (so it is
possible), recorded until the script has released and retreated. Behaviours are balanced unless
given another share: under-represented (the paper's Exp 5: the base policy sees only a percentage
of switch_on demos) or over-represented (more lift demos than demos of each articulated part).
Each episode stores its ``commanded`` behaviour and the ``detected`` first behaviour.

Streams: continuous multi-behaviour play without resets, stored raw (one stream per store entry,
labels joined by "+") and cut by ``segment_stream`` into a second store of labelled segments.

Seeds: episode i of a collection with seed s uses ``episode_seed(s, i)`` for its reset and script,
so a collection is reproducible and ``resume`` continues exactly where it stopped. Held-out seeds
(guidance conditions) use ``HELD_OUT_SEED_OFFSET`` and never collide with collection seeds.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from .config import BEHAVIOUR_SHARE_KEY, BEHAVIOUR_SHARE_OLD_KEY, BEHAVIOURS, PlayTableConfig
from .env import PlayTableEnv
from .experts import ExpertConfig, run_expert
from .streams import SegmenterConfig, run_stream, segment_stream

ENV_NAME = "playtable"
HELD_OUT_SEED_OFFSET = 1 << 40


def episode_seed(seed: int, index: int) -> int:
    return int(seed) * 1_000_003 + int(index)


def parse_behaviour_share(spec: str | None) -> dict[str, float]:
    """ "switch_on=10" -> {"switch_on": 10.0} (percent of the share every other behaviour gets)."""
    if not spec:
        return {}
    result = {}
    for item in spec.split(","):
        name, sep, pct = item.partition("=")
        if not sep:
            raise ValueError(f"--behaviour-share expects BEHAVIOUR=PCT (e.g. switch_on=10), got {item!r}")
        name = name.strip()
        if name not in BEHAVIOURS:
            raise ValueError(f"--behaviour-share: unknown behaviour {name!r}; expected one of {BEHAVIOURS}")
        try:
            value = float(pct)
        except ValueError as exc:
            raise ValueError(f"--behaviour-share: {pct!r} is not a percentage") from exc
        if not 0 <= value <= 1000:
            raise ValueError(f"--behaviour-share: percentage must be in [0, 1000], got {value}")
        result[name] = value
    return result


def behaviour_schedule(num_episodes: int, seed: int, behaviour_share: dict[str, float] | None = None) -> list[str]:
    """Commanded behaviour of each episode.

    Episodes come in rounds; each round holds every behaviour once, in a seeded random order,
    except that a behaviour given p % of the common share joins round r floor((r+1) p / 100) -
    floor(r p / 100) times: below 100 in p % of the rounds (Exp 5's under-represented behaviour),
    above 100 more than once per round (p = 300: three times). The schedule is therefore balanced
    to within one round and prefix-stable: the first n episodes are the same whatever the total,
    which is what lets ``resume`` extend a collection.
    """
    if num_episodes < 0:
        raise ValueError(f"num_episodes must be >= 0, got {num_episodes}")
    behaviour_share = behaviour_share or {}
    if all(behaviour_share.get(b, 100.0) <= 0 for b in BEHAVIOURS):
        raise ValueError("every behaviour has a share of 0%; nothing to collect")
    schedule: list[str] = []
    r = 0
    while len(schedule) < num_episodes:
        members = []
        for b in BEHAVIOURS:
            p = behaviour_share.get(b, 100.0)
            members += [b] * int(np.floor((r + 1) * p / 100.0 + 1e-9) - np.floor(r * p / 100.0 + 1e-9))
        np.random.default_rng([int(seed), r]).shuffle(members)
        schedule += members
        r += 1
    return schedule[:num_episodes]


def record_demo(env: PlayTableEnv, behaviour: str, seed: int, expert: ExpertConfig | None = None) -> dict:
    """Reset for ``behaviour`` with ``seed`` and record one scripted demonstration."""
    env.reset(seed=seed, options={"target": behaviour})
    return run_expert(env, behaviour, np.random.default_rng([seed, 1]), record=True, config=expert)


def _env_config_dict(config: PlayTableConfig, extra: dict) -> dict:
    return {**dataclasses.asdict(config), **extra}


def collect_episodes(
    out: str | Path,
    num_episodes: int,
    seed: int = 0,
    config: PlayTableConfig | None = None,
    behaviour_share: dict[str, float] | None = None,
    resume: bool = False,
    progress: bool = True,
    expert: ExpertConfig | None = None,
) -> dict:
    """Write ``num_episodes`` scripted single-behaviour episodes to ``out``; returns a summary.

    ``expert``: the scripted experts' settings (None: the defaults, and nothing about them is recorded, so
    a default collection's file stays what it always was)."""
    from dynaguide.data.store import EpisodeReader, EpisodeWriter

    config = config or PlayTableConfig()
    schedule = behaviour_schedule(num_episodes, seed, behaviour_share)
    env = PlayTableEnv(config)
    share_key = BEHAVIOUR_SHARE_KEY
    if resume and Path(out).exists() and BEHAVIOUR_SHARE_OLD_KEY in EpisodeReader(out).env_config:
        share_key = BEHAVIOUR_SHARE_OLD_KEY  # resuming a collection begun under the old name: keep its key
    extra = {"kind": "episodes", "seed": seed, share_key: behaviour_share or {}}
    if expert is not None:
        extra["expert"] = dataclasses.asdict(expert)
    env_config = _env_config_dict(config, extra)
    matched = 0
    with EpisodeWriter(out, ENV_NAME, env_config, resume=resume) as writer:
        start = len(writer)
        iterator = range(start, num_episodes)
        if progress:
            from tqdm import tqdm

            iterator = tqdm(iterator, total=num_episodes, initial=start, desc="playtable episodes")
        for i in iterator:
            demo = record_demo(env, schedule[i], episode_seed(seed, i), expert)
            matched += demo["detected"] == schedule[i]
            writer.add_episode(demo["actions"], demo["obs"], demo["states"], schedule[i], demo["detected"])
    env.close()
    counts = {b: schedule.count(b) for b in BEHAVIOURS}
    return {
        "path": str(out),
        "episodes": num_episodes,
        "written_now": num_episodes - start,
        "matched_now": matched,
        "commanded_counts": counts,
    }


def collect_streams(
    out: str | Path,
    num_streams: int,
    behaviours_per_stream: int = 6,
    seed: int = 0,
    config: PlayTableConfig | None = None,
    segmenter: SegmenterConfig | None = None,
    resume: bool = False,
    progress: bool = True,
) -> dict:
    """Record continuous streams to ``<out>`` and their segments to ``<out stem>_segments<suffix>``."""
    from dynaguide.data.store import EpisodeWriter

    config = config or PlayTableConfig()
    out = Path(out)
    seg_path = out.with_name(f"{out.stem}_segments{out.suffix}")
    env = PlayTableEnv(config)
    extra = {"kind": "streams", "seed": seed, "behaviours_per_stream": behaviours_per_stream}
    summary = {"streams": str(out), "segments": str(seg_path), "num_segments_now": 0, "segment_labels_now": {}}
    with (
        EpisodeWriter(out, ENV_NAME, _env_config_dict(config, extra), resume=resume) as streams,
        EpisodeWriter(
            seg_path, ENV_NAME, _env_config_dict(config, {**extra, "kind": "segments"}), resume=resume
        ) as segments,
    ):
        start = len(streams)
        iterator = range(start, num_streams)
        if progress:
            from tqdm import tqdm

            iterator = tqdm(iterator, total=num_streams, initial=start, desc="playtable streams")
        for i in iterator:
            s = episode_seed(seed, i) + (1 << 30)  # disjoint from episode seeds of the same collection
            env.reset(seed=s)
            stream = run_stream(env, np.random.default_rng([s, 2]), behaviours_per_stream)
            commanded = [b for _, b in stream["commanded"]]
            cuts = segment_stream(stream["obs"]["state"], segmenter)
            streams.add_episode(
                stream["actions"], stream["obs"], stream["states"], "+".join(commanded), "+".join(c.label for c in cuts)
            )
            starts = [t for t, _ in stream["commanded"]]
            for cut in cuts:
                # commanded = the script running at the segment's event (its last step before end)
                script = commanded[max(0, np.searchsorted(starts, cut.end, side="right") - 1)]
                sl = slice(cut.start, cut.end + 1)
                segments.add_episode(
                    stream["actions"][sl],
                    {k: v[sl] for k, v in stream["obs"].items()},
                    stream["states"][sl],
                    script if cut.label != "none" else "none",
                    cut.label,
                )
                summary["num_segments_now"] += 1
                summary["segment_labels_now"][cut.label] = summary["segment_labels_now"].get(cut.label, 0) + 1
    env.close()
    return summary
