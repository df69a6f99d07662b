"""Windows of more pedestrians than the largest bucket (issue 50, defect 3): padded to the
next power of two, so a crowded scene compiles one program per power of two instead of one
per crowd size, and the user is told once per padded size."""

import logging

import numpy as np

from kagt_jax.data import bucket_size, bucket_sizes, eval_plan, packing
from kagt_jax.data.packing import row_width
from kagt_jax.data.split import Split


def _crowd(sizes) -> Split:
    sizes = np.asarray(sizes, np.int32)
    W, N = len(sizes), int(sizes.max())
    mask = (np.arange(N)[None] < sizes[:, None]).astype(np.float32)
    pos = np.zeros((W, 20, N, 2), np.float32)
    return Split("crowd", pos, pos.copy(), mask, sizes, np.zeros(W, np.int32),
                 np.arange(W, dtype=np.int32), ("crowd.txt",))


def test_sizes_beyond_the_largest_bucket_round_to_powers_of_two():
    buckets = (8, 16, 32, 64)
    assert [bucket_size(n, buckets) for n in (5, 64, 65, 82, 128, 129)] == [8, 64, 128, 128,
                                                                           128, 256]
    n = np.array([3, 64, 65, 100, 128, 129, 300])
    np.testing.assert_array_equal(bucket_sizes(n, buckets), [8, 64, 128, 128, 128, 256, 512])
    np.testing.assert_array_equal(bucket_sizes(n, buckets),
                                  [bucket_size(int(x), buckets) for x in n])
    assert [row_width(n, (32, 64)) for n in (30, 64, 65, 200)] == [32, 64, 128, 256]


def test_a_crowded_scene_compiles_one_shape_per_power_of_two(caplog, monkeypatch):
    monkeypatch.setattr(packing, "_OVERFLOWS", set())
    sizes = list(range(40, 83))  # 43 windows, 18 of them over 64 with 18 distinct sizes
    with caplog.at_level(logging.WARNING, logger="kagt_jax.data.packing"):
        plan = eval_plan(_crowd(sizes), (8, 16, 32, 64), 1024, cap=False)
        eval_plan(_crowd(sizes), (8, 16, 32, 64), 1024, cap=False)  # a second time: silent
    assert sorted({n_pad for _, n_pad in plan}) == [64, 128]
    got = [r.getMessage() for r in caplog.records]
    assert len(got) == 1 and "65 to 128 pedestrians" in got[0] and "padded to 128" in got[0]
    covered = sorted(int(i) for idx, _ in plan for i in idx if i >= 0)
    assert covered == list(range(len(sizes)))  # every window still scored once
