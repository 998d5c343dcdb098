"""torchrun-native data parallelism: process group from the environment, rank-0 I/O, reductions.

``torchrun --nproc_per_node N scripts/train.py ...`` sets ``RANK``/``WORLD_SIZE``/``LOCAL_RANK``;
without them everything here is a no-op and training runs in one process.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import torch
import torch.distributed as dist

from gp2.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class DistInfo:
    """Where this process sits: ``rank`` of ``world_size``, on ``device``."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def setup(device: str = "auto") -> DistInfo:
    """Join the process group described by the torchrun environment (gloo on CPU, nccl on GPU)."""
    use_cuda = torch.cuda.is_available() if device == "auto" else device == "cuda"
    if device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("train.device=cuda but no CUDA device is visible; use train.device=cpu")
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if use_cuda:
        torch.cuda.set_device(local_rank)
        torch_device = torch.device("cuda", local_rank)
    else:
        torch_device = torch.device("cpu")
    if world_size > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
    return DistInfo(rank, world_size, local_rank, torch_device)


def is_main_process() -> bool:
    """Rank 0 (or a single process), from the process group or the torchrun environment."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank() == 0
    return int(os.environ.get("RANK", "0")) == 0


def cleanup() -> None:
    """Leave the process group (if any)."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def wrap_model(model: torch.nn.Module, device: torch.device) -> torch.nn.Module:
    """``model`` in ``DistributedDataParallel`` with its gradients kept as views of DDP's
    buckets from the first step on (``gradient_as_bucket_view``, gradients made before
    wrapping; zero them with ``set_to_none=False``).

    A gradient that the backward pass makes itself may have other strides than its parameter
    in dimensions of size 1 (a depthwise ``[C,1,k,k]`` or a ``[O,I,1,1]`` weight under
    channels_last activations): the same memory layout, but DDP compares strides, copies, and
    warns on every rank ("Grad strides do not match bucket view strides"). Accumulating into
    the bucket views instead leaves nothing to compare or copy."""
    for param in model.parameters():
        if param.requires_grad and param.grad is None:
            param.grad = torch.zeros_like(param)  # the parameter's own strides
    device_ids = [device.index] if device.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(
        model, device_ids=device_ids, gradient_as_bucket_view=True
    )


def barrier() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.barrier()


def per_rank_batch_size(batch_size: int, world_size: int) -> int:
    """The global batch split evenly across ranks; one-line error when it does not divide."""
    if batch_size % world_size:
        raise ConfigError(
            f"train.batch_size={batch_size} is not divisible by the world size {world_size}; "
            f"set train.batch_size to a multiple of {world_size}"
        )
    return batch_size // world_size


def reduce_mean(values: dict[str, float], device: torch.device) -> dict[str, float]:
    """Average scalar ``values`` over the ranks that have each key (identity in one process).

    Ranks may hold different keys (e.g. per-dataset losses); every rank gets the union.
    """
    if not (dist.is_available() and dist.is_initialized()):
        return dict(values)
    keys = sorted({k for keys in all_gather_objects(sorted(values)) for k in keys})
    sums = torch.tensor([float(values.get(k, 0.0)) for k in keys], dtype=torch.float64)
    counts = torch.tensor([1.0 if k in values else 0.0 for k in keys], dtype=torch.float64)
    packed = torch.stack([sums, counts]).to(device)
    dist.all_reduce(packed)
    means = (packed[0] / packed[1].clamp(min=1)).tolist()
    return dict(zip(keys, means))


def all_true(flag: bool, device: torch.device) -> bool:
    """True when ``flag`` holds on every rank (so all ranks take the same branch)."""
    if not (dist.is_available() and dist.is_initialized()):
        return flag
    value = torch.tensor([1 if flag else 0], dtype=torch.int32, device=device)
    dist.all_reduce(value, op=dist.ReduceOp.MIN)
    return bool(value.item())


def any_true(flag: bool, device: torch.device) -> bool:
    """True when ``flag`` holds on some rank."""
    return not all_true(not flag, device)


def all_true_on_device(flag: torch.Tensor) -> torch.Tensor:
    """``flag`` (a 0-dim bool tensor) AND-ed over the ranks, left on the device: the host never
    waits for it (``flag`` itself in one process)."""
    if not (dist.is_available() and dist.is_initialized()):
        return flag
    value = flag.to(torch.int32).reshape(1)
    dist.all_reduce(value, op=dist.ReduceOp.MIN)
    return value[0].bool()


def all_gather_objects(obj: Any) -> list[Any]:
    """``[obj of rank 0, obj of rank 1, ...]`` (``[obj]`` in one process)."""
    if not (dist.is_available() and dist.is_initialized()):
        return [obj]
    gathered: list[Any] = [None] * dist.get_world_size()
    dist.all_gather_object(gathered, obj)
    return gathered
