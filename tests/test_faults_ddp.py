"""DDP with channels_last activations (the default): the gradients DDP reduces are its bucket
views from the first step, so no rank warns "Grad strides do not match bucket view strides"
(``gp2.engine.distributed.wrap_model``), and they are the plain backward's to the bit."""

from __future__ import annotations

import copy
import socket
import warnings

import torch
import torch.distributed as dist

from gp2.models import build_model

STRIDES = "Grad strides do not match bucket view strides"


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _steps(model: torch.nn.Module, runner: torch.nn.Module, images: list, zero) -> list[str]:
    """Forward and backward of ``runner`` on each image batch; the warnings they raised."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for image in images:
            zero(model)
            runner(image).mean().backward()
    return [str(w.message) for w in caught]


def test_ddp_under_channels_last_reduces_bucket_views_without_a_stride_warning():
    torch.manual_seed(0)
    model = build_model("lite0_lrn")  # depthwise and 1x1 convolutions: size-1 dimensions
    model.channels_last = True
    plain, control = copy.deepcopy(model), copy.deepcopy(model)
    images = [torch.rand(2, 3, 32, 32) for _ in range(2)]
    store = dist.TCPStore("127.0.0.1", _free_port(), 1, is_master=True)
    dist.init_process_group("gloo", store=store, rank=0, world_size=1)
    try:
        from gp2.engine.distributed import wrap_model

        wrapped = wrap_model(model, torch.device("cpu"))
        caught = _steps(model, wrapped, images, lambda m: [p.grad.zero_() for p in m.parameters()])
        assert not [m for m in caught if STRIDES in m], caught
        _steps(plain, plain, images, lambda m: m.zero_grad(set_to_none=True))
        for (name, p), q in zip(model.named_parameters(), plain.parameters(), strict=True):
            assert torch.equal(p.grad, q.grad), name
        # The control: DDP as it comes, gradients set to None between steps, does warn here.
        unwrapped = torch.nn.parallel.DistributedDataParallel(control)
        caught = _steps(control, unwrapped, images, lambda m: m.zero_grad(set_to_none=True))
        assert [m for m in caught if STRIDES in m]
    finally:
        dist.destroy_process_group()
