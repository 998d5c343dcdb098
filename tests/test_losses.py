"""Known values, brute-force references, bad input and the registry of gp2.losses."""

import math

import pytest
import torch

from gp2 import losses
from gp2.losses import build_loss, depth_loss_names, reduce_batch

# --- brute-force per-image references: a loop over images, plain torch ops on valid pixels ----


def _norm_std(x, eps=1e-6):
    return (x - x.mean()) / torch.sqrt(x.var(unbiased=False) + eps**2)


def ref_uts(l, d, m):
    r = l[m] - torch.log(d[m])
    return (r - r.median()).abs().mean()


def ref_utss(l, disp, m):
    return (_norm_std(torch.exp(-l[m])) - _norm_std(disp[m])).abs().mean()


def ref_gp2(l, t, m, uts):
    if uts:
        return ref_uts(l, t, m) + ref_utss(l, 1.0 / t, m)
    return ref_utss(l, t, m)


def _norm_mad(x):
    med = x.median()
    return (x - med) / (x - med).abs().mean()


def ref_midas_ssi(l, disp, m, trim=0.2):
    res = (_norm_mad(torch.exp(-l[m])) - _norm_mad(disp[m])).abs()
    keep = math.floor((1 - trim) * res.numel())
    return res.sort().values[:keep].sum() / (2 * res.numel())


def ref_grad(residual, m, scales=4, step=1):
    """Pixel-by-pixel loop over each scale's valid neighbour pairs."""
    total = 0.0
    for k in range(scales):
        r, v = residual[0, :: 2**k, :: 2**k], m[0, :: 2**k, :: 2**k]
        acc = 0.0
        for y in range(r.shape[0]):
            for x in range(r.shape[1]):
                if x + step < r.shape[1] and v[y, x] and v[y, x + step]:
                    acc = acc + (r[y, x + step] - r[y, x]).abs()
                if y + step < r.shape[0] and v[y, x] and v[y + step, x]:
                    acc = acc + (r[y + step, x] - r[y, x]).abs()
        if v.sum() > 0:
            total = total + acc / v.sum()
    return torch.as_tensor(total, dtype=torch.float32)


def ref_midas_grad(l, disp, m):
    res = torch.zeros_like(l)
    res[m] = _norm_mad(torch.exp(-l[m])) - _norm_mad(disp[m])
    return ref_grad(res, m)


def ref_megadepth(l, d, m):
    res = torch.zeros_like(l)
    res[m] = l[m] - torch.log(d[m])
    return ref_grad(res, m)


def ref_silog(l, d, m, lam=1.0):
    g = l[m] - torch.log(d[m])
    return (g**2).mean() - lam * g.mean() ** 2


def _ilnr_norm(g, trim=0.1):
    ordered = g.sort().values
    low = math.floor(trim * g.numel())
    kept = ordered[low : g.numel() - low]
    return (g - kept.mean()) / (kept.std(unbiased=False) + 1e-8)


def ref_ilnr(p, g, m):
    gh, pv = _ilnr_norm(g[m]), p[m]
    return (gh - pv).abs().mean() + (torch.tanh(gh / 100) - torch.tanh(pv / 100)).abs().mean()


def ref_msgil(p, g, m):
    res = torch.zeros_like(p)
    res[m] = p[m] - _ilnr_norm(g[m])
    return ref_grad(res, m, step=2)


def per_image(ref, *maps, flags=None):
    b = maps[0].shape[0]
    args = [[x[i] for x in maps] + ([flags[i]] if flags is not None else []) for i in range(b)]
    return torch.stack([torch.as_tensor(ref(*a), dtype=torch.float32) for a in args])


def make_batch(seed=0, b=4, h=9, w=11, keep=0.75):
    g = torch.Generator().manual_seed(seed)
    depth = torch.rand(b, 1, h, w, generator=g) * 9 + 1
    log_depth = torch.log(depth) + 0.3 * torch.randn(b, 1, h, w, generator=g)
    mask = torch.rand(b, 1, h, w, generator=g) < keep
    is_uts = torch.arange(b) % 2 == 0
    return log_depth, depth, mask, is_uts


# --- brute-force equality ------------------------------------------------------------------------

CASES = [
    (losses.uts_loss, ref_uts),
    (losses.utss_loss, ref_utss),
    (losses.midas_ssi_loss, ref_midas_ssi),
    (losses.midas_gradient_loss, ref_midas_grad),
    (losses.megadepth_gradient_loss, ref_megadepth),
    (losses.silog_loss, ref_silog),
    (losses.ilnr_loss, ref_ilnr),
    (losses.msgil_loss, ref_msgil),
]


@pytest.mark.parametrize(("fn", "ref"), CASES, ids=lambda c: getattr(c, "__name__", ""))
def test_matches_brute_force_reference(fn, ref):
    l, d, m, _ = make_batch(1)
    assert torch.allclose(fn(l, d, m), per_image(ref, l, d, m), rtol=1e-4, atol=1e-5)


def test_gp2_matches_reference_and_mixture_definition():
    l, t, m, u = make_batch(2)
    got = losses.gp2_loss(l, t, m, u)
    assert torch.allclose(got, per_image(ref_gp2, l, t, m, flags=u), rtol=1e-4, atol=1e-5)
    expect = torch.where(u, losses.uts_loss(l, t, m), 0.0) + losses.utss_loss(
        l, torch.where(u.view(-1, 1, 1, 1), 1 / t, t), m
    )
    assert torch.allclose(got, expect, atol=1e-6)


def test_midas_total_is_ssi_plus_half_gradient():
    l, d, m, _ = make_batch(3)
    expect = losses.midas_ssi_loss(l, d, m) + 0.5 * losses.midas_gradient_loss(l, d, m)
    assert torch.allclose(losses.midas_loss(l, d, m), expect, atol=1e-6)


# --- MiDaS's trimmed sum, its top-k sized from the shape alone ----------------------------------


@pytest.mark.parametrize("trim", [0.0, 1e-9, 0.1, 0.2, 0.3, 1 / 3, 0.5, 0.9, 0.999999, 1.0])
def test_the_static_top_k_size_bounds_every_drop_count(trim):
    from gp2.losses import midas

    kept = midas.kept_count(torch.arange(1001), trim).tolist()
    assert kept == [math.floor((1 - trim) * c) for c in range(1001)]  # as the references
    for n in (0, 1, 2, 7, 90, 1000, 384 * 384):
        count = torch.arange(n + 1)
        largest_drop = int((count - midas.kept_count(count, trim)).max())
        assert largest_drop <= midas.drop_bound(n, trim) <= largest_drop + 2, n


def ref_trimmed_abs_sum(residual, valid, trim):
    """Each image's valid ``|residual|`` sorted ascending, the smallest floor((1-trim)M) summed."""
    kept = []
    for r, v in zip(residual, valid):
        magnitude = r[v].abs().double().sort().values
        kept.append(magnitude[: math.floor((1 - trim) * magnitude.numel())].sum())
    return torch.stack(kept)


@pytest.mark.parametrize("trim", [0.0, 0.2, 0.3, 0.5, 0.9, 0.999999, 1.0])
@pytest.mark.parametrize(("h", "w"), [(1, 1), (1, 5), (7, 9), (48, 64)])
def test_trimmed_abs_sum_matches_sorting_each_image(trim, h, w):
    """Images all valid, none valid (exactly 0), 3 valid and about 60% valid, in one batch; the
    dropped residuals and the invalid pixels get exactly zero gradient."""
    from gp2.losses import midas

    g = torch.Generator().manual_seed(h * w)
    valid = torch.zeros(4, 1, h * w, dtype=torch.bool)
    valid[0] = True
    valid[2, 0, torch.randperm(h * w, generator=g)[:3]] = True
    valid[3] = torch.rand(1, h * w, generator=g) < 0.6
    valid = valid.view(4, 1, h, w)
    residual = torch.randn(4, 1, h, w, generator=g).requires_grad_(True)
    got = midas.trimmed_abs_sum(residual, valid, trim)
    assert got.dtype == torch.float32 and got[1] == 0
    # The full sum minus the largest rounds like the full sum: measured <= 2.1e-7 of it.
    full = (residual.abs() * valid).sum(dim=(1, 2, 3)).double()
    error = (got.double() - ref_trimmed_abs_sum(residual.detach(), valid, trim)).abs()
    assert (error <= 4e-7 * full).all(), (error / full).max()
    got.sum().backward()
    magnitude = torch.where(valid, residual.detach().abs(), math.inf).flatten(1)
    keep = midas.kept_count(valid.sum(dim=(1, 2, 3)), trim)
    ranks = magnitude.argsort(dim=1).argsort(dim=1).view_as(residual)
    kept = ranks < keep.view(-1, 1, 1, 1)
    assert torch.equal(residual.grad, torch.where(kept, residual.detach().sign(), 0.0))


def test_silog_lambda_one_equals_pairwise_form():
    l, d, m, _ = make_batch(4, b=1, h=5, w=6)
    g = l[m] - torch.log(d[m])
    pairwise = ((g[:, None] - g[None, :]) ** 2).sum() / (2 * g.numel() ** 2)
    assert torch.allclose(losses.silog_loss(l, d, m)[0], pairwise, atol=1e-6)


def test_uts_known_value():
    # residuals 0, 1, 2 -> median 1 -> mean |r - 1| = 2/3
    l = torch.tensor([0.0, 1.0, 2.0]).view(1, 1, 1, 3)
    m = torch.ones_like(l, dtype=torch.bool)
    assert torch.allclose(
        losses.uts_loss(l, torch.ones_like(l), m, min_valid=1), torch.tensor(2 / 3)
    )


def test_the_losses_use_the_one_masked_median_of_geometry():
    from gp2 import geometry
    from gp2.losses import core, midas

    assert core.masked_median is geometry.masked_median is midas.masked_median
    l, _, m, _ = make_batch(12, b=5, h=7, w=8, keep=0.5)
    m[3] = False
    dirty = torch.where(m, l, torch.tensor(float("nan")))  # NaN where invalid: never read
    got = geometry.masked_median(dirty, m)
    expected = [float(l[i][m[i]].median()) if m[i].any() else 0.0 for i in range(5)]
    assert got.tolist() == expected  # exactly torch.median's lower median per image


@pytest.mark.parametrize("name", ["gp2", "midas", "silog", "leres"])
def test_a_built_loss_owns_min_valid_and_reduces_with_it(name):
    l, d, m, u = make_batch(21, b=4)
    m[1] = False
    m[1, 0, 0, :7] = True  # 7 valid pixels: counted with min_valid 5, not with 10
    for min_valid in (5, 10):
        loss = build_loss(name, min_valid=min_valid)
        assert loss.min_valid == min_valid and loss.config["min_valid"] == min_valid
        per_image, terms = loss(l, d, m, u)
        assert torch.equal(loss.reduce(per_image, m), reduce_batch(per_image, m, min_valid))
        for per_term in terms.values():
            assert torch.equal(loss.reduce(per_term, m), reduce_batch(per_term, m, min_valid))
    assert build_loss(name).min_valid == 10


@pytest.mark.parametrize("rows", ["all_uts", "no_uts"])
def test_batches_of_one_supervision_kind(rows):
    l, d, m, _ = make_batch(13)
    is_uts = torch.full((4,), rows == "all_uts")
    for name in depth_loss_names():
        x = l.clone().requires_grad_(True)
        total, terms = build_loss(name)(x, d, m, is_uts)
        reduce_batch(total, m).backward()  # must work even when every term is 0
        assert torch.isfinite(x.grad).all(), name
        if rows == "no_uts" and name in ("uts_only", "silog", "ilnr", "megadepth_grad"):
            assert torch.equal(total, torch.zeros(4)) and torch.equal(x.grad, torch.zeros_like(x))


def gathered_on_rows(fn, rows, *maps, **kwargs):
    """``on_rows`` as it was: ``fn`` on the gathered selected images only (reads ``rows`` on the
    host), exact zeros still in the graph when none is selected."""
    if bool(rows.all()):
        return fn(*maps, **kwargs)
    if not bool(rows.any()):
        never = torch.zeros_like(maps[0], dtype=torch.bool)
        return torch.where(never, maps[0].float(), 0.0).sum(dim=(1, 2, 3))
    index = rows.nonzero().squeeze(1)
    values = fn(*(x.index_select(0, index) for x in maps), **kwargs)
    return values.new_zeros(rows.shape[0]).index_copy(0, index, values)


def gathered_gp2_terms(log_depth, target, mask, is_uts, min_valid, eps, names=("uts", "utss")):
    """``gp2_terms`` as it was: L_UTS on the gathered prepared fields of the UTS rows."""
    p = losses.core.prepare(log_depth, target, mask, is_uts, min_valid)
    out = {}
    if "uts" in names:
        uts = lambda *fields: losses.core.uts_term(losses.core.Prepared(*fields))  # noqa: E731
        out["uts"] = gathered_on_rows(uts, is_uts, *p)
    if "utss" in names:
        out["utss"] = losses.core.utss_term(p, losses.core.disparity_target(p, is_uts), eps)
    return out


def _terms_and_gradient(name, l, t, m, u, cotangent):
    x = l.clone().requires_grad_(True)
    seeded = {"seed": 0} if name in ("leres", "edge_ranking") else {}
    options = {"msgil_weight": 0.5} if name == "leres" else {}
    _, terms = build_loss(name, **seeded, **options)(x, t, m, u)
    sum((cotangent[i] * terms[k]).sum() for i, k in enumerate(sorted(terms))).backward()
    return terms, x.grad


@pytest.mark.parametrize("rows", ["TFTF", "FTTF", "TFFF", "TTTT", "FFFF"])
def test_on_rows_equals_the_gathered_computation_exactly(monkeypatch, rows):
    """Every registered loss, with ``on_rows`` and ``only_rows`` computing every image (the
    others on an empty mask), gives the terms and gradient of gathering the selected images,
    bit for bit, also where a depth term would take the log of a non-positive disparity."""
    l, d, m, _ = make_batch(31, b=4, h=16, w=16)
    u = torch.tensor([c == "T" for c in rows])
    rows4 = u.view(-1, 1, 1, 1)
    target = torch.where(rows4, d, 0.5 / d - 0.3)  # disparity rows: shifted, some <= 0
    assert u.all() or (target[~u][m[~u]] <= 0).any()
    target = torch.where(m, target, math.nan)  # junk at masked pixels
    cotangent = torch.randn(4, 4, generator=torch.Generator().manual_seed(0))
    for name in depth_loss_names():
        terms, grad = _terms_and_gradient(name, l, target, m, u, cotangent)
        with monkeypatch.context() as patch:
            patch.setattr(losses.core, "on_rows", gathered_on_rows)
            patch.setattr(losses.registered, "on_rows", gathered_on_rows)
            patch.setattr(losses.registered, "gp2_terms", gathered_gp2_terms)
            old_terms, old_grad = _terms_and_gradient(name, l, target, m, u, cotangent)
        assert terms.keys() == old_terms.keys(), name
        for key in terms:
            assert torch.equal(terms[key], old_terms[key]), (name, key)
        assert torch.equal(grad, old_grad) and torch.isfinite(grad).all(), name


def _log_l2(pred, target, mask):
    """A loss that keeps only the masked-pixel contract: no positivity check of its own."""
    target = torch.where(mask, target, 1.0)
    return torch.where(mask, (pred - torch.log(target)) ** 2, 0.0).sum(dim=(1, 2, 3))


def _prepared_log_l2(p):
    """The same on prepared inputs (whose valid pixels may hold a disparity <= 0)."""
    return ((p.log_depth - torch.log(p.target)) ** 2 * p.weight).sum(dim=(1, 2, 3))


def _on_rows_variants(path):
    """``{library, gathered, output_masked}``: ``(rows, l, t, m) -> [B]`` for one path."""
    if path == "on_rows":
        return {
            "library": lambda u, l, t, m: losses.core.on_rows(_log_l2, u, l, t, m),
            "gathered": lambda u, l, t, m: gathered_on_rows(_log_l2, u, l, t, m),
            "output_masked": lambda u, l, t, m: torch.where(u, _log_l2(l, t, m), 0.0),
        }
    prepare = lambda l, t, m: losses.core.prepare(l, t, m, False, 1)  # noqa: E731
    term = lambda *fields: _prepared_log_l2(losses.core.Prepared(*fields))  # noqa: E731
    return {
        "library": lambda u, *x: _prepared_log_l2(losses.core.only_rows(prepare(*x), u)),
        "gathered": lambda u, *x: gathered_on_rows(term, u, *prepare(*x)),
        "output_masked": lambda u, *x: torch.where(u, _prepared_log_l2(prepare(*x)), 0.0),
    }


@pytest.mark.parametrize("path", ["on_rows", "only_rows"])
def test_the_unselected_images_never_compute_a_term(path):
    """The unselected rows go in switched off: a log of a negative disparity there, which a
    ``where`` on the output would leave as a NaN gradient, never happens."""
    l, d, m, _ = make_batch(32, b=4, h=8, w=8)
    u = torch.tensor([True, False, True, False])
    target = torch.where(u.view(-1, 1, 1, 1), d, -d)
    values, grads = {}, {}
    for name, fn in _on_rows_variants(path).items():
        x = l.clone().requires_grad_(True)
        values[name] = fn(u, x, target, m)
        values[name].sum().backward()
        grads[name] = x.grad
    assert torch.equal(values["library"], values["gathered"])
    assert torch.equal(values["library"], values["output_masked"])
    assert torch.equal(grads["library"], grads["gathered"]) and torch.all(grads["library"][~u] == 0)
    assert torch.isnan(grads["output_masked"][~u]).any()  # what masking the output alone gives


# --- ranking loss ------------------------------------------------------------------------------


def test_ranking_prefers_the_target_order_and_is_zero_on_a_flat_scene():
    _, d, m, _ = make_batch(5, b=2, h=24, w=24, keep=0.9)
    gen = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    good = losses.edge_ranking_loss(5 * torch.log(d), d, m, generator=gen())
    bad = losses.edge_ranking_loss(-5 * torch.log(d), d, m, generator=gen())
    assert torch.all(good < 0.2) and torch.all(bad > 2.0)
    flat = torch.full_like(d, 3.0)
    zero = losses.edge_ranking_loss(torch.zeros_like(d), flat, m, generator=gen())
    assert torch.equal(zero, torch.zeros(2))


def test_ranking_uses_the_image_edges_when_given():
    m = torch.ones(1, 1, 8, 64, dtype=torch.bool)
    image = torch.zeros(1, 3, 8, 64)
    image[..., 32:] = 1.0  # one vertical edge, >= 30 px (the largest step) from the borders
    a, b, ok = losses.leres.edge_guided_pairs(image[:, :1], m, 64, torch.Generator())
    a, b = a[0, : 3 * 64], b[0, : 3 * 64]  # the edge pairs
    # The gradient points along +x: each edge pair lies on one row, and the middle pair (b, c)
    # straddles the edge.
    assert torch.equal(a // 64, b // 64) and ok.all()
    mid_a, mid_b = (a % 64).view(64, 3)[:, 1], (b % 64).view(64, 3)[:, 1]
    assert torch.all(mid_a < 32) and torch.all(mid_b >= 32)


def test_sobel_matches_conv2d_sobel():
    guide = torch.rand(2, 1, 9, 7, generator=torch.Generator().manual_seed(3))
    kx = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]])
    kernel = torch.stack((kx, kx.t())).unsqueeze(1)
    g = torch.nn.functional.conv2d(
        torch.nn.functional.pad(guide, (1,) * 4, mode="replicate"), kernel
    )
    _, angle = losses.leres.sobel_edges(guide)
    assert torch.allclose(angle, torch.atan2(g[:, 1:], g[:, :1]), atol=1e-5)


# --- bad input -----------------------------------------------------------------------------------


def test_shape_and_dtype_errors_name_the_argument():
    l, d, m, u = make_batch()
    with pytest.raises(ValueError, match="mask"):
        losses.uts_loss(l, d, m.float())
    with pytest.raises(ValueError, match="depth"):
        losses.uts_loss(l, d[:, :, :-1], m)
    with pytest.raises(ValueError, match="disparity"):
        losses.utss_loss(l, d[:2], m)
    with pytest.raises(ValueError, match="log_depth"):
        losses.gp2_loss(l[:, 0], d, m, u)
    with pytest.raises(ValueError, match="is_uts"):
        losses.gp2_loss(l, d, m, u.float())
    with pytest.raises(ValueError, match="is_uts"):
        build_loss("gp2")(l, d, m, u[:2])
    with pytest.raises(ValueError, match="mask"):
        losses.gp2_loss(l, d, m[:, :, :3], u)


@pytest.mark.parametrize("name", depth_loss_names())
def test_few_valid_pixels_give_exact_zero_and_zero_gradient(name):
    l, d, m, u = make_batch(7)
    m = m.clone()
    m[1] = False
    m[1, 0, 0, :5] = True  # 5 < min_valid = 10
    l = l.clone().requires_grad_(True)
    total, terms = build_loss(name, min_valid=10)(l, d, m, u)
    assert total[1].item() == 0.0 and all(v[1].item() == 0.0 for v in terms.values())
    total.sum().backward()
    assert torch.all(l.grad[1] == 0) and torch.isfinite(l.grad).all()


def test_constant_target_gives_finite_loss_and_gradient():
    l, d, m, u = make_batch(8)
    flat = torch.full_like(d, 2.0)
    l = l.clone().requires_grad_(True)
    for name in depth_loss_names():
        total, _ = build_loss(name)(l, flat, m, u)
        assert torch.isfinite(total).all(), name
        total.sum().backward()
        assert torch.isfinite(l.grad).all(), name
        l.grad = None


def test_nonpositive_depth_inside_the_mask_is_ignored():
    l, d, m, _ = make_batch(9)
    dirty = torch.where(torch.rand_like(d) < 0.1, torch.tensor(-1.0), d)
    assert torch.allclose(losses.uts_loss(l, dirty, m), losses.uts_loss(l, d, m & (dirty > 0)))


def test_reduce_batch_averages_counted_images_and_never_nans():
    per = torch.tensor([1.0, 2.0, 3.0], requires_grad=True)
    m = torch.zeros(3, 1, 4, 4, dtype=torch.bool)
    m[0], m[2] = True, True
    assert reduce_batch(per, m).item() == 2.0
    empty = reduce_batch(per, torch.zeros_like(m))
    assert empty.item() == 0.0
    empty.backward()
    assert torch.equal(per.grad, torch.zeros(3))
    with pytest.raises(ValueError, match="mask"):
        reduce_batch(per, m[:2])


def test_float32_under_autocast():
    l, d, m, u = make_batch(10)
    low = l.to(torch.bfloat16)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got = losses.gp2_loss(low, d, m, u)
        total, _ = build_loss("leres", seed=0)(low, d, m, u)
    assert got.dtype == torch.float32 and total.dtype == torch.float32
    assert torch.equal(got, losses.gp2_loss(low.float(), d, m, u))


# --- registry ------------------------------------------------------------------------------------


def test_registry_lists_required_names_and_misses_helpfully():
    required = {"gp2", "uts_only", "utss_only", "midas", "midas_ssi", "megadepth_grad", "silog"}
    assert required | {"leres", "ilnr", "edge_ranking", "msgil"} <= set(depth_loss_names())
    with pytest.raises(KeyError, match="Did you mean 'gp2'.*Known losss?: .*silog"):
        build_loss("gp3")
    with pytest.raises(ValueError, match="prediction"):
        build_loss("leres", prediction="disparity")


def test_registered_terms_match_the_functions():
    l, d, m, u = make_batch(11)
    total, terms = build_loss("gp2")(l, d, m, u)
    assert set(terms) == {"uts", "utss"}
    assert torch.allclose(total, losses.gp2_loss(l, d, m, u), atol=1e-6)
    total, terms = build_loss("uts_only")(l, d, m, u)
    assert set(terms) == {"uts"} and torch.equal(total[~u], torch.zeros(2))
    assert torch.allclose(total[u], losses.uts_loss(l, d, m)[u])
    total, terms = build_loss("midas")(l, d, m, u)
    disp = torch.where(u.view(-1, 1, 1, 1), 1 / d, d)
    assert torch.allclose(total, losses.midas_loss(l, disp, m), atol=1e-5)
    total, terms = build_loss("silog")(l, d, m, u)
    assert torch.allclose(total[u], losses.silog_loss(l, d, m)[u]) and torch.all(total[~u] == 0)
    total, terms = build_loss("leres", seed=0)(l, d, m, u)
    assert set(terms) == {"ilnr", "ranking"}
    assert torch.allclose(total, terms["ilnr"] + terms["ranking"])


def test_package_docstring_example_runs():
    import re
    import textwrap

    blocks = re.findall(r"::\n\n((?:    .*\n|\n)+)", losses.__doc__)
    scope: dict = {}
    exec("\n".join(textwrap.dedent(b) for b in blocks), scope)  # noqa: S102
    assert scope["loss"].ndim == 0 and torch.isfinite(scope["loss"])
    assert set(scope["terms"]) == {"uts", "utss"}
