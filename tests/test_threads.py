"""The torch thread default backs off when other jobs hold the cores."""

import os

import torch

from dynaguide import threads


def test_an_explicit_count_is_kept_and_zero_takes_the_cores_the_load_leaves(monkeypatch):
    before = torch.get_num_threads()
    try:
        assert threads.set_threads(1) == 1 and torch.get_num_threads() == 1
        monkeypatch.setattr(os, "cpu_count", lambda: 4)
        monkeypatch.setattr(os, "getloadavg", lambda: (0.2, 0.0, 0.0))
        assert threads.free_cores() == 4  # idle: every core, torch's own default
        monkeypatch.setattr(os, "getloadavg", lambda: (2.6, 0.0, 0.0))
        assert threads.free_cores() == 1  # round(4 - 2.6) = 1
        monkeypatch.setattr(os, "getloadavg", lambda: (9.0, 0.0, 0.0))
        assert threads.set_threads(0) == 1 and torch.get_num_threads() == 1  # never below one
    finally:
        torch.set_num_threads(before)
