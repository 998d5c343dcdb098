"""The mixture sampler: equal (or weighted) dataset probabilities, uniform samples, a pure
counter-based stream that resumes exactly and shards disjointly across DDP ranks."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from scipy import stats

from gp2.data.mixture import BLOCK, MixtureDataset, MixtureSampler

ALPHA = 1e-4  # strict: a correct sampler fails a seeded draw this rarely
SIZES = [5, 1000, 37]


def take(sampler: MixtureSampler, n: int) -> list[tuple[int, int, int]]:
    return list(itertools.islice(iter(sampler), n))


def dataset_counts(draws, num_datasets: int) -> np.ndarray:
    return np.bincount([d for d, _, _ in draws], minlength=num_datasets)


def test_datasets_are_equally_likely_whatever_their_size():
    draws = MixtureSampler(SIZES, seed=1).local_draws(0, 30000)
    counts = dataset_counts(draws, 3)
    assert stats.chisquare(counts).pvalue > ALPHA
    # ... and the test has power: proportional-to-size sampling would be rejected.
    by_size = np.asarray(SIZES) / sum(SIZES) * counts.sum()
    assert stats.chisquare(counts, by_size).pvalue < 1e-12


def test_configured_weights_are_followed():
    weights = [1.0, 2.0, 5.0]
    counts = dataset_counts(MixtureSampler(SIZES, weights, seed=2).local_draws(0, 40000), 3)
    expected = np.asarray(weights) / sum(weights) * counts.sum()
    assert stats.chisquare(counts, expected).pvalue > ALPHA
    assert stats.chisquare(counts).pvalue < 1e-12


def test_samples_are_uniform_within_a_dataset():
    draws = MixtureSampler([40, 7], seed=3).local_draws(0, 40000)
    for dataset, size in enumerate((40, 7)):
        picks = [i for d, i, _ in draws if d == dataset]
        assert min(picks) == 0 and max(picks) == size - 1
        assert stats.chisquare(np.bincount(picks, minlength=size)).pvalue > ALPHA


@pytest.mark.parametrize("weights", [[1.0, 0.0], [1.0, float("nan")], [1.0, -2.0], [1.0]])
def test_bad_weights_are_rejected(weights):
    with pytest.raises(ValueError, match="weight"):
        MixtureSampler([3, 4], weights)


def test_empty_dataset_is_rejected():
    with pytest.raises(ValueError, match=r"\[1\] are empty"):
        MixtureSampler([3, 0])


def test_stream_is_a_pure_function_of_seed_and_position():
    a = MixtureSampler(SIZES, seed=7)
    positions = [0, 5, BLOCK - 1, BLOCK, 3 * BLOCK + 11, 17]
    expected = a.local_draws(0, 3 * BLOCK + 12)
    b = MixtureSampler(SIZES, seed=7)
    assert b.global_draws(positions) == [expected[k] for k in positions]
    assert take(MixtureSampler(SIZES, seed=7), 50) == expected[:50]
    assert take(MixtureSampler(SIZES, seed=8), 50) != expected[:50]
    aug_seeds = [s for _, _, s in expected]
    assert len(set(aug_seeds)) == len(aug_seeds)  # blocks never repeat each other


def test_resume_continues_the_exact_sequence():
    straight = take(MixtureSampler(SIZES, seed=4), 3000)
    first = MixtureSampler(SIZES, seed=4)
    head = take(first, 1100)  # across a block boundary
    resumed = MixtureSampler(SIZES, seed=4)
    resumed.load_state_dict(first.state_dict())
    assert head + take(resumed, 1900) == straight


def test_resume_refuses_another_mixture():
    state = MixtureSampler(SIZES, seed=4).state_dict()
    with pytest.raises(ValueError, match="seed"):
        MixtureSampler(SIZES, seed=5).load_state_dict(state)
    with pytest.raises(ValueError, match="sizes"):
        MixtureSampler([5, 1000], seed=4).load_state_dict(state)
    with pytest.raises(ValueError, match="weights"):
        MixtureSampler(SIZES, [1, 1, 2], seed=4).load_state_dict(state)


def interleave(shards: list[list]) -> list:
    return [draw for group in zip(*shards) for draw in group]


def test_ddp_shards_are_disjoint_and_together_the_single_stream():
    world = 3
    single = take(MixtureSampler(SIZES, seed=9), 3 * 700)
    shards = [take(MixtureSampler(SIZES, seed=9, rank=r, world_size=world), 700) for r in range(3)]
    assert interleave(shards) == single
    seeds = [{s for _, _, s in shard} for shard in shards]
    assert not (seeds[0] & seeds[1] or seeds[0] & seeds[2] or seeds[1] & seeds[2])


def test_resume_under_another_world_size():
    single = take(MixtureSampler(SIZES, seed=6), 2000)
    ranks = [MixtureSampler(SIZES, seed=6, rank=r, world_size=2) for r in range(2)]
    head = interleave([take(s, 300) for s in ranks])
    state = ranks[0].state_dict()
    assert state == ranks[1].state_dict()  # lockstep ranks agree: rank 0 may save it
    one = MixtureSampler(SIZES, seed=6)
    one.load_state_dict(state)
    assert head + take(one, 1400) == single


class Indexed:
    """Plain object with get(i, rng): the sample records its index and one rng draw."""

    def __init__(self, size: int, name: str) -> None:
        self.size, self.name = size, name

    def __len__(self) -> int:
        return self.size

    def get(self, index: int, rng: np.random.Generator) -> dict:
        return {"index": index, "name": self.name, "draw": rng.random()}


def test_mixture_dataset_routes_draws_and_seeds_the_rng():
    mixture = MixtureDataset([Indexed(3, "a"), Indexed(9, "b")])
    assert mixture.sizes == [3, 9]
    sample = mixture[(1, 4, 123)]
    assert (sample["name"], sample["index"]) == ("b", 4)
    assert sample["draw"] == np.random.default_rng(123).random()


def test_mixture_transform_runs_once_with_the_same_rng():
    def transform(sample, rng):
        return {**sample, "after": rng.random()}

    sample = MixtureDataset([Indexed(3, "a")], transform)[(0, 1, 5)]
    rng = np.random.default_rng(5)
    assert (sample["draw"], sample["after"]) == (rng.random(), rng.random())
    owner = Indexed(3, "owner")
    owner.transform = transform
    with pytest.raises(ValueError, match="owner"):
        MixtureDataset([owner], transform)


def test_sampler_is_a_valid_dataloader_sampler():
    loader = torch.utils.data.DataLoader(
        MixtureDataset([Indexed(3, "a"), Indexed(4, "b")]),
        sampler=MixtureSampler([3, 4], seed=0),
        batch_size=4,
        collate_fn=list,
    )
    batch = next(iter(loader))
    assert len(batch) == 4 and {s["name"] for s in batch} <= {"a", "b"}
