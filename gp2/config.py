"""Typed, strict experiment configs loaded from YAML (docs/design.md §7).

A config file is YAML whose top-level sections mirror :class:`Config` (``data``, ``model``,
``task``, ``loss``, ``optim``, ``train``, ``eval``). An experiment built on top of training (the
demo's side-by-side runs) reads its own section from the tree of :func:`load_tree` and hands
the rest to :func:`from_dict`, so the core schema knows no experiment.

``_base_: [a.yaml, ...]`` (paths relative to the file) is merged first, the file on top: mappings
merge key by key, everything else is replaced. Command-line overrides are dotted ``key=value``
pairs whose values are parsed as YAML and then typed by the schema, e.g. ``train.max_steps=200``
or ``data.roots.megadepth=/data/md``.

Every unknown key is an error naming the key, the file that set it and the closest valid key;
a value of the wrong type is an error naming the key and the expected type.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar

import yaml

from gp2.errors import ConfigError, capped
from gp2.fileio import write_text_atomic
from gp2.provenance import provenance_lines

REPO_ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = REPO_ROOT / "configs"
DATA_ROOT_ENV = "GP2_DATA_ROOT"

Precision = Literal["fp32", "bf16", "fp16"]
SectionT = TypeVar("SectionT")


def _section(cls):
    return dataclasses.dataclass(frozen=True, kw_only=True)(cls)


@_section
class DatasetSpec:
    """One dataset of a training mixture or one evaluation set."""

    name: str
    """Registered dataset adapter name (``gp2.data.dataset_names()``)."""
    split: str = "train"
    """Manifest split."""
    root: str | None = None
    """This entry's folder, overriding ``data.roots`` (two folders of one adapter in a mix)."""
    weight: float = 1.0
    """Relative sampling probability within the mixture, in (0, inf)."""
    options: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Extra keyword arguments of ``build_dataset`` (supervision, uts_ratio, num, size, ...)."""
    protocol: str | None = None
    """Evaluation protocol name (``gp2.evaluation.PROTOCOLS``); eval sets only."""
    max_samples: int | None = None
    """Evaluate on at most this many samples (>= 1, or null for all); eval sets only."""


@_section
class DataConfig:
    """The training mixture, its augmentation and the loader."""

    train: tuple[DatasetSpec, ...]
    """Datasets of the mixture; each picked with probability weight / sum(weights)."""
    roots: dict[str, str | None] = dataclasses.field(default_factory=dict)
    """Dataset name -> folder as extracted (null: needs no root, e.g. procedural synthetic).
    Datasets not listed use $GP2_DATA_ROOT/<name>."""
    crop_size: tuple[int, int] = (384, 384)
    """Training crop (H, W) in pixels; positive multiples of 32."""
    hflip: float = 0.5
    """Probability of a horizontal flip, in [0, 1]."""
    transform: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Further keyword arguments of ``build_train_transform`` (scale/color jitter, ...)."""
    num_workers: int = 0
    """DataLoader worker processes per rank, >= 0 (0: load in the training process)."""
    loader_timeout_s: float = 600.0
    """With workers: a batch that takes longer than this many seconds stops the training with
    an error naming the worker and its state (stopped, waiting on the disk, ...), in [0, inf)
    (0: wait forever)."""
    on_error: Literal["skip", "raise"] = "skip"
    """Unreadable training sample: skip it (and count it) or raise."""
    max_skip_fraction: float = 0.01
    """Abort when more than this share of a dataset's samples could not be read, in [0, 1]."""


@_section
class ModelConfig:
    """Which registered model to build (``gp2.models.model_names()``)."""

    name: str
    """Model preset, e.g. ``lite0_lrn``, ``b5_lrn``, ``small_lrn``, ``leres_resnext101``."""
    pretrained: str | None = None
    """The encoder's initial weights (checked where the model is built, gp2.models.pretrained):
    ``none`` (or null, the default): random init, on purpose; ``imagenet``: the ImageNet-1k
    weights recorded for the encoder (the paper recipes': those the official models started
    from), fetched by timm into its hub cache on first use; ``timm:<name>.<tag>``: any timm
    pretrained weights of the encoder's architecture; or a path to a local weights file in
    timm's layout (.pth/.pt/.bin/.safetensors/.ckpt), the way to run offline. Any other value
    is an error listing these."""
    options: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Extra keyword arguments of ``build_model``."""
    channels_last: bool = True
    """Train the network on channels_last (NHWC) activations, the model's layout switch: on CPU
    the 5x5 max-pools of the LRN decoder run ~3x faster that way, on GPUs the convolutions do.
    Weights keep the default layout (converting them too changes float rounding)."""
    sync_bn: bool = False
    """Under multi-GPU DDP, BatchNorm statistics over the global batch (SyncBatchNorm)."""


@_section
class LossConfig:
    """The training loss (``gp2.losses.build_loss``)."""

    name: str = "gp2"
    """Registered loss: ``gp2``, ``uts_only``, ``utss_only``, ``midas_ssi``, ``leres``, ..."""
    options: dict[str, Any] = dataclasses.field(default_factory=dict)
    """Extra keyword arguments of ``build_loss``."""
    min_valid: int = 10
    """Images with fewer valid pixels do not count in the batch mean (>= 0)."""


@_section
class OptimConfig:
    """Optimizer, learning-rate schedule and gradient clipping."""

    name: str = "lookahead_radam"
    """Registered optimizer (``gp2.engine.optim.OPTIMIZERS``, timm's names): ``lookahead_radam``,
    ``sgd``, ``adamw``, ..."""
    lr: float = 1e-3
    """Peak learning rate, in (0, inf)."""
    weight_decay: float = 0.0
    """Weight decay (not applied to biases and norm layers), in [0, inf)."""
    momentum: float = 0.9
    """Momentum (SGD only), in [0, 1)."""
    grad_clip: float = 0.0
    """Clip the global gradient norm to this value, in [0, inf) (0: off)."""
    scheduler: str = "constant"
    """Learning-rate schedule after warm-up (``gp2.engine.optim.SCHEDULES``): ``constant``,
    ``cosine``, ``multistep``."""
    warmup_steps: int = 0
    """Linear warm-up steps from ``warmup_start`` x lr to lr (>= 0)."""
    warmup_start: float = 0.1
    """Warm-up start as a fraction of lr, in [0, 1]."""
    milestones: tuple[int, ...] = ()
    """Steps at which ``multistep`` multiplies the lr by ``decay`` (each >= 1)."""
    decay: float = 0.1
    """Multiplicative lr decay at each milestone, in (0, 1]."""
    min_lr_ratio: float = 0.0
    """Final lr of ``cosine`` as a fraction of lr, in [0, 1]."""


@_section
class TrainConfig:
    """The step loop, precision, checkpoints and logging."""

    max_steps: int
    """Optimizer steps to train for, >= 1 (the loop counts steps, not epochs)."""
    run_dir: str
    """Output folder: config.yaml, last.pt, best.pt, step_*.pt, tensorboard events."""
    batch_size: int = 24
    """Global batch size, >= 1 (split evenly across DDP ranks)."""
    seed: int = 0
    """Seed of model init, sampler and augmentation (each rank adds its rank), in [0, 2**63)."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """auto: CUDA when available."""
    num_threads: int = 0
    """torch intra-op CPU threads of the training process, >= 0 (0: torch's default)."""
    precision: Precision = "fp32"
    """Autocast dtype; fp16 adds a GradScaler. Losses always run in fp32."""
    log_every: int = 50
    """Steps between scalar logs (>= 0). Only these steps read the device: the loss terms, the
    gradient norm and the non-finite flags wait there (docs/design.md §7), so a skipped step is
    counted, and ``max_consecutive_nonfinite`` aborts, up to ``log_every - 1`` steps late (at
    most 1000 when ``log_every`` is 0 or larger; checkpoints and the end of the run read them
    too). The logged numbers and the abort message are those of the step it happened at."""
    image_every: int = 1000
    """Steps between tensorboard image logs, >= 0 (0: off)."""
    save_every: int = 1000
    """Steps between checkpoints, >= 0 (0: none; last.pt is also written at the end and on
    SIGTERM/SIGINT)."""
    keep_last: int = 3
    """How many step_*.pt checkpoints to keep besides last.pt and best.pt, >= 0 (0: none)."""
    resume: str = "auto"
    """auto: continue from run_dir/last.pt if it exists (or, when it is missing or corrupt,
    the newest readable step_*.pt of the same run); never: start a new run, refused when
    run_dir holds one (a run directory holds one run's history); archive: move the run files
    already there into run_dir/archive/<time>/, then start a new run; or a .pt path."""
    resume_changes: Literal["refuse", "allow"] = "refuse"
    """A resumed checkpoint recorded another config (beyond run length and logging): refuse,
    listing the changed keys, or allow and apply the new settings (the new lr goes into the
    optimizer)."""
    max_consecutive_nonfinite: int = 20
    """Abort after this many consecutive steps with a non-finite loss or gradient, >= 1 (each
    such step leaves the weights as they were; noticed at the next log, see ``log_every``)."""
    stop_check_every: int = 10
    """Under DDP, steps between the ranks' agreement on a SIGTERM/SIGINT (an all-reduce the
    host waits for), >= 1: a signal ends the run at the next multiple. One process checks its
    own flag every step, at no cost, and also stops a wait for data at once."""
    progress: bool = True
    """Show a tqdm progress bar (rank 0)."""


@_section
class EvalConfig:
    """Periodic validation; keeps best.pt by ``best_metric``."""

    sets: tuple[DatasetSpec, ...] = ()
    """Evaluation datasets (with ``protocol``)."""
    every: int = 0
    """Steps between validations, >= 0 (0: only after the last step)."""
    best_metric: str = "scale/delta1_err"
    """``<alignment>/<metric>`` (alignment ``scale`` or ``scale_shift``) averaged over the sets;
    lower is better."""
    batch_size: int = 1
    """Evaluation batch size, >= 1."""
    short_side: int = 384
    """Network input: the image's shorter side is resized to this (a positive multiple of
    32)."""


@_section
class TaskConfig:
    """What the trainer optimises (``gp2.engine.tasks.TASKS``)."""

    name: str = "depth"
    """``depth``: the depth network and the depth losses; ``pcm``: the LeReS point-cloud module
    on true depth with known intrinsics (``model.name: pcm``, ``loss.name: pcm``)."""
    options: dict[str, Any] = dataclasses.field(default_factory=dict)
    """The task's own settings (``pcm``: ``shift_range``, ``scale_range``, ``eval_seed``)."""


@_section
class Config:
    """A whole experiment."""

    data: DataConfig
    model: ModelConfig
    train: TrainConfig
    task: TaskConfig = dataclasses.field(default_factory=TaskConfig)
    loss: LossConfig = dataclasses.field(default_factory=LossConfig)
    optim: OptimConfig = dataclasses.field(default_factory=OptimConfig)
    eval: EvalConfig = dataclasses.field(default_factory=EvalConfig)

    def __post_init__(self) -> None:
        _check_consistency(self)


# --- loading ---------------------------------------------------------------------------------


def find_config(name_or_path: str | Path) -> Path:
    """A path as given, else ``configs/NAME`` or ``configs/NAME.yaml``."""
    candidates = [Path(name_or_path), CONFIG_DIR / str(name_or_path)]
    candidates.append(CONFIG_DIR / f"{name_or_path}.yaml")
    for path in candidates:
        if path.is_file():
            return path
    known = sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))
    close = difflib.get_close_matches(Path(str(name_or_path)).stem, known, n=1)
    hint = f" Did you mean {close[0]!r}?" if close else ""
    raise ConfigError(f"config {capped(str(name_or_path))} not found in . or {CONFIG_DIR}.{hint}")


def load_config(name_or_path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """Load, merge bases, apply ``key=value`` overrides and validate into a :class:`Config`."""
    return from_dict(*load_tree(name_or_path, overrides))


def load_tree(
    name_or_path: str | Path, overrides: list[str] | tuple[str, ...] = ()
) -> tuple[dict[str, Any], dict[str, str]]:
    """The merged YAML tree with the overrides applied, not yet validated, and ``{dotted key:
    the file (or "command line") that set it}`` for error messages."""
    tree, origins = _load_tree(find_config(name_or_path), stack=())
    for item in overrides:
        key, value = parse_override(item)
        _set_dotted(tree, key, value)
        origins[key] = "command line"
        for end in range(1, key.count(".") + 1):
            origins.setdefault(".".join(key.split(".")[:end]), "command line")
    return tree, origins


def from_dict(tree: dict[str, Any], origins: dict[str, str] | None = None) -> Config:
    """Validate a plain mapping (as read from YAML) into a :class:`Config`."""
    return _convert(tree, Config, "", origins or {})


def section_from_dict(tree: dict[str, Any], cls: type[SectionT], key: str) -> SectionT:
    """Validate the mapping at ``key`` into the frozen dataclass ``cls``, as strictly as the
    built-in sections (an unknown key or a wrong type is a :class:`ConfigError` naming it)."""
    return _convert(tree, cls, key, {})


def to_dict(obj: Any) -> Any:
    """A config (or section) as plain YAML-safe data: dicts, lists, str, numbers, None."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def with_overrides(cfg: Config, overrides: list[str] | tuple[str, ...]) -> Config:
    """A copy of ``cfg`` with dotted ``key=value`` overrides applied and validated."""
    tree = to_dict(cfg)
    for item in overrides:
        key, value = parse_override(item)
        _set_dotted(tree, key, value)
    return from_dict(tree, {key: "override" for key, _ in map(parse_override, overrides)})


def save_config(cfg: Config, path: str | Path, notes: list[str] | tuple[str, ...] = ()) -> None:
    """Write the config atomically, headed by comments: the code and package versions it ran
    with (:mod:`gp2.provenance`) and ``notes`` (e.g. the weights loaded). ``load_config`` reads
    the file back into the same config."""
    lines = ["resolved gp2 config", *provenance_lines(), *notes]
    header = "".join(f"# {line}\n" for line in lines)
    write_text_atomic(Path(path), header + yaml.safe_dump(to_dict(cfg), sort_keys=False))


def dataset_entries(cfg: Config) -> list[tuple[str, DatasetSpec]]:
    """``(key, spec)`` of every dataset the config names: ``data.train.I``, ``eval.sets.I``."""
    return [
        (f"{key}.{i}", spec)
        for key, specs in (("data.train", cfg.data.train), ("eval.sets", cfg.eval.sets))
        for i, spec in enumerate(specs)
    ]


def with_resolved_roots(cfg: Config) -> Config:
    """``cfg`` with the folder of every dataset it names written into ``data.roots`` (found by
    :func:`resolve_root`), so that a saved config names the data it ran on, whatever
    environment variable pointed there."""
    roots = dict(cfg.data.roots)
    for key, spec in dataset_entries(cfg):
        if spec.root is None:
            roots[spec.name] = resolve_root(cfg.data, spec, key)
    data = dataclasses.replace(cfg.data, roots=roots)
    return dataclasses.replace(cfg, data=data)


def parse_override(item: str) -> tuple[str, Any]:
    """``"train.max_steps=200"`` -> ``("train.max_steps", 200)``; the value is parsed as YAML."""
    key, sep, raw = item.partition("=")
    if not sep or not key.strip():
        raise ConfigError(
            f"override {capped(item)} is not of the form key=value (e.g. train.max_steps=200)"
        )
    return key.strip(), yaml.safe_load(raw) if raw.strip() else None


def resolve_root(
    cfg: DataConfig, dataset: str | DatasetSpec, key: str = "data.train"
) -> str | None:
    """The folder of ``dataset``: the spec's own ``root``, then ``data.roots``, then
    ``$GP2_DATA_ROOT/<dataset>``. A dataset mapped to null in ``data.roots`` needs no folder
    (procedural data). ``key`` (``data.train.0``, ``eval.sets.1``) names the entry in errors."""
    spec = dataset if isinstance(dataset, DatasetSpec) else DatasetSpec(name=dataset)
    if spec.root is not None:
        return _existing_root(spec, spec.root, key)
    if spec.name in cfg.roots:
        root = cfg.roots[spec.name]
    elif os.environ.get(DATA_ROOT_ENV):
        root = str(Path(os.environ[DATA_ROOT_ENV]) / spec.name)
    else:
        raise ConfigError(
            f"{key} ({spec.name}) has no root: set data.roots.{spec.name}=DIR or "
            f"{DATA_ROOT_ENV} (root = ${DATA_ROOT_ENV}/{spec.name}), then list it with "
            f"`python scripts/make_manifest.py {spec.name} --root DIR --split {spec.split}`"
            f"{_eval_hint(key)}"
        )
    return root if root is None else _existing_root(spec, root, key)


def _existing_root(spec: DatasetSpec, root: str, key: str) -> str:
    if not Path(root).is_dir():
        raise ConfigError(
            f"{key} ({spec.name}): root {root} is not a folder; download and extract the "
            f"dataset there (or set data.roots.{spec.name}=DIR), then run `python "
            f"scripts/make_manifest.py {spec.name} --root {root} --split {spec.split}`"
            f"{_eval_hint(key)}"
        )
    return root


def _eval_hint(key: str) -> str:
    return "; or train without validation: eval.sets=[]" if key.startswith("eval.") else ""


# --- internals -------------------------------------------------------------------------------


def _load_tree(path: Path, stack: tuple[Path, ...]) -> tuple[dict[str, Any], dict[str, str]]:
    path = path.resolve()
    if path in stack:
        raise ConfigError(f"{path}: _base_ cycle through {' -> '.join(map(str, stack))}")
    try:
        tree = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}".replace("\n", " ")) from None
    if not isinstance(tree, dict):
        raise ConfigError(f"{path}: a config must be a mapping of sections")
    bases = tree.pop("_base_", [])
    bases = [bases] if isinstance(bases, str) else bases
    merged: dict[str, Any] = {}
    origins: dict[str, str] = {}
    for base in bases:
        if not (path.parent / base).is_file():
            raise ConfigError(f"{path}: _base_ {base!r} not found (no file {path.parent / base})")
        base_tree, base_origins = _load_tree(path.parent / base, stack + (path,))
        merged = _merge(merged, base_tree)
        origins.update(base_origins)
    merged = _merge(merged, tree)
    origins.update({key: str(path) for key in _leaf_keys(tree)})
    return merged, origins


def _merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _leaf_keys(tree: Any, prefix: str = "") -> list[str]:
    if not isinstance(tree, dict):
        return [prefix]
    keys = [prefix] if prefix else []
    for key, value in tree.items():
        keys += _leaf_keys(value, f"{prefix}.{key}" if prefix else str(key))
    return keys


def _set_dotted(tree: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    node: Any = tree
    for part in parts[:-1]:
        if isinstance(node, list):
            node = node[_list_index(node, part, key)]
        else:
            node = node.setdefault(part, {})
            if not isinstance(node, (dict, list)):
                raise ConfigError(f"override {key}: {part!r} is not a section")
    if isinstance(node, list):
        node[_list_index(node, parts[-1], key)] = value
    else:
        node[parts[-1]] = value


def _list_index(node: list, part: str, key: str) -> int:
    if not part.isdigit() or int(part) >= len(node):
        raise ConfigError(f"override {key}: {part!r} is not an index below {len(node)}")
    return int(part)


def _where(key: str, origins: dict[str, str]) -> str:
    parts = key.split(".")
    for end in range(len(parts), 0, -1):
        origin = origins.get(".".join(parts[:end]))
        if origin:
            return origin
    return "the config"


def _type_name(hint: Any) -> str:
    if isinstance(hint, type):
        return hint.__name__
    return str(hint).replace("typing.", "")


def _convert(value: Any, hint: Any, key: str, origins: dict[str, str]) -> Any:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if dataclasses.is_dataclass(hint):
        return _convert_section(value, hint, key, origins)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for arg in (a for a in args if a is not type(None)):
            try:
                return _convert(value, arg, key, origins)
            except ConfigError:
                continue
        raise _type_error(key, hint, value, origins)
    if origin is Literal:
        if not isinstance(value, (str, int, float, bool, type(None))) or value not in args:
            text = value if isinstance(value, str) else ""
            close = difflib.get_close_matches(text[:200], [str(a) for a in args], n=1)
            hint_text = f" Did you mean {close[0]!r}?" if close else ""
            raise ConfigError(
                f"{key}: {capped(value)} is not one of {list(args)} ({_where(key, origins)})."
                f"{hint_text}"
            )
        return value
    if origin is tuple:
        return _convert_tuple(value, hint, key, origins)
    if origin is dict:
        if not isinstance(value, dict):
            raise _type_error(key, hint, value, origins)
        return {str(k): _convert(v, args[1], f"{key}.{k}", origins) for k, v in value.items()}
    return _convert_scalar(value, hint, key, origins)


def _convert_scalar(value: Any, hint: Any, key: str, origins: dict[str, str]) -> Any:
    if hint is float and isinstance(value, str):
        try:  # PyYAML reads "1e-3" (no dot) as a string
            return float(value)
        except ValueError:
            pass
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if hint in (int, float, str, bool) and type(value) is hint:
        return value
    raise _type_error(key, hint, value, origins)


def _convert_tuple(value: Any, hint: Any, key: str, origins: dict[str, str]) -> tuple:
    args = typing.get_args(hint)
    if not isinstance(value, (list, tuple)):
        raise _type_error(key, hint, value, origins)
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(_convert(v, args[0], f"{key}.{i}", origins) for i, v in enumerate(value))
    if len(value) != len(args):
        raise _type_error(key, hint, value, origins)
    return tuple(_convert(v, a, f"{key}.{i}", origins) for i, (v, a) in enumerate(zip(value, args)))


def _convert_section(value: Any, cls: type, key: str, origins: dict[str, str]) -> Any:
    if not isinstance(value, dict):
        raise _type_error(key or "config", cls, value, origins)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for name in value:
        if name not in fields:
            full = f"{key}.{name}" if key else str(name)
            full = full if len(full) <= 200 else full[:197] + "..."  # a key is user data too
            close = difflib.get_close_matches(str(name)[:200], list(fields), n=1, cutoff=0.5)
            hint = f" Did you mean {(key + '.' if key else '') + close[0]!r}?" if close else ""
            raise ConfigError(
                f"unknown config key {full!r} in {_where(full, origins)}.{hint} "
                f"Valid keys{' of ' + key if key else ''}: {', '.join(fields)}"
            )
    kwargs = {}
    for name, field in fields.items():
        full = f"{key}.{name}" if key else name
        if name in value:
            kwargs[name] = _convert(value[name], hints[name], full, origins)
        elif field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
            raise ConfigError(
                f"missing config key {full!r} ({_type_name(hints[name])}) in {key or 'the config'}"
            )
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{key or 'config'}: {err}") from None


def _type_error(key: str, hint: Any, value: Any, origins: dict[str, str]) -> ConfigError:
    return ConfigError(
        f"config key {key!r} ({_where(key, origins)}) must be {_type_name(hint)}, "
        f"got {type(value).__name__} {capped(value)}"
    )


# Allowed ranges of the numeric keys: (low, high, low open, high open); None is unbounded.
# Each value must also be finite (NaN and inf slip through comparisons or poison the run).
_RANGES: dict[str, tuple[float | None, float | None, bool, bool]] = {
    "data.hflip": (0, 1, False, False),
    "data.num_workers": (0, None, False, False),
    "data.loader_timeout_s": (0, None, False, False),
    "data.max_skip_fraction": (0, 1, False, False),
    "loss.min_valid": (0, None, False, False),
    "optim.lr": (0, None, True, False),
    "optim.weight_decay": (0, None, False, False),
    "optim.momentum": (0, 1, False, True),
    "optim.grad_clip": (0, None, False, False),
    "optim.warmup_steps": (0, None, False, False),
    "optim.warmup_start": (0, 1, False, False),
    "optim.decay": (0, 1, True, False),
    "optim.min_lr_ratio": (0, 1, False, False),
    "train.max_steps": (1, None, False, False),
    "train.batch_size": (1, None, False, False),
    "train.seed": (0, 2**63, False, True),
    "train.num_threads": (0, None, False, False),
    "train.log_every": (0, None, False, False),
    "train.image_every": (0, None, False, False),
    "train.save_every": (0, None, False, False),
    "train.keep_last": (0, None, False, False),
    "train.max_consecutive_nonfinite": (1, None, False, False),
    "train.stop_check_every": (1, None, False, False),
    "eval.every": (0, None, False, False),
    "eval.batch_size": (1, None, False, False),
}


def _interval(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    if high is None:
        return f"> {low}" if low_open else f">= {low}"
    return f"{'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"


def check_range(key: str, value: float, low: float | None, high: float | None,
                low_open: bool = False, high_open: bool = False) -> None:  # fmt: skip
    """``ConfigError`` naming ``key`` and its allowed range unless ``value`` is finite and in
    it (``None`` bounds are open ends)."""
    ok = math.isfinite(value)
    ok = ok and (low is None or (value > low if low_open else value >= low))
    ok = ok and (high is None or (value < high if high_open else value <= high))
    if not ok:
        finite = "finite and " if isinstance(value, float) else ""
        raise ConfigError(
            f"{key} must be {finite}{_interval(low, high, low_open, high_open)}, got {value!r}"
        )


def _check_consistency(cfg: Config) -> None:
    """Range and cross-field checks: each message names the key and its allowed values."""
    if not cfg.data.train:
        raise ConfigError("data.train is empty: list at least one dataset")
    for key, bounds in _RANGES.items():
        section, name = key.split(".")
        check_range(key, getattr(getattr(cfg, section), name), *bounds)
    for key, specs in (("data.train", cfg.data.train), ("eval.sets", cfg.eval.sets)):
        for i, spec in enumerate(specs):
            check_range(f"{key}.{i}.weight ({spec.name})", spec.weight, 0, None, True)
            if spec.max_samples is not None:
                check_range(f"{key}.{i}.max_samples ({spec.name})", spec.max_samples, 1, None)
    for key, sizes in (
        ("data.crop_size", cfg.data.crop_size),
        ("eval.short_side", (cfg.eval.short_side,)),
    ):
        if any(size <= 0 or size % 32 for size in sizes):
            value = sizes if len(sizes) > 1 else sizes[0]
            raise ConfigError(f"{key} must be positive multiples of 32, got {value}")
    for i, milestone in enumerate(cfg.optim.milestones):
        check_range(f"optim.milestones.{i}", milestone, 1, None)
    if list(cfg.optim.milestones) != sorted(set(cfg.optim.milestones)):
        raise ConfigError(
            f"optim.milestones must increase strictly, got {list(cfg.optim.milestones)}"
        )
    if cfg.optim.scheduler == "multistep" and not cfg.optim.milestones:
        raise ConfigError("optim.scheduler=multistep needs optim.milestones (steps)")
