"""Two-process DDP on CPU (gloo): ranks stay in sync, draw disjoint samples, rank 0 writes."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import torch
import torch.multiprocessing as mp

SIZE = [32, 32]


def _worker(rank: int, port: int, out: str) -> None:
    os.environ.update(
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
        RANK=str(rank),
        WORLD_SIZE="2",
        LOCAL_RANK=str(rank),
    )
    torch.set_num_threads(1)
    from gp2.config import from_dict
    from gp2.engine import distributed
    from gp2.engine.trainer import Trainer

    tree = {
        "data": {
            "train": [
                {"name": "synthetic", "options": {"num": 64, "size": SIZE, "uts_ratio": 0.2}}
            ],
            "roots": {"synthetic": None},
            "crop_size": SIZE,
        },
        "model": {"name": "tiny_lrn"},
        "train": {
            "max_steps": 3,
            "run_dir": out,
            "batch_size": 4,
            "device": "cpu",
            "log_every": 1,
            "image_every": 0,
            "save_every": 2,
            "progress": False,
        },
    }
    trainer = Trainer(from_dict(tree))
    seen: list[str] = []
    step = trainer.train_step

    def record(batch):
        seen.extend(batch["id"])
        return step(batch)

    trainer.train_step = record
    summary = trainer.fit()
    params = {name: p.detach() for name, p in trainer.model.named_parameters()}
    torch.save(params, Path(out) / f"params_rank{rank}.pt")
    (Path(out) / f"ids_rank{rank}.json").write_text(json.dumps(seen))
    assert summary["step"] == 3
    distributed.cleanup()


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_two_process_ddp_on_cpu(tmp_path):
    mp.spawn(_worker, args=(_free_port(), str(tmp_path)), nprocs=2, join=True)
    rank0 = torch.load(tmp_path / "params_rank0.pt")
    rank1 = torch.load(tmp_path / "params_rank1.pt")
    for name, value in rank0.items():
        assert torch.equal(value, rank1[name]), name  # gradients were averaged
    ids = [json.loads((tmp_path / f"ids_rank{r}.json").read_text()) for r in (0, 1)]
    assert len(ids[0]) == len(ids[1]) == 3 * 2  # global batch 4 = 2 per rank
    assert ids[0] != ids[1]  # each rank draws its own shard of the mixture
    state = torch.load(tmp_path / "last.pt", weights_only=True)
    assert state["world_size"] == 2 and state["trainer"]["step"] == 3
    assert len(state["rng"]) == 2 and len(state["loader"]) == 2
    for name, value in rank0.items():
        assert torch.equal(state["model"][name], value), name
    events = [p for p in tmp_path.iterdir() if p.name.startswith("events.out.tfevents")]
    assert len(events) == 1  # I/O on rank 0 only
