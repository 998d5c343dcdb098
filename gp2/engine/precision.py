"""One precision switch: ``fp32 | bf16 | fp16`` -> an autocast context and a GradScaler.

Only fp16 needs a scaler (its small exponent underflows gradients). Losses are computed
outside autocast on fp32 predictions: log-depth differences are tiny relative to the values.
"""

from __future__ import annotations

import contextlib
from typing import Any

import torch

DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}


class Precision:
    """Autocast + scaler for ``mode`` on ``device_type`` (``"cpu"`` or ``"cuda"``)."""

    def __init__(self, mode: str, device_type: str) -> None:
        if mode not in DTYPES:
            raise ValueError(f"precision must be one of {list(DTYPES)}, got {mode!r}")
        self.mode = mode
        self.device_type = device_type
        self.dtype = DTYPES[mode]
        self.scaler = torch.amp.GradScaler(device_type, enabled=mode == "fp16")

    def autocast(self) -> contextlib.AbstractContextManager:
        """The context to run the model's forward pass in."""
        if self.mode == "fp32":
            return contextlib.nullcontext()
        return torch.autocast(self.device_type, dtype=self.dtype)

    @property
    def uses_scaler(self) -> bool:
        return self.scaler.is_enabled()

    def backward(self, loss: torch.Tensor) -> None:
        """Backward through the (possibly scaled) loss."""
        self.scaler.scale(loss).backward()

    def unscale_(self, optimizer: torch.optim.Optimizer) -> None:
        """Bring gradients back to their true scale, e.g. before clipping."""
        if self.uses_scaler:
            self.scaler.unscale_(optimizer)

    def step(self, optimizer: torch.optim.Optimizer) -> bool:
        """Optimizer step (the scaler skips it on inf/NaN gradients); True when it stepped."""
        if not self.uses_scaler:
            optimizer.step()
            return True
        scale_before = self.scaler.get_scale()
        self.scaler.step(optimizer)
        self.scaler.update()
        return self.scaler.get_scale() >= scale_before

    def state_dict(self) -> dict[str, Any]:
        return self.scaler.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state:
            self.scaler.load_state_dict(state)
