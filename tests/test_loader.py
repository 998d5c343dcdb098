"""The training loader: batches follow the mixture stream, resume exactly although workers
prefetch, do not depend on the number of workers, shard across ranks; workers are seeded."""

from __future__ import annotations

import itertools
import random

import numpy as np
import pytest
import torch

from gp2.data.base import DepthDataset
from gp2.data.loader import build_train_loader
from gp2.data.manifest import write_manifest
from gp2.data.mixture import MixtureSampler
from gp2.data.transforms import build_train_transform
from gp2.errors import SampleReadError

CROP = (8, 8)


class Tiny:
    """A plain dataset object: deterministic 12x16 samples, id = '<code>_<index>'."""

    def __init__(self, size: int, code: str, supervision: str) -> None:
        self.size, self.name, self.supervision = size, code, supervision

    def __len__(self) -> int:
        return self.size

    def get(self, index: int, rng: np.random.Generator) -> dict:
        content = np.random.default_rng([ord(c) for c in self.name] + [index])
        return {
            "image": torch.from_numpy(content.random((3, 12, 16), dtype=np.float32)),
            "target": torch.from_numpy(content.uniform(1, 5, (1, 12, 16)).astype(np.float32)),
            "mask": torch.from_numpy(content.random((1, 12, 16)) > 0.2),
            "intrinsics": torch.tensor([[10.0, 0, 7.5], [0, 10.0, 5.5], [0, 0, 1]]),
            "supervision": self.supervision,
            "target_kind": "disparity" if self.supervision == "utss" else "depth",
            "dataset": self.name,
            "id": f"{self.name}_{index}",
        }


def datasets() -> list[Tiny]:
    return [Tiny(5, "a", "uts"), Tiny(11, "b", "utss"), Tiny(3, "c", "metric")]


def loader(num_workers=0, batch_size=3, **kw):
    return build_train_loader(
        datasets(),
        batch_size=batch_size,
        transform=build_train_transform(crop_size=CROP, scale_jitter=(1.0, 1.3)),
        num_workers=num_workers,
        seed=kw.pop("seed", 11),
        **kw,
    )


def take(batches, n: int) -> list[dict]:
    return list(itertools.islice(batches, n))


def assert_same_batches(got: list[dict], expected: list[dict]) -> None:
    assert len(got) == len(expected)
    for a, b in zip(got, expected):
        assert a["id"] == b["id"]
        for key in ("image", "target", "mask", "intrinsics", "is_uts"):
            assert torch.equal(a[key], b[key]), key


def test_batches_follow_the_mixture_stream_and_the_contract():
    batches = take(loader(), 4)
    names = "abc"
    stream = MixtureSampler([5, 11, 3], seed=11).local_draws(0, 12)
    assert [i for b in batches for i in b["id"]] == [f"{names[d]}_{i}" for d, i, _ in stream]
    batch = batches[0]
    assert batch["image"].shape == (3, 3, *CROP) and batch["mask"].shape == (3, 1, *CROP)
    assert batch["intrinsics"].shape == (3, 3, 3)
    assert batch["is_uts"].tolist() == [s != "utss" for s in batch["supervision"]]
    assert not batch["image"].is_pinned()  # no CUDA here: pin_memory defaults to off


@pytest.fixture(scope="module")
def straight() -> list[dict]:
    return take(loader(), 7)


@pytest.mark.parametrize("num_workers", [0, 2])
def test_resume_is_exact_although_workers_prefetch(straight, num_workers):
    first = loader(num_workers)
    head = take(first, 3)
    state = first.state_dict()
    resumed = loader(num_workers)
    resumed.load_state_dict(state)
    assert_same_batches(head + take(resumed, 4), straight)


def test_workers_do_not_change_the_batches(straight):
    assert_same_batches(take(loader(num_workers=2), 7), straight)


def test_loading_mid_run_drops_the_prefetched_batches(straight):
    batches = loader(num_workers=2)
    take(batches, 3)
    state = batches.state_dict()
    take(batches, 2)
    batches.load_state_dict(state)
    assert_same_batches(take(batches, 4), straight[3:])


def test_resume_with_another_batch_size(straight):
    first = loader(batch_size=3)
    take(first, 2)
    resumed = loader(batch_size=5)
    resumed.load_state_dict(first.state_dict())
    ids = [i for b in take(resumed, 3) for i in b["id"]]
    assert ids == [i for b in straight for i in b["id"]][6:21]


def test_ddp_ranks_split_the_single_stream(straight):
    ranks = [take(loader(rank=r, world_size=3, batch_size=1), 7) for r in range(3)]
    ids = [rank[b]["id"][0] for b in range(7) for rank in ranks]
    assert ids == [i for b in straight for i in b["id"]]


class GlobalDraws:
    """Records what the global numpy / random / torch generators give inside the worker."""

    name = "g"

    def __len__(self) -> int:
        return 4

    def get(self, index: int, rng: np.random.Generator) -> dict:
        image = torch.zeros(3, 2, 2)
        image[0], image[1], image[2] = np.random.random(), random.random(), torch.rand(())
        return {
            "image": image,
            "target": torch.ones(1, 2, 2),
            "mask": torch.ones(1, 2, 2, dtype=torch.bool),
            "supervision": "uts",
            "target_kind": "depth",
            "dataset": "g",
            "id": str(index),
        }


def global_draws(seed: int) -> torch.Tensor:
    batches = build_train_loader([GlobalDraws()], batch_size=1, num_workers=2, seed=seed)
    return torch.stack([b["image"][0, :, 0, 0] for b in take(batches, 4)])


def test_workers_are_seeded_per_worker_and_reproducibly():
    draws = global_draws(seed=3)
    # Batches alternate between the two workers: 0 and 2 come from worker 0, 1 and 3 from 1.
    assert torch.equal(draws, global_draws(seed=3))
    assert (draws[0] != draws[1]).all() and (draws[2] != draws[3]).all()
    assert (draws != global_draws(seed=4)).all()


class Broken(DepthDataset):
    """A DepthDataset whose 'files' are numbers; row 2 is unreadable."""

    name = "broken_fixture"
    supervision = "uts"
    columns = ("image", "depth")

    def read(self, row: dict[str, str]) -> dict:
        index = int(row["image"])
        if index == 2:
            raise SampleReadError(row["image"], "truncated")
        return {
            "image": np.full((10, 10, 3), index / 10, np.float32),
            "target": np.full((10, 10), index + 1.0, np.float32),
        }


def test_depth_dataset_with_skips_through_workers(tmp_path):
    rows = [{"image": str(i), "depth": str(i)} for i in range(4)]
    manifest = tmp_path / "train.txt"
    write_manifest(manifest, "broken_fixture", "train", Broken.columns, rows)
    dataset = Broken(None, "train", manifest=manifest, on_error="skip")
    batches = build_train_loader(
        [dataset], batch_size=16, num_workers=2, transform=build_train_transform(crop_size=6)
    )
    batch = next(batches)
    drawn = [i for _, i, _ in MixtureSampler([4], seed=0).local_draws(0, 16)]
    assert batch["image"].shape == (16, 3, 6, 6)
    assert batch["num_skipped"] == drawn.count(2) > 0
    assert batch["num_skipped_per_sample"] == [int(i == 2) for i in drawn]
    # The unreadable sample 2 is replaced by the next one, 3.
    assert batch["id"] == [str(3 if i == 2 else i) for i in drawn]


def test_synthetic_mixture_through_workers():
    """The real synthetic adapter, a metric and a utss copy, through the training loader."""
    from gp2.data import build_dataset

    options = {"num": 6, "size": (40, 56), "seed": 2}
    mixture = [
        build_dataset("synthetic", None, "train", **options),
        build_dataset("synthetic", None, "train", supervision="utss", **options),
    ]
    batches = build_train_loader(
        mixture, batch_size=4, num_workers=2, transform=build_train_transform(crop_size=32)
    )
    batch = next(batches)
    assert batch["image"].shape == (4, 3, 32, 32) and batch["plane_id"].shape == (4, 1, 32, 32)
    assert batch["normals"].shape == (4, 3, 32, 32) and batch["intrinsics"].shape == (4, 3, 3)
    utss = [s == "utss" for s in batch["supervision"]]
    assert batch["is_uts"].tolist() == [not u for u in utss]
    assert batch["target_kind"] == ["disparity" if u else "depth" for u in utss]
