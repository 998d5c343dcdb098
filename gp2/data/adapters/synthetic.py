"""``synthetic``: procedural scenes with exact metric depth, rendered on the fly or read from disk.

    build_dataset("synthetic", root=None, split="train", num=1000, size=(128, 128), seed=0)
    build_dataset("synthetic", root="data/synthetic", split="test")   # written by make_synthetic.py

``root=None`` renders each sample from its scene seed (no files); ``root=DIR`` reads the layout
of ``gp2.data.synthetic.make_synthetic`` through ``DIR/data_manifests/synthetic/<split>.txt``.
Both give the same samples: images are quantised to 8 bits in both. Native supervision is
metric depth; ``supervision="uts"`` or ``"utss"`` converts it (``utss_source="affine"``:
``a/d + b`` with random ``a, b``), or ``utss_source="stereo"`` matches the rendered stereo pair
with ``gp2.data.stereo`` (realistic stereo noise; pixels failing the left-right check are
invalid). Scene seeds of the
splits are disjoint by construction. Samples add ``normals`` float32 [3,H,W] (camera frame) and
``plane_id`` int64 [1,H,W] (-1 = not a plane).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from gp2.data.base import DepthDataset, RawSample, to_sample
from gp2.data.io import read_image_rgb, read_pfm, read_png_uint16
from gp2.data.manifest import read_manifest, resolve_manifest
from gp2.data.stereo import disparity_from_stereo
from gp2.data.synthetic import FAR_M, KINDS, NEAR_M, scene_config
from gp2.data.synthetic.writer import (  # noqa: F401  (COLUMNS, scene_seed: re-exported)
    COLUMNS,
    PATH_COLUMNS,
    SPLIT_CODES,
    quantise_rgb,
    render_row,
    scene_rows,
    scene_seed,
)
from gp2.registry import DATASETS
from gp2.structures import Sample, Supervision, TargetKind

UTSS_SOURCES = ("affine", "stereo")
DEFAULT_SIZE = (128, 128)


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True)


def _copied(views: RawSample) -> RawSample:
    # Cached arrays are handed out as copies: a caller mutating its sample must not change the
    # scene the next draw of the same index sees.
    return {k: v.copy() if isinstance(v, np.ndarray) else v for k, v in views.items()}


@DATASETS.register("synthetic")
class SyntheticDataset(DepthDataset):
    """Procedural scenes (see the module docstring).

    Args (beyond ``DepthDataset``'s):
        num: number of samples (procedural: required-ish, default 1000; disk: first ``num``).
        size: (height, width) in pixels (disk: must match what was written).
        seed: base seed; with ``split`` it names every scene (disk: taken from the manifest).
        kinds: scene kinds, alternating over samples.
        utss_source: ``"affine"`` or ``"stereo"`` for ``utss`` samples.
        baseline: stereo baseline in metres (``None``: chosen per scene).
        preset, scene: scene diversity (``gp2.data.synthetic.SceneConfig`` preset + overrides).
        stereo: keyword arguments of ``gp2.data.stereo.disparity_from_stereo``.
        geometry: add ``normals`` and ``plane_id`` to samples.
        cache: keep each procedural render in memory after its first use. A CPU run that draws
            every scene several times then renders each once instead of once per draw (the
            random UTS/UTSS conversion is still drawn anew each time, after the cache).
    """

    name = "synthetic"
    supervision = Supervision.METRIC
    target_kind = TargetKind.DEPTH
    columns = COLUMNS
    path_columns = PATH_COLUMNS

    def __init__(
        self,
        root: str | Path | None = None,
        split: str = "train",
        num: int | None = None,
        size: tuple[int, int] | None = None,
        seed: int | None = None,
        kinds: tuple[str, ...] | None = None,
        utss_source: str = "affine",
        baseline: float | None = None,
        preset: str | None = None,
        scene: dict[str, Any] | None = None,
        stereo: dict[str, Any] | None = None,
        geometry: bool = True,
        cache: bool = False,
        **options: Any,
    ) -> None:
        if utss_source not in UTSS_SOURCES:
            raise ValueError(f"utss_source must be one of {UTSS_SOURCES}, got {utss_source!r}")
        self.utss_source, self.stereo_params, self.geometry = utss_source, stereo or {}, geometry
        self.num_requested = num
        self._renders: dict[tuple[str, bool], RawSample] | None = {} if cache else None
        self.settings = {
            "size": None if size is None else tuple(int(v) for v in size),
            "seed": seed,
            "kinds": None if kinds is None else tuple(kinds),
            "preset": preset,
            "scene": scene,
            "baseline": baseline,
        }
        super().__init__(root, split, **options)
        no_right = self.root is not None and any(not row["right"] for row in self.rows)
        if self.utss_source == "stereo" and no_right:
            raise ValueError(
                f"{self.root}: utss_source='stereo' needs right views; re-run "
                f"scripts/make_synthetic.py with --stereo"
            )

    # --- rows: procedural or from the manifest ------------------------------------------------

    def _load_rows(self, manifest, check_files):
        if self.root is None and manifest is None:
            self._resolve_settings({})
            num = 1000 if self.num_requested is None else int(self.num_requested)
            s = self.settings
            return scene_rows(self.split, num, s["seed"], s["kinds"])
        rows = super()._load_rows(manifest, check_files)
        path = resolve_manifest(self.name, self.split, self.root, manifest)
        self._resolve_settings(read_manifest(path).header, source=path)
        if self.num_requested is not None:
            if self.num_requested > len(rows):
                raise ValueError(f"{path}: asked for num={self.num_requested}, has {len(rows)}")
            rows = rows[: self.num_requested]
        return rows

    def _resolve_settings(self, header: dict[str, str], source: Path | None = None) -> None:
        """Fill unset settings from the manifest header (disk) or defaults; a setting passed
        explicitly that disagrees with what was written is an error."""
        written = {
            "size": tuple(int(v) for v in header["size"].split("x")) if "size" in header else None,
            "seed": int(header["seed"]) if "seed" in header else None,
            "kinds": tuple(header["kinds"].split(",")) if "kinds" in header else None,
            "preset": header.get("preset"),
            "scene": json.loads(header["scene"]) if "scene" in header else None,
            "baseline": json.loads(header["baseline"]) if "baseline" in header else None,
        }
        defaults = {"size": DEFAULT_SIZE, "seed": 0, "kinds": KINDS, "preset": "default"}
        for key, value in self.settings.items():
            both = source is not None and value is not None and written[key] is not None
            if both and _canonical(value) != _canonical(written[key]):
                raise ValueError(
                    f"{source}: {key}={value!r} was asked for, but the data was written "
                    f"with {key}={written[key]!r}; drop the option or re-run make_synthetic.py"
                )
            if value is None:
                value = written[key] if written[key] is not None else defaults.get(key)
            self.settings[key] = value
        self.seed = int(self.settings["seed"])  # the base's seed: UTS/UTSS split and factors
        unknown = [k for k in self.settings["kinds"] if k not in KINDS]
        if unknown or not self.settings["kinds"]:
            raise ValueError(f"kinds must be a non-empty subset of {KINDS}, got {unknown}")
        self.scene_config = scene_config(self.settings["preset"], **(self.settings["scene"] or {}))

    @classmethod
    def scan(cls, root: Path, split: str) -> list[dict[str, str]]:
        """Rows of a folder written by make_synthetic.py (if its manifest was lost)."""
        rows = []
        for meta_path in sorted(Path(root).glob(f"{split}/intrinsics/{split}_*.json")):
            sid, meta = meta_path.stem, json.loads(meta_path.read_text())
            right = Path(root) / split / "right" / f"{sid}.png"
            rows.append(
                {
                    "id": sid, "seed": str(meta["seed"]), "kind": meta["kind"],
                    "image": f"{split}/image/{sid}.png", "depth": f"{split}/depth/{sid}.pfm",
                    "intrinsics": f"{split}/intrinsics/{sid}.json",
                    "normals": f"{split}/normals/{sid}.pfm",
                    "plane_id": f"{split}/plane_id/{sid}.png",
                    "right": f"{split}/right/{sid}.png" if right.is_file() else "",
                }
            )  # fmt: skip
        return rows

    # --- reading --------------------------------------------------------------------------------

    def sample_id(self, row: dict[str, str]) -> str:
        return row["id"]

    def render(self, row: dict[str, str], need_right: bool) -> RawSample:
        """The scene of ``row`` rendered (a stereo pair when ``need_right``), images quantised
        to 8 bits as on disk."""
        key = (row["id"], need_right)
        if self._renders is not None and key in self._renders:
            return _copied(self._renders[key])
        size, baseline = self.settings["size"], self.settings["baseline"]
        views = render_row(row, size, self.scene_config, baseline, need_right)
        if self._renders is not None:
            self._renders[key] = _copied(views)
        return views

    def read_views(self, row: dict[str, str], need_right: bool) -> RawSample:
        """Numpy views of one sample: image, depth, mask, intrinsics, normals [H,W,3], plane_id,
        and ``right`` when ``need_right``."""
        if self.root is None:
            return self.render(row, need_right)
        meta = json.loads(self.path(row, "intrinsics").read_text())
        depth = read_pfm(self.path(row, "depth"))
        out = {
            "image": read_image_rgb(self.path(row, "image")),
            "depth": depth,
            "mask": np.isfinite(depth) & (depth > NEAR_M) & (depth < FAR_M),
            "intrinsics": np.asarray(meta["intrinsics"], dtype=np.float64),
            "normals": read_pfm(self.path(row, "normals")),
            "plane_id": read_png_uint16(self.path(row, "plane_id")).astype(np.int64) - 1,
        }
        if need_right:
            out["right"] = read_image_rgb(self.path(row, "right"))
        size = self.settings["size"]
        if out["image"].shape[:2] != tuple(size):
            raise ValueError(f"{self.path(row, 'image')}: size {out['image'].shape[:2]} != {size}")
        return out

    def _geometry(self, views: RawSample) -> RawSample:
        if not self.geometry:
            return {}
        normals = np.ascontiguousarray(views["normals"].transpose(2, 0, 1), dtype=np.float32)
        return {"normals": normals, "plane_id": views["plane_id"].astype(np.int64)[None]}

    def read(self, row: dict[str, str]) -> RawSample:
        views = self.read_views(row, need_right=False)
        return {
            "image": views["image"],
            "target": views["depth"],
            "mask": views["mask"],
            "intrinsics": views["intrinsics"],
            **self._geometry(views),
        }

    def read_stereo(self, row: dict[str, str]) -> RawSample:
        """A UTSS sample: disparity (pixels) matched from the pair, valid where the LR check
        holds."""
        views = self.read_views(row, need_right=True)
        disparity, valid = disparity_from_stereo(
            views["image"], views["right"], **self.stereo_params
        )
        return {
            "image": views["image"],
            "target": disparity,
            "mask": valid & views["mask"],
            "intrinsics": views["intrinsics"],
            **self._geometry(views),
        }

    def _load(self, position: int, supervision: str) -> Sample:
        if self.utss_source != "stereo" or supervision != Supervision.UTSS:
            return super()._load(position, supervision)
        row = self.rows[position]
        return to_sample(
            self.read_stereo(row), TargetKind.DISPARITY, Supervision.UTSS, self.name, row["id"]
        )
