"""The official GP² code (SamsungLabs/geometry-preserving-de) as a tool at run time, never part
of this repository: its Lite0-LRN and B5-LRN built by its own factories, run with gp2's weights
converted onto them, and where the checkout and its dependencies came from.

The checkout needs its dependencies importable (geffnet 0.9.8, segmentation_models_pytorch
0.1.0 ...); the README's latency section says how the committed figures ran it.
"""

from __future__ import annotations

import importlib
import importlib.util
import subprocess
import sys
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from gp2.bench.timing import Runner, runner
from gp2.models.convert import convert_official_gp2

# gp2 preset -> the official factory in geometry-preserving-de's ``models`` package.
OFFICIAL_FACTORIES = {"lite0_lrn": "lite0_lrn4", "b5_lrn": "b5_lrn4"}
# The official code's dependencies (its requirements.txt) whose versions the JSON records.
OFFICIAL_DEPENDENCIES = ("geffnet", "segmentation_models_pytorch", "efficientnet_pytorch",
                         "pretrainedmodels")  # fmt: skip
OFFICIAL_PATH_ENV = "GP2_OFFICIAL_PATH"


def official_models(path: Path) -> Any:
    """The ``models`` package of a geometry-preserving-de checkout, imported under its own name."""
    init = Path(path) / "models" / "__init__.py"
    if not init.is_file():
        raise FileNotFoundError(
            f"--official {path}: no models/__init__.py; pass a checkout of "
            "SamsungLabs/geometry-preserving-de"
        )
    spec = importlib.util.spec_from_file_location(
        "official_gp2_models", init, submodule_search_locations=[str(init.parent)]
    )
    package = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = package
    try:
        spec.loader.exec_module(package)
    except ModuleNotFoundError as error:
        raise FileNotFoundError(
            f"--official {path}: its models package needs {error.name!r}, which is not "
            "importable; install its requirements.txt (geffnet==0.9.8, "
            "segmentation_models_pytorch==0.1.0) or put them on PYTHONPATH"
        ) from error
    return package


def official_source(path: Path) -> dict[str, Any]:
    """The official checkout's commit (None outside git) and its dependencies' versions, read
    from the modules it imported."""
    try:
        commit = subprocess.run(["git", "-C", str(path), "rev-parse", "HEAD"], check=True,
                                capture_output=True, text=True).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        commit = None
    versions = {}
    for name in OFFICIAL_DEPENDENCIES:
        if name in sys.modules:
            versions[name] = getattr(sys.modules[name], "__version__", None) or _version_module(
                name
            )
    return {"path": str(path), "commit": commit, "dependencies": versions}


def _version_module(package: str) -> str | None:
    """``package.version.__version__``, where geffnet keeps its version (not re-exported)."""
    try:
        return importlib.import_module(f"{package}.version").__version__
    except (ImportError, AttributeError):
        return None


def official_runner(
    package: Any, name: str, model: nn.Module, image: Tensor
) -> tuple[Runner, Runner]:
    """(official model's runner, its output as gp2 log-depth) with ``model`` given its weights.

    The official networks take the ImageNet-normalised image (their datasets normalise) and
    predict log-disparity; gp2's log-depth is its negative.
    """
    official = getattr(package, OFFICIAL_FACTORIES[name])().to(image.device).eval()
    model.load_state_dict(convert_official_gp2(official.state_dict(), model))
    normalized = (image - model.mean) / model.std
    run = runner(official, normalized, torch.no_grad)
    return run, lambda: -run()
