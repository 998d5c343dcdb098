"""Where predictions come from: a model run at network resolution, or files of any method; and
prediction files on disk (docs/design.md §6).

A :class:`Predictor` maps a list of (border-cropped) samples to one map per sample, at any
resolution, in the space the caller declares, framing its :class:`~gp2.evaluation.scoring.Frame`.
Files live at ``DIR/<dataset>/<id>.{npz,npy,pfm,png}``. :class:`PredictionWriter` writes what
the evaluator scored, at the cropped GT size, as ``.npz``: ``prediction`` (float32, the
evaluation's space) and ``disparity`` (float32, the network's disparity resized in disparity, which
the scale-and-shift scores and ``shift_cost`` are fitted to: no single map in another
space can carry it), so that :func:`file_predictor` reproduces every column of a run exactly.
A one-map file (``.npy``/``.pfm``/``.png``, or an ``.npz`` without ``disparity``: another
method's output, or a gp2 run saved before the ``.npz``) is scored from that map alone, its
disparity derived from it; :func:`file_predictor` warns once per dataset that its scale-and-shift
columns then replay a gp2 run only approximately.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import Tensor

from gp2.data.io import read_pfm, read_png_uint16
from gp2.errors import SampleReadError
from gp2.evaluation.scoring import Frame, as_framed
from gp2.fileio import atomic_path
from gp2.models.inference import DEFAULT_MAX_PIXELS, check_network_size, network_input_size
from gp2.models.lrn import input_multiple
from gp2.paths import check_relative_name, contained
from gp2.structures import PredictionSpace, Sample

PREDICTION_SUFFIXES = (".npz", ".npy", ".pfm", ".png")
SAVED_KEYS = ("prediction", "disparity")  # the arrays of a saved .npz; disparity optional
PredictFn = Callable[[list[Sample]], list[Tensor]]


@dataclass(frozen=True)
class Predictor:
    """``predict(samples) -> [map [h,w] or [1,h,w] per sample]``, each framing ``frame``."""

    predict: PredictFn
    frame: Frame = Frame.SAMPLE

    def __call__(self, samples: list[Sample]) -> list[Tensor]:
        return self.predict(samples)


def as_predictor(predictor: Predictor | PredictFn) -> Predictor:
    """``predictor`` itself, or a plain function taken to frame the samples it is given."""
    return predictor if isinstance(predictor, Predictor) else Predictor(predictor)


# --- a model -------------------------------------------------------------------------------------


def resize_image(image: Tensor, size: tuple[int, int]) -> Tensor:
    """RGB ``[3,H,W]`` in [0,1] -> ``[3,h,w]`` with cv2 bilinear, as the official eval."""
    if tuple(image.shape[-2:]) == tuple(size):
        return image
    array = image.permute(1, 2, 0).cpu().numpy()
    resized = cv2.resize(array, (size[1], size[0]), interpolation=cv2.INTER_LINEAR)
    return torch.from_numpy(np.ascontiguousarray(resized)).permute(2, 0, 1)


def model_predictor(
    model: torch.nn.Module,
    device: str = "cpu",
    short_side: int = 384,
    max_pixels: int | None = DEFAULT_MAX_PIXELS,
) -> Predictor:
    """Run ``model`` (``forward(image [B,3,h,w]) -> [B,1,h,w]`` in its ``output_space``) on each
    sample's image resized to :func:`~gp2.models.inference.network_input_size` (cv2 bilinear);
    the outputs stay at network resolution (the scoring upsamples them). Samples of one size
    share a forward. A network input above ``max_pixels`` is refused before any resizing
    (``None``: no cap)."""

    def predict(samples: list[Sample]) -> list[Tensor]:
        sizes = [
            network_input_size(*s["image"].shape[-2:], short_side, input_multiple(model))
            for s in samples
        ]
        for sample, size in zip(samples, sizes):
            check_network_size(tuple(sample["image"].shape[-2:]), size, max_pixels)
        images = [resize_image(s["image"], size) for s, size in zip(samples, sizes)]
        groups = [images] if len(set(sizes)) == 1 else [[image] for image in images]
        outputs: list[Tensor] = []
        with torch.inference_mode():
            for group in groups:
                batch = torch.stack(group).to(device=device, dtype=torch.float32)
                outputs.extend(model(batch).float())
        return outputs

    return Predictor(predict, Frame.SAMPLE)


def model_space(model: torch.nn.Module) -> PredictionSpace:
    """The space a model predicts: its ``output_space`` (default log depth)."""
    return PredictionSpace(getattr(model, "output_space", PredictionSpace.LOG_DEPTH))


# --- files ---------------------------------------------------------------------------------------


def read_prediction_file(path: Path) -> Tensor:
    """One saved prediction as float32 ``[H,W]``: ``.npz`` (``prediction``, plus ``disparity``
    when saved: then a :class:`~gp2.evaluation.scoring.FramedPrediction` carrying it), ``.npy``,
    ``.pfm`` or 16-bit ``.png``."""
    disparity = None
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as saved:
            if SAVED_KEYS[0] not in saved.files:
                raise ValueError(f"{path}: an .npz prediction needs a {SAVED_KEYS[0]!r} array")
            array = saved[SAVED_KEYS[0]]
            disparity = saved[SAVED_KEYS[1]] if SAVED_KEYS[1] in saved.files else None
    elif path.suffix == ".npy":
        array = np.load(path, allow_pickle=False)
    elif path.suffix == ".pfm":
        array = read_pfm(path)
    elif path.suffix == ".png":
        array = read_png_uint16(path)
    else:
        raise ValueError(f"{path}: unsupported prediction format; use {PREDICTION_SUFFIXES}")
    values = _float_map(array)
    return values if disparity is None else as_framed(values, _float_map(disparity))


def _float_map(array: np.ndarray) -> Tensor:
    return torch.from_numpy(np.ascontiguousarray(array, dtype=np.float32)).squeeze()


def prediction_path(directory: str | Path, dataset: str, sample_id: str, suffix: str) -> Path:
    """``directory/<dataset>/<id><suffix>``, contained in ``directory`` (``gp2.paths``): an id
    such as ``../x`` or a symlink out of the folder is a ``PathEscapeError``."""
    check_relative_name(sample_id, f"sample id of {dataset}")
    return contained(directory, f"{dataset}/{sample_id}{suffix}", f"prediction of {dataset}")


def find_prediction_file(directory: Path, dataset: str, sample_id: str) -> Path:
    """``directory/<dataset>/<id>`` with the first suffix found; an error naming the sample."""
    check_relative_name(sample_id, f"sample id of {dataset}")
    base = Path(directory) / dataset / sample_id
    for suffix in PREDICTION_SUFFIXES:
        if base.with_name(base.name + suffix).is_file():
            return prediction_path(directory, dataset, sample_id, suffix)
    raise FileNotFoundError(
        f"sample {dataset}/{sample_id}: no prediction file {base}"
        f"{{{','.join(PREDICTION_SUFFIXES)}}}; every sample of the split needs one"
    )


def write_prediction_file(
    path: str | Path, values: Tensor, disparity: Tensor | None = None
) -> Path:
    """A prediction map ``[H,W]`` and, when given, its ``disparity`` (same size), as a float32
    ``.npz`` of :data:`SAVED_KEYS`, atomically."""
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"{path}: predictions are saved as .npz")
    arrays = {SAVED_KEYS[0]: values} | ({} if disparity is None else {SAVED_KEYS[1]: disparity})
    as_numpy = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in arrays.items()}
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        np.savez(handle, **as_numpy)
    return path


def file_predictor(directory: str | Path, dataset: str) -> Predictor:
    """Read ``directory/<dataset>/<id>.{npz,npy,pfm,png}`` for each sample. Saved maps frame the
    dataset's image as served (``Frame.SERVED``: uncropped), at any resolution; a map with the
    cropped GT size is taken as it is (what :class:`PredictionWriter` writes). Files without a
    disparity map are scored from their one map, with one warning per dataset (see the module
    docstring)."""
    warned = False

    def predict(samples: list[Sample]) -> list[Tensor]:
        nonlocal warned
        out = []
        for sample in samples:
            path = find_prediction_file(Path(directory), dataset, sample["id"])
            try:
                values = read_prediction_file(path)
            except (OSError, ValueError, SampleReadError) as err:
                raise ValueError(
                    f"sample {dataset}/{sample['id']}: cannot read {path}: {err}"
                ) from err
            if getattr(values, "disparity", None) is None and not warned:
                warned = True
                warnings.warn(
                    ONE_MAP_WARNING.format(folder=Path(directory) / dataset), stacklevel=2
                )
            out.append(values)
        return out

    return Predictor(predict, Frame.SERVED)


ONE_MAP_WARNING = (
    "{folder}: prediction files with one map and no disparity: their scale_shift columns and "
    "shift_cost use the map's own disparity (right for another method's map; for a gp2 "
    "log-depth map saved before .npz, only close to the run's own scores)"
)


class PredictionWriter:
    """Saves each scored prediction (``[1,1,H,W]`` at the cropped GT size, as the evaluator
    scored it, with the disparity it carries) to ``directory/<dataset>/<id>.npz``; a consumer of
    the evaluation loop, which gives it :class:`~gp2.evaluation.scoring.FramedPrediction` maps."""

    def __init__(self, directory: str | Path, dataset: str) -> None:
        self.directory, self.dataset = Path(directory), dataset
        self.folder = self.directory / dataset
        self.num_written = 0

    def reset(self) -> None:
        self.num_written = 0

    def process(self, sample: Sample, prediction: Tensor) -> None:
        path = prediction_path(self.directory, self.dataset, sample["id"], ".npz")
        disparity = getattr(prediction, "disparity", None)
        if disparity is None:
            raise ValueError(
                f"sample {sample['id']}: PredictionWriter needs the framed prediction of the "
                "evaluation loop (gp2.evaluation.scoring.frame_prediction), which carries its "
                "disparity"
            )
        values = prediction.as_subclass(Tensor)
        write_prediction_file(path, values[0, 0], disparity.as_subclass(Tensor)[0, 0])
        self.num_written += 1

    def evaluate(self) -> dict[str, int]:
        return {"num_saved": self.num_written}


# --- what a run scores ---------------------------------------------------------------------------


@dataclass(frozen=True)
class PredictionSource:
    """What an evaluation scores: ``model`` (in eval mode, predicting its ``output_space``) run
    at ``short_side`` with network inputs above ``max_pixels`` refused, or the files of any
    method under ``directory`` (``DIR/<dataset>/<id>.*``) in ``space``."""

    model: torch.nn.Module | None = None
    directory: Path | None = None
    space: PredictionSpace | str | None = None
    short_side: int = 384
    max_pixels: int | None = DEFAULT_MAX_PIXELS

    def __post_init__(self) -> None:
        if (self.model is None) == (self.directory is None):
            raise ValueError("a prediction source is a model or a folder of predictions")
        if self.directory is not None and self.space is None:
            raise ValueError(f"predictions in {self.directory} need their space")

    @property
    def output_space(self) -> PredictionSpace:
        """The space the predictions are in."""
        return model_space(self.model) if self.model is not None else PredictionSpace(self.space)

    def predictor(self, dataset: str, device: str | torch.device = "cpu") -> Predictor:
        """The predictor of benchmark ``dataset``: the model on ``device``, or its files."""
        if self.model is not None:
            return model_predictor(self.model, device, self.short_side, self.max_pixels)
        return file_predictor(self.directory, dataset)
