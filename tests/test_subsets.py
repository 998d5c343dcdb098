"""UtsRatioSplit: the UTS-ratio ablation's per-sample split, applied by build_dataset."""

from __future__ import annotations

import hashlib
import zlib

import numpy as np
import pytest

from gp2.data import UtsRatioSplit, build_dataset
from gp2.data.loader import build_train_loader
from gp2.data.mixture import MixtureDataset
from gp2.data.subsets import uts_split

DEMO_LIKE = dict(num=12, size=(16, 16), seed=0, kinds=("indoor",), preset="simple", geometry=False)


def expected_split(name: str, seed: int, num: int, ratio: float) -> list[bool]:
    """The UTS flags, computed from the definition: a crc32-seeded permutation's first share."""
    rng = np.random.default_rng(zlib.crc32(f"{name}/uts_split/{seed}".encode()))
    chosen = set(rng.permutation(num)[: int(round(ratio * num))].tolist())
    return [i in chosen for i in range(num)]


@pytest.mark.parametrize("seed", [0, 3, 11])
@pytest.mark.parametrize("ratio", [0.0, 0.2, 0.5, 1 / 3, 1.0])
def test_selection_is_the_seeded_permutation(seed, ratio):
    num = 15
    flags = expected_split("synthetic", seed, num, ratio)
    options = {"num": num, "size": (8, 8), "seed": seed}
    whole = build_dataset("synthetic", None, "train", uts_ratio=ratio, **options)
    assert isinstance(whole, UtsRatioSplit)
    assert whole.indices == list(range(num)) and whole.uts_flags == flags
    uts = build_dataset("synthetic", None, "train", uts_ratio=ratio, part="uts", **options)
    utss = build_dataset("synthetic", None, "train", uts_ratio=ratio, part="utss", **options)
    assert uts.indices == [i for i in range(num) if flags[i]] and all(uts.uts_flags)
    assert utss.indices == [i for i in range(num) if not flags[i]] and not any(utss.uts_flags)
    assert len(uts) + len(utss) == len(whole) == num


def _digest(dataset) -> str:
    h = hashlib.sha256()
    for i in range(len(dataset)):
        s = dataset[i]
        for key in ("image", "target", "mask"):
            h.update(s[key].numpy().tobytes())
        h.update(f"{s['id']}|{s['supervision']}|{s['target_kind']}".encode())
    return h.hexdigest()[:16]


# Recorded from the constructor-argument split that UtsRatioSplit replaced (commit bfb3194).
RECORDED = {  # part: (indices, digest of every sample); the UTS rows were 1, 5 and 7
    "all": (list(range(12)), "320e2ed13bd208b0"),
    "uts": ([1, 5, 7], "962f527a81588397"),
    "utss": ([0, 2, 3, 4, 6, 8, 9, 10, 11], "bc9639af084a426e"),
}


@pytest.mark.parametrize("part", ["all", "uts", "utss"])
def test_demo_like_samples_are_bit_identical_to_the_old_split(part):
    dataset = build_dataset("synthetic", None, "train", uts_ratio=0.25, part=part, **DEMO_LIKE)
    indices, digest = RECORDED[part]
    assert dataset.indices == indices
    assert [i for i, flag in zip(dataset.indices, dataset.uts_flags) if flag] == [
        i for i in (1, 5, 7) if i in indices
    ]
    assert _digest(dataset) == digest
    for i in range(len(dataset)):
        assert dataset[i]["supervision"] == ("uts" if dataset.uts_flags[i] else "utss")


def test_get_with_a_caller_rng_matches_the_recorded_value():
    dataset = build_dataset("synthetic", None, "train", uts_ratio=0.25, **DEMO_LIKE)
    sample = dataset.get(3, np.random.default_rng(5))
    assert sample["supervision"] == "utss" and sample["target_kind"] == "disparity"
    assert float(sample["target"].sum()) == 632.6234130859375
    assert sample["num_skipped"] == 0


def test_the_wrapper_serves_what_the_loader_and_mixture_read():
    dataset = build_dataset("synthetic", None, "train", uts_ratio=0.5, **DEMO_LIKE)
    plain = build_dataset("synthetic", None, "train", **DEMO_LIKE)
    assert dataset.name == "synthetic" and dataset.seed == 0 and dataset.transform is None
    assert dataset.rows == plain.rows and dataset.root is None
    assert dataset.sample_id(dataset.rows[2]) == "train_000002"
    # A UTS sample is the native depth times one scale; a UTSS one is disparity.
    first_uts = dataset.uts_flags.index(True)
    valid = plain[first_uts]["mask"]
    ratio = dataset[first_uts]["target"][valid] / plain[first_uts]["target"][valid]
    assert float(ratio.max() - ratio.min()) < 1e-5 * float(ratio.mean())
    mixture = MixtureDataset([dataset])
    assert mixture.sizes == [12]
    loader = build_train_loader([dataset], batch_size=6, seed=1, pin_memory=False)
    batch = next(iter(loader))
    assert batch["is_uts"].tolist() == [s == "uts" for s in batch["supervision"]]
    flags_by_id = {f"train_{i:06d}": flag for i, flag in zip(dataset.indices, dataset.uts_flags)}
    assert batch["is_uts"].tolist() == [flags_by_id[i] for i in batch["id"]]


def test_split_options_are_checked():
    with pytest.raises(ValueError, match=r"uts_ratio must be in \[0, 1\]"):
        build_dataset("synthetic", None, "train", num=4, uts_ratio=1.5)
    with pytest.raises(ValueError, match="part must be one of"):
        build_dataset("synthetic", None, "train", num=4, uts_ratio=0.5, part="half")
    with pytest.raises(ValueError, match="needs uts_ratio"):
        build_dataset("synthetic", None, "train", num=4, part="uts")
    assert not isinstance(build_dataset("synthetic", None, "train", num=4), UtsRatioSplit)
    with pytest.raises(ValueError, match="part must be one of"):
        uts_split("x", 0, 4, 0.5, "some")


def test_disparity_datasets_cannot_be_split():
    class Disparity:
        name, seed, target_kind = "stereo", 0, "disparity"

    with pytest.raises(ValueError, match="disparity targets cannot be converted"):
        UtsRatioSplit(Disparity(), 0.5)  # type: ignore[arg-type]


def test_unknown_supervision_fails_with_the_known_names():
    with pytest.raises(ValueError, match="'utz' is not a Supervision; known: metric, uts, utss"):
        build_dataset("synthetic", None, "train", num=2, supervision="utz")
