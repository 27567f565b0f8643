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


def test_the_guided_table_sets_each_ratio_beside_its_floor_and_target():
    from dynaguide.bench import TARGETS, format_table

    r = {"device": "cpu, 2 cores", "encoder": "autoencoder", "latent_shape": [64, 8], "threads": 1}
    r.update(policy_params_M=6.6, base_b1=0.1)
    variants = ("guided_m1_cached", "guided_m4_cached", "uncached_m4_cached", "guided_m1_full", "guided_m4_full")
    for name, ratio in {
        **dict.fromkeys(variants, 5.0),
        "uncached_m4_full": 9.0,
        "floor_m1": 1.01,
        "floor_m4": 3.6,
    }.items():
        r[f"{name}_b1"], r[f"{name}_b1_ratio"] = 0.1 * ratio, ratio
    r["guided_m1_cached_b1_ratio"], r["guided_m4_cached_b1_ratio"] = 1.1, 4.4
    lines = format_table(r, (1,)).splitlines()
    assert "guided M=1 cached batch 1: 1.10× the base chunk (target ≤ 1.2×; floor 1.01×) met" in lines
    assert "guided M=4 cached batch 1: 4.40× the base chunk (target ≤ 4.3×; floor 3.60×) MISSED" in lines
    assert not any("batch 32" in line for line in lines)  # only the batch sizes that ran
    assert set(TARGETS) == {"guided_m1_cached_b1", "guided_m4_cached_b1", "guided_m4_cached_b32"}
