"""Hypothesis property tests of gp2.losses: invariances, references, robustness."""

import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from test_losses import per_image, ref_gp2, ref_uts, ref_utss

from gp2 import losses
from gp2.losses import build_loss, depth_loss_names

FEW = settings(max_examples=20, deadline=None)
seeds = st.integers(0, 2**31 - 1)


@st.composite
def batches(draw, min_b=1, max_b=4):
    """log_depth, depth in [1, 10], mask (>= 25 % valid), is_uts: small random batches."""
    b = draw(st.integers(min_b, max_b))
    h, w = draw(st.integers(4, 10)), draw(st.integers(4, 10))
    g = torch.Generator().manual_seed(draw(seeds))
    depth = torch.rand(b, 1, h, w, generator=g) * 9 + 1
    log_depth = torch.log(depth) + draw(st.floats(0.0, 1.0)) * torch.randn(b, 1, h, w, generator=g)
    mask = torch.rand(b, 1, h, w, generator=g) < draw(st.floats(0.5, 1.0))
    is_uts = torch.rand(b, generator=g) < 0.5
    return log_depth, depth, mask, is_uts


def close(a, b, tol=1e-4):
    return torch.allclose(a, b, rtol=tol, atol=tol)


@FEW
@given(batches(), st.floats(0.05, 20.0), st.floats(-1.0, 5.0), st.floats(-5.0, 5.0))
def test_utss_invariant_to_target_affine_and_prediction_shift(batch, a, b, c):
    l, d, m, _ = batch
    disp = 1.0 / d
    base = losses.utss_loss(l, disp, m)
    assert close(losses.utss_loss(l, a * disp + b, m), base)
    assert close(losses.utss_loss(l + c, disp, m), base)


@FEW
@given(batches(), st.floats(1e-2, 1e2), st.floats(-5.0, 5.0))
def test_uts_invariant_to_depth_scale_and_prediction_shift(batch, s, c):
    l, d, m, _ = batch
    base = losses.uts_loss(l, d, m)
    assert close(losses.uts_loss(l, s * d, m), base)
    assert close(losses.uts_loss(l + c, d, m), base)


@FEW
@given(batches(min_b=2), st.floats(0.3, 5.0))
def test_gp2_is_not_invariant_to_a_disparity_shift_on_uts_rows(batch, b):
    """Shifting the predicted disparity leaves L_UTSS blind but the UTS term must notice."""
    _, d, _, _ = batch
    m = torch.ones_like(d, dtype=torch.bool)
    is_uts = torch.tensor([True, False] + [True] * (d.shape[0] - 2))
    target = torch.where(is_uts.view(-1, 1, 1, 1), d, 1.0 / d)
    l = torch.log(d)  # perfect prediction
    shifted = -torch.log(torch.exp(-l) + b)  # disparity D -> D + b
    before, after = (
        losses.gp2_loss(l, target, m, is_uts),
        losses.gp2_loss(shifted, target, m, is_uts),
    )
    assert torch.all(after[is_uts] > before[is_uts] + 1e-3)
    assert close(after[~is_uts], before[~is_uts])  # the UTSS row cannot tell


@FEW
@given(batches(), st.floats(0.1, 10.0), st.floats(-0.5, 5.0), st.floats(0.1, 10.0))
def test_zero_at_a_perfect_prediction(batch, a, b, s):
    _, d, m, is_uts = batch
    l = torch.log(d)
    rows = is_uts.view(-1, 1, 1, 1)
    target = torch.where(rows, s * d, a / d + b)  # depth up to scale / disparity up to a, b
    assert torch.all(losses.gp2_loss(l, target, m, is_uts).abs() < 1e-4)
    for name in ("gp2", "uts_only", "utss_only", "midas", "megadepth_grad", "silog"):
        total, _ = build_loss(name)(l, target, m, is_uts)
        assert torch.all(total.abs() < 1e-4), name


@FEW
@given(batches())
def test_equals_brute_force_per_image_reference(batch):
    l, d, m, is_uts = batch
    target = torch.where(is_uts.view(-1, 1, 1, 1), d, 1.0 / d + 0.5)
    zero_if_few = (m.flatten(1).sum(1) >= 10).float()
    assert close(losses.uts_loss(l, d, m), per_image(ref_uts, l, d, m) * zero_if_few)
    assert close(losses.utss_loss(l, target, m), per_image(ref_utss, l, target, m) * zero_if_few)
    ref = per_image(ref_gp2, l, target, m, flags=is_uts) * zero_if_few
    assert close(losses.gp2_loss(l, target, m, is_uts), ref)


@FEW
@given(batches(min_b=2), seeds, st.sampled_from(["gp2", "midas", "silog", "megadepth_grad"]))
def test_batch_permutation_permutes_the_output(batch, seed, name):
    l, d, m, is_uts = batch
    perm = torch.randperm(l.shape[0], generator=torch.Generator().manual_seed(seed))
    loss = build_loss(name)
    total, terms = loss(l, d, m, is_uts)
    total_p, terms_p = loss(l[perm], d[perm], m[perm], is_uts[perm])
    assert close(total_p, total[perm], 1e-6)
    assert all(close(terms_p[k], terms[k][perm], 1e-6) for k in terms)


junk = st.sampled_from([float("nan"), float("inf"), float("-inf"), 0.0, -3.0, 1e30])


def _loss_and_grad(name, l, t, m, u):
    # Sampling losses get a fixed seed so both calls draw the same pairs.
    loss = build_loss(name, seed=0) if name in ("leres", "edge_ranking") else build_loss(name)
    l = l.clone().requires_grad_(True)
    total, _ = loss(l, t, m, u)
    total.sum().backward()
    return total.detach(), l.grad


@settings(max_examples=30, deadline=None)
@given(batches(), st.sampled_from(depth_loss_names()), junk, junk)
def test_junk_in_masked_pixels_changes_nothing(batch, name, junk_pred, junk_target):
    l, d, m, is_uts = batch
    dirty_l = torch.where(m, l, junk_pred)
    dirty_t = torch.where(m, d, junk_target)
    clean_total, clean_grad = _loss_and_grad(name, l, d, m, is_uts)
    total, grad = _loss_and_grad(name, dirty_l, dirty_t, m, is_uts)
    assert torch.equal(total, clean_total)
    assert torch.equal(grad, clean_grad)
    assert torch.isfinite(grad).all() and torch.isfinite(total).all()
    assert torch.all(grad[~m] == 0)


@FEW
@given(batches())
def test_gradient_equals_the_brute_force_reference_gradient(batch):
    l, d, m, is_uts = batch
    # Away from a perfect prediction: with tied residuals the median's subgradient may pick
    # any of the tied pixels, so two correct implementations could differ there.
    l = l + 0.3 * torch.randn(l.shape, generator=torch.Generator().manual_seed(l.numel()))
    target = torch.where(is_uts.view(-1, 1, 1, 1), d, 1.0 / d + 0.5)
    enough = m.flatten(1).sum(1) >= 10
    x = l.clone().requires_grad_(True)
    losses.gp2_loss(x, target, m, is_uts).sum().backward()
    y = l.clone().requires_grad_(True)
    ref = per_image(ref_gp2, y, target, m, flags=is_uts)
    torch.where(enough, ref, 0.0).sum().backward()
    assert torch.isfinite(x.grad).all()
    assert torch.allclose(x.grad, y.grad, atol=1e-5)
