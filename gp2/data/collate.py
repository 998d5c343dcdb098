"""A training batch from samples of one size: stacked tensors, listed names, skip counts
(docs/design.md §2, §4), into shared memory in a loader worker (``gp2.data.batch_pool``)."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from gp2.data.batch_pool import worker_pool
from gp2.structures import Batch, Sample, is_uts

_STACKED = ("image", "target", "mask")
_STACKED_IF_ALL = ("intrinsics", "normals", "plane_id")
_LISTED = ("supervision", "target_kind", "dataset", "id")


def _stack(values: list[torch.Tensor], shared: bool) -> torch.Tensor:
    """``torch.stack``, into a shared-memory tensor when ``shared``: a loader worker's batch
    goes to the main process in shared memory, and one stacked in private memory would be
    copied there once more as it is sent (as torch's default collate avoids too)."""
    if not shared:
        return torch.stack(values)
    first = values[0]
    storage = first._typed_storage()._new_shared(len(values) * first.numel())
    return torch.stack(values, out=first.new(storage).resize_(len(values), *first.shape))


def collate(samples: Sequence[Sample], shared: bool | None = None) -> Batch:
    """Fixed-size training batch from samples of equal size (docs/design.md §2).

    Returns ``image [B,3,H,W]``, ``target [B,1,H,W]``, ``mask [B,1,H,W]``, ``is_uts`` bool
    ``[B]`` (supervision metric or uts: the samples that get L_UTS), lists ``supervision``,
    ``target_kind``, ``dataset``, ``id``, ``num_skipped_per_sample`` (unreadable files each
    sample replaced, for per-dataset counts), ``num_skipped`` (their sum), ``intrinsics [B,3,3]``,
    ``normals``, ``plane_id`` when every sample has them. The tensors are stacked into shared
    memory when ``shared`` (default: when called in a loader worker, see :func:`_stack`), in a
    pooled loader worker into a reused slot, which the loader turns into tensors
    (``gp2.data.batch_pool``).
    """
    if not samples:
        raise ValueError("collate needs at least one sample")
    first = samples[0]
    if shared is None:
        shared = torch.utils.data.get_worker_info() is not None
    stacked: dict[str, list[torch.Tensor]] = {}
    for key in _STACKED + _STACKED_IF_ALL:
        if key in _STACKED_IF_ALL and not all(s.get(key) is not None for s in samples):
            continue
        values = [torch.as_tensor(s[key]) for s in samples]
        for sample, value in zip(samples, values):
            if value.shape != values[0].shape:
                raise ValueError(
                    f"collate: sample {sample.get('id', '?')!r} ({sample.get('dataset', '?')}) "
                    f"has {key} {tuple(value.shape)} but sample {first.get('id', '?')!r} has "
                    f"{tuple(values[0].shape)}; a training batch needs one size (crop with "
                    f"build_train_transform)"
                )
        stacked[key] = values
    uts = [is_uts(s["supervision"]) for s in samples]
    # In a pooled loader worker the tensors go into a reused slot (gp2.data.batch_pool) and the
    # batch holds references until the loader views them; else they are stacked here.
    pool = worker_pool() if shared else None
    tensors = pool.stack({**stacked, "is_uts": [torch.tensor(u) for u in uts]}) if pool else None
    if tensors is None:
        tensors = {key: _stack(values, shared) for key, values in stacked.items()}
        tensors["is_uts"] = torch.tensor(uts)
    batch: Batch = {key: tensors[key] for key in stacked}  # type: ignore[assignment]
    for key in _LISTED:
        batch[key] = [s.get(key) for s in samples]
    batch["is_uts"] = tensors["is_uts"]
    batch["num_skipped_per_sample"] = [int(s.get("num_skipped", 0)) for s in samples]
    batch["num_skipped"] = sum(batch["num_skipped_per_sample"])
    return batch
