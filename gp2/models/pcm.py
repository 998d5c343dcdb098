"""LeReS point-cloud modules (PCM): focal-length and depth-shift recovery, in pure PyTorch.

The official PCM (LeReS ``spvcnn_classsification.py``, ``test_utils.py``, ``test_shape.py``) is two
torchsparse point-voxel CNNs that each regress one number from the point cloud that a depth map
and a focal length make. This module keeps their inputs, outputs and inference chain and replaces
the sparse CNN by a dense point-plane network (no torchsparse, no custom kernels):

- **Inputs.** Depth normalised the official way (:func:`normalize_depth`:
  ``n = (d - min d + 0.5) / percentile98(d - min d + 0.5)``), a focal length ``f`` in pixels and
  the principal point at the image centre (``u0 = W/2``, ``v0 = H/2``, pixel ``u`` = column index).
  The cloud is ``x = (u - u0) n / f``, ``y = (v - v0) n / f``, ``z = n`` over pixels with
  ``n > 0``. Shift model features: ``(x, y, z)``; focal model: ``(x, y, z, (u-u0)/f, (v-v0)/f)``.
- **Outputs** (what they regress). ``focal_scale`` ``alpha = f_given / f_true`` (so the corrected
  focal is ``f / alpha``; positive by construction, ``exp`` of the head); ``shift``
  ``Delta`` in normalised-depth units, such that ``n - Delta`` is proportional to the true depth.
  Both heads start at the identity (``alpha = 1``, ``Delta = 0``): the last layer is zero-init.
- **Chain** (:meth:`PCM.recover`, official ``reconstruct3D_from_depth``): ``f0`` from a 60° vertical
  FOV; ``f1 = f0 / alpha(n, f0)``; ``Delta = min(shift(n, f1), 0.6)``; ``n' = n - Delta``;
  ``f2 = f1 / alpha(n', f1)``.
- **Network** (:class:`PointPlaneRegressor`). A shared per-point MLP; its features are averaged
  into three orthogonal ``grid x grid`` planes (xy, xz, zy) of the cloud scaled isotropically to the
  unit cube, each run through one shared 2-D CNN and pooled; a PointNet max-pool of deeper point
  features joins them; an MLP regresses one number. Planes keep the shape signal a voxel grid
  gives (wall angles, ground slope vs focal and shift) at 2-D cost. Points are a random subset of
  ``num_points`` valid pixels (a fixed, seeded subset in eval mode), or with ``sampling="voxels"``
  of one point per occupied voxel, the official de-duplication (docs/results.md §5 compares
  them; pixels are kept). With ``normals=True`` each point also carries its surface normal
  (:func:`gp2.geometry.cloud_normals`) and a fourth plane bins the points by it.
- **Training** (not released officially): :func:`pcm_training_pair` turns a depth map with known
  intrinsics into inputs with a known focal error and depth shift; ``gp2.losses.pcm_loss`` is the
  paper's L1 on the recovered factors (registered as loss ``pcm``);
  ``PCM.forward(depth_norm, focal_px)`` returns both predictions. The trainer runs it as the
  ``pcm`` task (``gp2.engine.tasks``, ``configs/pcm_synthetic.yaml``); its checkpoints load with
  :func:`load_pcm`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from gp2.errors import ConfigError
from gp2.fileio import load_torch_file
from gp2.geometry import cloud_normals
from gp2.models.lrn import check_image
from gp2.models.pretrained import wants_weights
from gp2.models.zoo import build_model
from gp2.registry import MODELS

# Official constants (test_shape.py / test_utils.py).
NORMALISE_OFFSET = 0.5
NORMALISE_PERCENTILE = 98.0
INITIAL_FOV_DEG = 60.0
MAX_SHIFT = 0.6
# Floor of the shifted normalised depth in the returned log-depth: pixels the shift pushes to
# or below zero (the official code drops them from the cloud) get this depth instead of -inf.
MIN_SHIFTED_DEPTH = 1e-3


def fov_focal_px(height: int, fov_deg: float = INITIAL_FOV_DEG) -> float:
    """Focal length in pixels of a pinhole camera of vertical field of view ``fov_deg``."""
    return (height / 2.0) / math.tan(math.radians(fov_deg) / 2.0)


def normalize_depth(depth: Tensor, mask: Tensor | None = None) -> Tensor:
    """The official PCM input normalisation, per image: ``(d - min d + 0.5) / p98(...)``.

    Args:
        depth: ``[B,1,H,W]`` positive depth up to scale (any shift).
        mask: bool ``[B,1,H,W]`` valid pixels (default ``depth > 0``); invalid pixels become 0,
            which the point cloud treats as "no point", as the official code does.
    """
    mask = depth > 0 if mask is None else mask
    out = torch.zeros_like(depth)
    for b in range(depth.shape[0]):
        valid = depth[b][mask[b]]
        if valid.numel() == 0:
            raise ValueError(f"image {b} has no valid depth pixel to normalise")
        shifted = valid - valid.min() + NORMALISE_OFFSET
        scale = torch.quantile(shifted.float(), NORMALISE_PERCENTILE / 100.0)
        out[b][mask[b]] = shifted / scale
    return out


def point_cloud(
    depth_norm: Tensor,
    focal_px: Tensor,
    with_rays: bool,
    index: Tensor | None = None,
    principal_px: Tensor | None = None,
    with_normals: bool = False,
) -> tuple[Tensor, Tensor]:
    """Points ``[B,N,C]`` and validity ``[B,N]``: C = 3 (xyz), + 2 with the ray features
    ``(u-u0)/f, (v-v0)/f``, + 3 with the surface normals (:func:`gp2.geometry.cloud_normals`
    of the whole map's cloud, last).

    ``index`` ``[B,N]`` picks pixels (flat ``v * W + u``); default all ``N = H*W`` pixels.
    ``principal_px`` ``[B,2]`` ``(u0, v0)``; default the official image centre ``(W/2, H/2)``.
    Training passes the true one, so that a cropped image's cloud keeps its true geometry.
    """
    height, width = depth_norm.shape[-2:]
    z = depth_norm.flatten(1)
    if index is None:
        index = torch.arange(height * width, device=z.device).expand(len(z), -1)
    normals = []
    if with_normals:
        grid = point_cloud(depth_norm, focal_px, False, None, principal_px)[0]
        unit = cloud_normals(grid.view(-1, height, width, 3), depth_norm[:, 0] > 0)
        normals = unit.flatten(1, 2).gather(1, index[..., None].expand(-1, -1, 3)).unbind(-1)
    z = z.gather(1, index)
    f = focal_px.to(z.dtype).view(-1, 1)
    if principal_px is None:
        u0, v0 = width / 2.0, height / 2.0
    else:
        u0, v0 = (principal_px[:, i].to(z.dtype).view(-1, 1) for i in (0, 1))
    u = (index % width).to(z.dtype) - u0
    v = torch.div(index, width, rounding_mode="floor").to(z.dtype) - v0
    rays = [u / f, v / f]
    features = [rays[0] * z, rays[1] * z, z] + (rays if with_rays else []) + list(normals)
    return torch.stack(features, dim=-1), z > 0


def sample_pixels(
    valid: Tensor, num_points: int, generator: torch.Generator | None = None
) -> Tensor:
    """``[B,num_points]`` flat indices of a random subset of each image's valid pixels
    (``valid`` ``[B,H*W]``), with repeats only when an image has fewer than ``num_points``."""
    picks = []
    for b in range(valid.shape[0]):
        index = valid[b].nonzero().squeeze(1)
        if index.numel() == 0:
            raise ValueError(f"cloud {b} has no valid point (all depths <= 0)")
        picks.append(_draw(index, num_points, generator))
    return torch.stack(picks)


def _draw(index: Tensor, num_points: int, generator: torch.Generator | None) -> Tensor:
    """``num_points`` of ``index``: without replacement when there are enough, else with."""
    if index.numel() >= num_points:
        chosen = torch.randperm(index.numel(), generator=generator)[:num_points]
    else:
        chosen = torch.randint(index.numel(), (num_points,), generator=generator)
    return index[chosen.to(index.device)]


def voxel_representatives(xyz: Tensor, voxel_size: float) -> Tensor:
    """Indices ``[M]`` of one point per occupied voxel of ``xyz`` ``[N,3]`` (the lowest index in
    each): the official de-duplication (``sparse_quantize`` of ``round(xyz / voxel_size)``)."""
    cells = torch.round(xyz / voxel_size).long()
    cells -= cells.amin(dim=0)
    extent = cells.amax(dim=0) + 1
    keys = (cells[:, 0] * extent[1] + cells[:, 1]) * extent[2] + cells[:, 2]
    unique, inverse = torch.unique(keys, return_inverse=True)
    first = torch.full((len(unique),), len(keys), dtype=torch.long, device=xyz.device)
    return first.scatter_reduce_(0, inverse, torch.arange(len(keys), device=xyz.device), "amin")


def sample_voxels(
    points: Tensor,
    valid: Tensor,
    num_points: int,
    voxel_size: float,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Like :func:`sample_pixels`, but drawn from one point per occupied voxel of each full
    cloud ``points`` ``[B,H*W,C]`` (xyz first): the official PCM's input, where near surfaces,
    dense in pixels, count as much as far ones of the same area."""
    picks = []
    for b in range(points.shape[0]):
        index = valid[b].nonzero().squeeze(1)
        if index.numel() == 0:
            raise ValueError(f"cloud {b} has no valid point (all depths <= 0)")
        index = index[voxel_representatives(points[b, index, :3], voxel_size)]
        picks.append(_draw(index, num_points, generator))
    return torch.stack(picks)


class _PointMLP(nn.Module):
    """Shared per-point layers (linear, BN over all points of the batch, ReLU) on ``[B,N,C]``.
    Linear layers on the points, not 1x1 convolutions: the same function, 2x faster on CPU."""

    def __init__(self, widths: list[int]):
        super().__init__()
        self.linears = nn.ModuleList(
            nn.Linear(a, b, bias=False) for a, b in zip(widths, widths[1:])
        )
        self.norms = nn.ModuleList(nn.BatchNorm1d(b) for b in widths[1:])

    def forward(self, points: Tensor) -> Tensor:
        for linear, norm in zip(self.linears, self.norms):
            points = torch.relu(norm(linear(points).flatten(0, 1)).view(*points.shape[:2], -1))
        return points


def _conv_bn_relu(cin: int, cout: int, stride: int) -> list[nn.Module]:
    return [nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU()]


class PointPlaneRegressor(nn.Module):
    """Point cloud ``[B,N,C]`` -> one number per cloud ``[B]`` (see the module docstring).

    The first three channels are the xyz used to place points on the planes; all channels are
    features (raw values, as the official network uses them). With ``orientation``, the last
    three channels are unit normals and a fourth plane bins the points by normal direction
    ``(n_x, n_y)`` (an orientation histogram: the angles between a scene's surfaces, which a
    wrong focal or shift shears, are distances on it); points without a normal are left off it.
    """

    # (x, y) axes of the three planes: image plane, top view, side view.
    PLANES = ((0, 1), (0, 2), (2, 1))

    def __init__(
        self, in_channels: int, width: int = 32, grid: int = 32, orientation: bool = False
    ):
        super().__init__()
        if orientation and in_channels < 6:
            raise ValueError(f"orientation needs xyz + ... + 3 normal channels, got {in_channels}")
        self.grid = grid
        self.orientation = orientation
        self.point_mlp = _PointMLP([in_channels, width, 2 * width])
        self.deep_mlp = _PointMLP([2 * width, 4 * width, 8 * width])
        self.plane_cnn = nn.Sequential(
            *_conv_bn_relu(2 * width, 2 * width, 1),
            *_conv_bn_relu(2 * width, 4 * width, 2),
            *_conv_bn_relu(4 * width, 8 * width, 2),
        )
        planes = len(self.PLANES) + orientation
        self.head = nn.Sequential(
            nn.Linear(8 * width * (planes + 1), 8 * width), nn.ReLU(),
            nn.Linear(8 * width, 1),
        )  # fmt: skip
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)

    def forward(self, points: Tensor) -> Tensor:
        if points.ndim != 3 or points.shape[-1] < 3:
            raise ValueError(f"points must be [B,N,C>=3], got {tuple(points.shape)}")
        features = self.point_mlp(points)  # [B,N,2w]
        cells = self._plane_cells(points)  # [B,P,N]
        channels_first = features.transpose(1, 2)
        planes = torch.cat(
            [self._splat(channels_first, cells[:, p]) for p in range(cells.shape[1])]
        )
        pooled = self.plane_cnn(planes).mean(dim=(2, 3)).split(points.shape[0])  # P x [B,8w]
        global_point = self.deep_mlp(features).amax(dim=1)
        return self.head(torch.cat([*pooled, global_point], dim=1)).squeeze(1)

    def _plane_cells(self, points: Tensor) -> Tensor:
        """Flat cell index ``[B,P,N]`` of each point on each plane: xyz scaled isotropically to
        the unit cube; normals from ``[-1, 1]``, with ``grid * grid`` (no cell) for none."""
        xyz = points[..., :3]
        low = xyz.amin(dim=1, keepdim=True)
        extent = (xyz.amax(dim=1, keepdim=True) - low).amax(dim=2, keepdim=True)
        ijk = ((xyz - low) / extent.clamp_min(1e-6) * self.grid).long().clamp(0, self.grid - 1)
        cells = [ijk[..., a] * self.grid + ijk[..., b] for a, b in self.PLANES]
        if self.orientation:
            normal = points[..., -3:]
            ij = ((normal[..., :2] + 1) / 2 * self.grid).long().clamp(0, self.grid - 1)
            none = normal.abs().sum(-1) == 0
            cells.append(torch.where(none, self.grid**2, ij[..., 0] * self.grid + ij[..., 1]))
        return torch.stack(cells, dim=1)

    def _splat(self, features: Tensor, cells: Tensor) -> Tensor:
        """Mean of the point features falling in each cell: ``[B,C,N]`` -> ``[B,C,R,R]`` (cell
        ``R * R`` collects the points that belong to no cell, and is dropped)."""
        batch, channels, _ = features.shape
        size = self.grid * self.grid + 1
        index = cells[:, None].expand(-1, channels, -1)
        total = features.new_zeros(batch, channels, size).scatter_add_(2, index, features)
        count = features.new_zeros(batch, 1, size).scatter_add_(
            2, cells[:, None], torch.ones_like(features[:, :1])
        )
        mean = (total / count.clamp_min(1.0))[..., :-1]
        return mean.reshape(batch, channels, self.grid, self.grid)


SAMPLINGS = ("pixels", "voxels")
# The official voxel sizes (test_utils.py), in normalised-depth units: focal model, shift model.
FOCAL_VOXEL = 0.005
SHIFT_VOXEL = 0.01


class PCM(nn.Module):
    """The two recovery networks and the official inference chain.

    ``forward(depth_norm, focal_px, principal_px=None) -> {"focal_scale": alpha [B], "shift":
    Delta [B]}`` for the cloud of one normalised depth ``[B,1,H,W]`` and focal ``[B]`` (px): the
    training call. ``sampling`` picks the ``num_points`` input points: ``"pixels"``, a random
    subset of the valid pixels, or ``"voxels"``, a random subset of one point per occupied voxel
    (the official de-duplication, at ``voxel_scale`` x the official voxel sizes).
    """

    def __init__(
        self, num_points: int = 4096, width: int = 32, grid: int = 32, seed: int = 0,
        sampling: str = "pixels", voxel_scale: float = 1.0, normals: bool = False,
    ):  # fmt: skip
        super().__init__()
        if sampling not in SAMPLINGS:
            raise ValueError(f"sampling must be one of {SAMPLINGS}, got {sampling!r}")
        self.num_points = num_points
        self.seed = seed
        self.sampling = sampling
        self.voxel_scale = voxel_scale
        self.normals = normals
        self.shift_model = PointPlaneRegressor(3 + 3 * normals, width, grid, normals)
        self.focal_model = PointPlaneRegressor(5 + 3 * normals, width, grid, normals)

    def _points(
        self, depth_norm: Tensor, focal_px: Tensor, with_rays: bool, principal_px: Tensor | None
    ) -> Tensor:
        # Eval: the same subset every call, so inference is deterministic.
        generator = None if self.training else torch.Generator().manual_seed(self.seed)
        valid = (depth_norm > 0).flatten(1)
        if self.sampling == "pixels":
            index = sample_pixels(valid, self.num_points, generator)
        else:
            cloud = point_cloud(depth_norm, focal_px, False, principal_px=principal_px)[0]
            voxel = self.voxel_scale * (FOCAL_VOXEL if with_rays else SHIFT_VOXEL)
            index = sample_voxels(cloud, valid, self.num_points, voxel, generator)
        return point_cloud(depth_norm, focal_px, with_rays, index, principal_px, self.normals)[0]

    def focal_scale(
        self, depth_norm: Tensor, focal_px: Tensor, principal_px: Tensor | None = None
    ) -> Tensor:
        """``alpha [B] = f_given / f_true``: divide ``focal_px`` by it to correct it."""
        return self.focal_model(self._points(depth_norm, focal_px, True, principal_px)).exp()

    def depth_shift(
        self, depth_norm: Tensor, focal_px: Tensor, principal_px: Tensor | None = None
    ) -> Tensor:
        """``Delta [B]``: ``depth_norm - Delta`` is proportional to the true depth."""
        return self.shift_model(self._points(depth_norm, focal_px, False, principal_px))

    def forward(
        self, depth_norm: Tensor, focal_px: Tensor, principal_px: Tensor | None = None
    ) -> dict[str, Tensor]:
        return {
            "focal_scale": self.focal_scale(depth_norm, focal_px, principal_px),
            "shift": self.depth_shift(depth_norm, focal_px, principal_px),
        }

    def recover(
        self, depth: Tensor, fov_deg: float = INITIAL_FOV_DEG, max_shift: float = MAX_SHIFT
    ) -> dict[str, Tensor]:
        """The LeReS chain on depth ``[B,1,H,W]`` (up to scale and shift; ``<= 0`` = invalid).

        Returns ``depth`` (normalised and shift-corrected, ``[B,1,H,W]``, floored at
        ``MIN_SHIFTED_DEPTH`` where valid, 0 where invalid), ``focal_px`` ``[B]`` in pixels of this
        map, ``shift`` ``[B]`` (normalised units, at most ``max_shift``).
        """
        mask = depth > 0
        n = normalize_depth(depth, mask)
        f0 = torch.full((depth.shape[0],), fov_focal_px(depth.shape[-2], fov_deg), device=n.device)
        f1 = f0 / self.focal_scale(n, f0)
        shift = self.depth_shift(n, f1).clamp(max=max_shift)
        shifted = n - shift.view(-1, 1, 1, 1)
        f2 = f1 / self.focal_scale(torch.where(mask, shifted, torch.zeros_like(n)), f1)
        shifted = torch.where(mask, shifted.clamp_min(MIN_SHIFTED_DEPTH), torch.zeros_like(n))
        return {"depth": shifted, "focal_px": f2, "shift": shift}


def pcm_training_pair(
    depth: Tensor,
    focal_px: Tensor,
    mask: Tensor | None = None,
    *,
    shift_range: tuple[float, float] = (-0.25, 0.8),
    scale_range: tuple[float, float] = (0.6, 1.25),
    generator: torch.Generator | None = None,
) -> dict[str, Tensor]:
    """PCM inputs with a known focal error and depth shift, from true depth and focal.

    The official normalisation erases any added shift (it subtracts the minimum), so the only
    freedom an affine-invariant prediction leaves is its scale ``s``: ``n = normalize(s d)`` and
    ``n - Delta = s d / (s q + 0.5)`` with ``Delta = (0.5 - s m) / (s q + 0.5)``, ``m = min d``,
    ``q = p98(d - m)``. We draw ``Delta`` (clipped to what a positive ``s`` can reach,
    ``-m/q < Delta < 1``), solve ``s = 0.5 (1 - Delta) / (Delta q + m)`` and draw
    ``alpha = f_given / f_true``. The default ranges are the LeReS paper's as recalled, not
    re-checked against it (docs/design.md §10).

    Args:
        depth: ``[B,1,H,W]`` true depth (metric, or any scale); mask: valid pixels (``depth > 0``).
        focal_px: ``[B]`` true focal in pixels of this map (``K[0,0]``).

    Returns:
        ``depth_norm [B,1,H,W]`` and ``focal_px [B]`` (the perturbed inputs for ``PCM.forward``),
        targets ``focal_scale [B]`` and ``shift [B]``, and ``depth_scale`` ``s`` ``[B]`` (the
        affine-invariant "prediction" ``s d`` whose official normalisation is ``depth_norm``).
    """
    mask = depth > 0 if mask is None else mask
    batch = depth.shape[0]
    uniform = torch.rand(2, batch, generator=generator).to(depth.device)
    shifts, norms, scales = [], [], []
    for b in range(batch):
        valid = depth[b][mask[b]]
        low = valid.min()
        spread = torch.quantile(valid - low, NORMALISE_PERCENTILE / 100.0).clamp_min(1e-6)
        lo = max(shift_range[0], float(-0.95 * low / spread))
        hi = min(shift_range[1], 0.95)
        shift = lo + (hi - lo) * uniform[0, b]
        scale = 0.5 * (1 - shift) / (shift * spread + low)
        norms.append(normalize_depth((depth[b : b + 1] * scale), mask[b : b + 1]))
        shifts.append(shift)
        scales.append(scale)
    focal_scale = scale_range[0] + (scale_range[1] - scale_range[0]) * uniform[1]
    return {
        "depth_norm": torch.cat(norms),
        "focal_px": focal_px * focal_scale,
        "focal_scale": focal_scale,
        "shift": torch.stack(shifts),
        "depth_scale": torch.stack(scales),
    }


PCM_NAME = "pcm"


@MODELS.register(PCM_NAME)
def build_pcm(pretrained: str | None = None, **options: Any) -> PCM:
    """A :class:`PCM` carrying ``config = {"name": "pcm", **options}``, like a built model, so that
    the trainer's checkpoints rebuild it (:func:`load_pcm`). Registered as model ``pcm``, though a
    PCM maps normalised depth and a focal to two numbers, not an image to log-depth: the image
    contracts exempt it (``gp2.models.NOT_IMAGE_MODELS``). It has no pretrained weights:
    ``pretrained`` must ask for none."""
    if wants_weights(pretrained):
        raise ConfigError(
            f"model.pretrained={pretrained}: the PCM has no pretrained weights; set "
            f"model.pretrained=none"
        )
    pcm = PCM(**options)
    pcm.config = {"name": PCM_NAME, **options}
    return pcm


def load_pcm(path: str | Path) -> PCM:
    """The PCM of a ``pcm`` training run's checkpoint (``last.pt``, ``best.pt``), in eval mode."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"PCM checkpoint {str(path)!r} does not exist; train one with "
            f"`python scripts/train.py --config pcm_synthetic` (runs/pcm_synthetic/last.pt)"
        )
    checkpoint = load_torch_file(path, "PCM checkpoint")
    config = dict(checkpoint.get("model_config", {})) if isinstance(checkpoint, dict) else {}
    if config.pop("name", None) != PCM_NAME:
        raise ValueError(
            f"{path} is not a PCM checkpoint (its model_config names {config or 'nothing'}); "
            f"give the last.pt of a task.name=pcm training run"
        )
    pcm = build_pcm(**config)
    pcm.load_state_dict(checkpoint["model"])
    return pcm.eval()


class LeReSPCM(nn.Module):
    """A depth network followed by the PCM chain; predicts the shift-corrected log-depth.

    ``forward(image [B,3,H,W] RGB in [0,1]) -> log_depth [B,1,H,W]``: log of the normalised,
    shift-corrected depth (still up to one scale). :meth:`infer` also returns the focal length in
    pixels of the input image and the shift. The depth network is any gp2 model
    (``leres_resnext101`` by default); its depth is ``exp(log_depth)``, which for the official
    LeReS output is exactly the official ``d - min d + 0.01``.
    """

    output_space = "log_depth"

    def __init__(
        self, depth_model: nn.Module, pcm: PCM, fov_deg: float = INITIAL_FOV_DEG,
        max_shift: float = MAX_SHIFT,
    ):  # fmt: skip
        super().__init__()
        self.depth_model = depth_model
        self.pcm = pcm
        self.fov_deg = fov_deg
        self.max_shift = max_shift
        self.config: dict[str, Any] = {}

    @property
    def channels_last(self) -> bool:
        return getattr(self.depth_model, "channels_last", False)

    @channels_last.setter
    def channels_last(self, value: bool) -> None:
        if hasattr(self.depth_model, "channels_last"):
            self.depth_model.channels_last = value

    def infer(self, image: Tensor) -> dict[str, Tensor]:
        """``depth``/``log_depth`` ``[B,1,H,W]``, ``focal_px`` ``[B]``, ``shift`` ``[B]``."""
        check_image(image)
        depth = self.depth_model(image).exp()
        out = self.pcm.recover(depth, self.fov_deg, self.max_shift)
        out["log_depth"] = torch.log(out["depth"].clamp_min(MIN_SHIFTED_DEPTH))
        return out

    def forward(self, image: Tensor) -> Tensor:
        return self.infer(image)["log_depth"]


@MODELS.register("leres_pcm")
def leres_pcm(
    pretrained: str | None = None,
    depth_model: str = "leres_resnext101",
    num_points: int = 4096,
    width: int = 32,
    grid: int = 32,
    fov_deg: float = INITIAL_FOV_DEG,
    max_shift: float = MAX_SHIFT,
) -> LeReSPCM:
    """LeReS + PCM: ``depth_model`` (a registered preset; ``pretrained`` goes to its backbone)
    followed by focal -> shift -> focal recovery. The PCM starts at the identity until trained."""
    net = build_model(depth_model, pretrained=pretrained)
    return LeReSPCM(net, PCM(num_points, width, grid), fov_deg, max_shift)
