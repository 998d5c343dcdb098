"""Evaluation overhead per image (everything but the forward pass) vs the model's inference time.

    python scripts/benchmark_eval.py [--model lite0_lrn] [--size 480x640] [--repeats 20]
        [--device cpu|cuda] [--protocol nyu] [--threads N]

Times, side by side on the same machine and image: (a) the forward pass alone at network
resolution (shorter side 384, multiple of 32); (b) the rest of the evaluation path at full GT
resolution: cv2 resize of the input, bilinear upsampling of the log-depth to the GT size,
validity mask, both alignments, all depth metrics and the built-in row metrics (plus point
metrics with ``--protocol synthetic``). Prints medians in ms and the ratio (b)/(a); the target
is < 10 %.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from gp2.evaluation import get_protocol, score_prediction
from gp2.evaluation.predictions import resize_image
from gp2.evaluation.scoring import prepare_sample
from gp2.models import build_model
from gp2.models.inference import network_input_size


def _median_ms(fn, repeats: int, device: str) -> float:
    times = []
    for i in range(repeats + 2):
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        start = time.perf_counter()
        fn()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        if i >= 2:  # two warm-up runs
            times.append(1000 * (time.perf_counter() - start))
    return statistics.median(times)


def make_sample(height: int, width: int, seed: int = 0) -> dict:
    """A random RGB image with a smooth positive depth and intrinsics, as an adapter serves."""
    g = torch.Generator().manual_seed(seed)
    v, u = torch.meshgrid(torch.arange(height), torch.arange(width), indexing="ij")
    depth = 1.0 + 3.0 * u / width + 2.0 * v / height
    mask = torch.rand(1, height, width, generator=g) > 0.05
    k = torch.tensor([[0.8 * width, 0, width / 2], [0, 0.8 * width, height / 2], [0, 0, 1]])
    return {
        "image": torch.rand(3, height, width, generator=g),
        "target": depth[None].float(),
        "mask": mask,
        "intrinsics": k,
        "target_kind": "depth",
        "id": "bench",
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--model", default="lite0_lrn", help="registered model")
    parser.add_argument("--size", default="480x640", metavar="HxW", help="GT resolution")
    parser.add_argument("--repeats", type=int, default=20, help="timed repeats per row")
    parser.add_argument(
        "--device", default="cuda" if torch.cuda.is_available() else "cpu", help="torch device"
    )
    parser.add_argument("--protocol", default="nyu", help="evaluation protocol")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    height, width = (int(v) for v in args.size.lower().split("x"))
    protocol = get_protocol(args.protocol)
    sample = prepare_sample(make_sample(height, width), protocol)
    gt_size = tuple(sample["target"].shape[-2:])
    net_size = network_input_size(*gt_size)
    model = build_model(args.model).to(args.device).eval()
    x = resize_image(sample["image"], net_size)[None].to(args.device)
    with torch.inference_mode():
        log_depth = model(x).float()

        def forward() -> None:
            model(x)

        def overhead() -> None:
            resize_image(sample["image"], net_size)
            score_prediction(log_depth[0], "log_depth", sample, protocol)  # upsamples once

        forward_ms = _median_ms(forward, args.repeats, args.device)
        overhead_ms = _median_ms(overhead, args.repeats, args.device)
    print(
        f"device {args.device} ({torch.get_num_threads()} threads), GT {gt_size[0]}x{gt_size[1]} "
        f"({args.protocol}), network input {net_size[0]}x{net_size[1]}, model {args.model}"
    )
    print(f"forward pass         {forward_ms:8.2f} ms/img")
    print(f"evaluation overhead  {overhead_ms:8.2f} ms/img")
    print(f"overhead / forward   {100 * overhead_ms / forward_ms:8.1f} %  (target < 10 %)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
