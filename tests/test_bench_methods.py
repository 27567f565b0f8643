"""`dynaguide bench --methods`: every method's chunk through its ChunkPolicy, timed beside the base chunk."""

from dynaguide.bench import BENCH_METHODS, bench_methods, format_methods
from dynaguide.cli import main


def test_every_method_is_timed_as_a_ratio_to_the_base_chunk(capsys):
    r = bench_methods(BENCH_METHODS, batch_sizes=(2,), repeats=1)
    assert r["base_b2_ratio"] == 1.0
    for m in BENCH_METHODS:
        assert r[f"{m}_b2"] > 0 and r[f"{m}_b2_ratio"] > 0
    table = format_methods(r, (2,))
    assert all(f"| {m} |" in table for m in BENCH_METHODS)
    assert main(["bench", "--methods", "nope"]) == 2
