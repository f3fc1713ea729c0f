"""The maths of the atlas methods: Jacobians, metrics, losses, rigid motions."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from threadpoolctl import threadpool_info

from solver import nearest as nearest_module
from solver.losses import (
    chamfer,
    determinant,
    dsr_distortion,
    jump_hinge,
    metric_consistency,
    metric_tensor,
    rigid_target_loss,
    total_area,
)
from solver.model import AtlasDecoder, AtlasModel, PointNetEncoder
from solver.nearest import FrameNeighbours, _brute_force_nearest, cloud_motion
from solver.rigid import axis_angle_matrix, random_rigid

torch.set_default_dtype(torch.float32)


def test_decoder_jacobian_matches_autograd() -> None:
    torch.manual_seed(0)
    decoder = AtlasDecoder(n_patches=3, code_size=7, widths=(16, 12, 9)).double()
    uv = torch.rand(2, 3, 5, 2, dtype=torch.float64)
    codes = torch.randn(2, 7, dtype=torch.float64)
    _, jac = decoder(uv, codes, jacobian=True)
    for b in range(2):
        for p in range(3):
            for i in range(5):
                def f(x, b=b, p=p, i=i):
                    full = uv.clone()
                    full[b, p, i] = x
                    return decoder(full, codes)[0][b, p, i]

                expected = torch.autograd.functional.jacobian(f, uv[b, p, i])
                torch.testing.assert_close(jac[b, p, i], expected, rtol=1e-10, atol=1e-10)


def test_decoder_code_bias_equals_concatenation() -> None:
    """The per-frame bias is the same function as concatenating the code to (u, v)."""
    torch.manual_seed(1)
    decoder = AtlasDecoder(n_patches=2, code_size=4, widths=(8,))
    uv = torch.rand(1, 2, 6, 2)
    code = torch.randn(1, 4)
    out, _ = decoder(uv, code)
    p = 1
    w_code = decoder.code_to_bias.weight.view(2, 8, 4)[p]  # (H, C)
    b_code = decoder.code_to_bias.bias.view(2, 8)[p]
    weight = torch.cat([decoder.uv_weight[p], w_code.T], dim=0)  # (2 + C, H)
    inputs = torch.cat([uv[0, p], code.expand(6, 4)], dim=1)
    hidden = torch.nn.functional.softplus(inputs @ weight + b_code)
    expected = hidden @ decoder.weights[0][p] + decoder.biases[0][p]
    torch.testing.assert_close(out[0, p], expected)


def test_decoder_uv_gain_bends_the_initial_patches() -> None:
    """uv_gain scales the UV weights' initial bound (PyTorch's default for the
    concatenated input, 1 / sqrt(2 + C)); with it the patches start curved, so
    the part of a patch that no affine map of (u, v) explains grows."""
    code_size, axis = 64, torch.linspace(0, 1, 12)
    uv = torch.stack(torch.meshgrid(axis, axis, indexing="ij"), -1).reshape(1, -1, 2)
    design = torch.cat([uv[0], torch.ones(len(uv[0]), 1)], dim=1)  # (n, 3): u, v, 1

    def non_affine(uv_gain: float) -> float:
        torch.manual_seed(3)
        decoder = AtlasDecoder(n_patches=1, code_size=code_size, widths=(32, 32))
        decoder.reset_parameters(uv_gain=uv_gain)
        bound = uv_gain / math.sqrt(2 + code_size)
        assert decoder.uv_weight.abs().max() <= bound
        assert decoder.uv_weight.abs().max() > 0.9 * bound
        with torch.no_grad():
            points, _ = decoder(uv, torch.randn(1, code_size))
        x = points[0, 0].double()
        fit = design.double() @ torch.linalg.lstsq(design.double(), x).solution
        return float((x - fit).norm() / (x - x.mean(0)).norm())

    assert non_affine(11.0) > 5 * non_affine(1.0)


def test_decoder_under_bfloat16_autocast_keeps_float32_coordinates() -> None:
    """The Trainer's bfloat16 option: the MLP's products are rounded, the
    coordinates and Jacobians come back float32 and close to the float32 pass."""
    torch.manual_seed(3)
    decoder = AtlasDecoder(n_patches=3, code_size=16, widths=(32, 32))
    with torch.no_grad():
        decoder.centre.fill_(0.3)  # bfloat16 would round a coordinate of 0.3 by ~1e-3
    uv = torch.rand(3, 20, 2)
    codes = torch.randn(2, 16)
    exact, exact_jac = decoder(uv, codes, jacobian=True)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        low, low_jac = decoder(uv, codes, jacobian=True)
    assert low.dtype == torch.float32 and low_jac.dtype == torch.float32
    mlp_size = (exact - decoder.centre.unsqueeze(0)).abs().max()  # the skip is the centre here
    assert (low - exact).abs().max() < 2e-2 * mlp_size  # bfloat16: 8 bits of mantissa
    assert (low - exact).abs().max() > 0  # the products did run in bfloat16
    torch.testing.assert_close(low_jac, exact_jac, rtol=5e-2,
                               atol=5e-2 * float(exact_jac.detach().abs().max()))


def test_decoder_checks_shapes() -> None:
    decoder = AtlasDecoder(2, 4, (8,))
    with pytest.raises(ValueError, match="uv must be"):
        decoder(torch.rand(3, 5, 2), torch.randn(1, 4))


def test_encoder_is_permutation_invariant() -> None:
    torch.manual_seed(2)
    enc = PointNetEncoder((8, 16), code_size=5)
    pts = torch.randn(2, 50, 3)
    perm = torch.randperm(50)
    torch.testing.assert_close(enc(pts), enc(pts[:, perm]))
    with pytest.raises(ValueError):
        enc(torch.randn(50, 3))


def test_a_dead_encoder_head_gives_its_last_bias() -> None:
    """`is_dead` once the head's hidden ReLU is zero on every cloud; then the code
    is the last layer's bias, and `constant` gives exactly that without the MLP."""
    torch.manual_seed(3)
    enc = PointNetEncoder((8, 16), code_size=32)
    clouds = [torch.randn(40, 3), torch.randn(60, 3)]
    assert not enc.is_dead(clouds)
    with torch.no_grad():
        enc.head[1].bias.fill_(-100.0)
    assert enc.is_dead(clouds)
    pts = torch.randn(3, 50, 3)
    dead = enc(pts)
    assert torch.equal(dead, enc.head[-1].bias.detach().expand(3, -1))
    enc.constant = True
    assert torch.equal(enc(pts), dead)


def test_metric_tensor_of_a_known_map() -> None:
    # f(u, v) = (2u, 3v, uv): J = [[2, 0], [0, 3], [v, u]].
    u, v = 0.3, 0.7
    jac = torch.tensor([[[2.0, 0.0], [0.0, 3.0], [v, u]]])
    efg = metric_tensor(jac)[0]
    torch.testing.assert_close(efg, torch.tensor([4 + v * v, v * u, 9 + u * u]))
    expected_det = (4 + v * v) * (9 + u * u) - (u * v) ** 2
    torch.testing.assert_close(determinant(efg), torch.tensor(expected_det))


def test_metric_consistency_is_squared_frobenius() -> None:
    a = torch.tensor([[[[1.0, 0.5, 2.0]]]])
    b = torch.tensor([[[[0.0, 0.0, 0.0]]]])
    # g - g' = [[1, .5], [.5, 2]]: |.|_F^2 = 1 + 2 * .25 + 4.
    torch.testing.assert_close(metric_consistency(a, b), torch.tensor(5.5))
    assert metric_consistency(a, a) == 0


def test_chamfer_matches_brute_force() -> None:
    rng = np.random.default_rng(0)
    p = rng.normal(size=(2, 40, 3))
    t = rng.normal(size=(2, 30, 3))
    loss, nearest = chamfer(torch.tensor(p), torch.tensor(t))
    for b in range(2):
        d = ((p[b][:, None] - t[b][None]) ** 2).sum(-1)
        expected = d.min(1).mean() + d.min(0).mean()
        assert loss[b].item() == pytest.approx(expected, rel=1e-9)
        np.testing.assert_array_equal(nearest[b].numpy(), d.argmin(1))
    same, _ = chamfer(torch.tensor(p), torch.tensor(p))
    assert same.abs().max() < 1e-12


def test_chamfer_with_dense_nearest_points() -> None:
    """The atlas->input term against a denser cloud: the looked-up nearest points
    replace the sample's, and carry no gradient; the other term is unchanged."""
    rng = np.random.default_rng(1)
    dense = [rng.normal(size=(500, 3)).astype(np.float32) for _ in range(3)]
    sample = torch.tensor(np.stack([d[:40] for d in dense]))
    p = torch.tensor(rng.normal(size=(2, 30, 3)).astype(np.float32), requires_grad=True)
    ids = np.array([2, 0])
    looked_up = FrameNeighbours([torch.tensor(d) for d in dense]).nearest(p, ids)
    loss, nearest = chamfer(p, sample[ids], looked_up)
    assert nearest is None  # the sample-side search is skipped
    for b, k in enumerate(ids):
        d_dense = ((p[b].detach().numpy()[:, None] - dense[k][None]) ** 2).sum(-1)
        d_sample = ((p[b].detach().numpy()[:, None] - dense[k][None, :40]) ** 2).sum(-1)
        expected = d_dense.min(1).mean() + d_sample.min(0).mean()
        assert loss[b].item() == pytest.approx(expected, rel=1e-5)
    loss.sum().backward()
    assert p.grad is not None and torch.isfinite(p.grad).all()
    # The brute-force search (used off the CPU) agrees with the k-d tree.
    idx = _brute_force_nearest(p[0].detach(), torch.tensor(dense[2]), chunk=7)
    torch.testing.assert_close(torch.tensor(dense[2])[idx], looked_up[0])
    with pytest.raises(ValueError, match="predicted_nearest"):
        chamfer(p, sample[ids], looked_up[:, :5])


@pytest.mark.parametrize("dense", [False, True])
def test_chamfer_gradients_match_the_minimum_through_the_graph(dense: bool) -> None:
    """The searches run without autograd and the distances are taken from the
    gathered points: the loss and its gradients (to both clouds) are those of
    the plain minimum over the whole distance matrix, with the looked-up
    points (dense) held fixed."""
    rng = np.random.default_rng(2)
    p = torch.tensor(rng.normal(size=(3, 50, 3)), requires_grad=True)
    t = torch.tensor(rng.normal(size=(3, 40, 3)), requires_grad=True)
    looked_up = torch.tensor(rng.normal(size=(3, 50, 3))) if dense else None
    loss, nearest = chamfer(p, t, looked_up)
    grads = torch.autograd.grad(loss.sum(), (p, t))
    d = ((p[:, :, None] - t[:, None]) ** 2).sum(-1)  # (B, M, N)
    first = ((p - looked_up) ** 2).sum(-1) if dense else d.min(dim=2).values
    reference = first.mean(1) + d.min(dim=1).values.mean(1)
    expected = torch.autograd.grad(reference.sum(), (p, t))
    torch.testing.assert_close(loss, reference, rtol=1e-12, atol=1e-12)
    for got, want in zip(grads, expected, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)
    assert (nearest is None) == dense
    if not dense:
        torch.testing.assert_close(nearest, d.argmin(dim=2))


def test_nearest_lookups_side_by_side_match_one_by_one() -> None:
    """The frames' k-d tree queries run in a pool of torch's thread count: on
    one thread or two, the indices are scipy's cKDTree's."""
    rng = np.random.default_rng(4)
    clouds = [torch.tensor(rng.normal(size=(300, 3)).astype(np.float32)) for _ in range(4)]
    neighbours = FrameNeighbours(clouds)
    query = torch.tensor(rng.normal(size=(6, 50, 3)).astype(np.float32))
    ids = np.array([3, 0, 1, 1, 2, 3])
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        serial = neighbours.nearest_indices(query, ids)
        torch.set_num_threads(2)
        pooled = neighbours.nearest_indices(query, ids)
    finally:
        torch.set_num_threads(threads)
    for b, k in enumerate(ids):
        expected = cKDTree(clouds[k].numpy()).query(query[b].numpy())[1]
        np.testing.assert_array_equal(serial[b].numpy(), expected)
        np.testing.assert_array_equal(pooled[b].numpy(), expected)


def test_nearest_lookup_pool_threads_run_openmp_on_one_thread() -> None:
    """pykdtree's OpenMP loop runs on the pool thread alone (the pool is the
    parallelism), while the caller's OpenMP and torch keep their threads."""
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        def openmp_threads() -> set[int]:
            return {lib["num_threads"] for lib in threadpool_info()
                    if lib["user_api"] == "openmp"}

        def libraries() -> list[tuple[str, int]]:
            return [(lib["filepath"], lib["num_threads"]) for lib in threadpool_info()
                    if lib["user_api"] == "openmp"]

        # A fresh pool: its threads limit every OpenMP library loaded when they
        # start, pykdtree's among them (solver.nearest imports it first). One
        # loaded later (scikit-learn's, by a peer of bench/compare.py) is not
        # pykdtree's and keeps its own count.
        nearest_module._pool.cache_clear()
        inside = nearest_module._pool(2).submit(openmp_threads).result()
        assert inside == {1}, nearest_module._pool(2).submit(libraries).result()
        assert torch.get_num_threads() == 2
        assert max(openmp_threads()) >= 2
    finally:
        torch.set_num_threads(threads)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
def test_nearest_lookups_in_a_forked_child() -> None:
    """A forked child (a prefork Celery worker) starts its own lookup pool: its
    parent's pool threads do not exist there."""
    rng = np.random.default_rng(5)
    neighbours = FrameNeighbours([torch.tensor(rng.normal(size=(200, 3)).astype(np.float32))
                                  for _ in range(3)])
    query = torch.tensor(rng.normal(size=(3, 20, 3)).astype(np.float32))
    ids = np.array([0, 1, 2])
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        expected = neighbours.nearest(query, ids)  # creates the parent's pool
        pid = os.fork()
        if pid == 0:  # the child: exit 0 only with a fresh pool and the same answer
            fresh = nearest_module._pool.cache_info().currsize == 0
            same = torch.equal(neighbours.nearest(query, ids), expected)
            os._exit(0 if fresh and same else 1)
        for _ in range(200):
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                break
            time.sleep(0.05)
        else:
            os.kill(pid, 9)
            os.waitpid(pid, 0)
            pytest.fail("the forked child's lookup hung")
    finally:
        torch.set_num_threads(threads)
    assert os.waitstatus_to_exitcode(status) == 0


def test_jump_hinge_is_free_below_the_allowance() -> None:
    """Moves within a pair's allowance cost nothing; beyond it, the squared excess."""
    a = torch.zeros(2, 4, 3)
    b = torch.zeros(2, 4, 3)
    b[0, :, 0] = 0.05  # pair 0: every point moves 0.05
    b[1, 0, 1] = 0.5  # pair 1: one point jumps 0.5
    allowance = torch.tensor([0.1, 0.1])
    assert jump_hinge(a, b, allowance).item() == pytest.approx(0.4**2 / 8)
    b.requires_grad_(True)
    jump_hinge(a, b, torch.tensor([0.01, 0.6])).backward()
    assert (b.grad[0, :, 0] > 0).all() and b.grad[1].abs().max() == 0
    with pytest.raises(ValueError, match="allowance"):
        jump_hinge(a, b, allowance[:1])


def test_cloud_motion_measures_a_translation() -> None:
    """Clouds translated by 0.2 then not at all: the motion is 0.2 then ~0."""
    rng = np.random.default_rng(2)
    cloud = rng.random((400, 3)) * [10.0, 10.0, 0.0]  # a sparse sheet, spacing ~0.5
    up = np.array([0.0, 0.0, 0.2])
    frames = [cloud, cloud + up, cloud + up]
    motion = cloud_motion(frames)
    assert motion.shape == (2,)
    assert motion[0] == pytest.approx(0.2, rel=1e-6)
    assert motion[1] == pytest.approx(0.0, abs=1e-12)


def test_dsr_distortion_zero_for_a_similarity_and_positive_otherwise() -> None:
    iso = torch.tensor([2.0, 0.0, 2.0]).expand(1, 1, 10, 3)
    assert dsr_distortion(iso).item() == pytest.approx(0.0)
    sheared = iso.clone()
    sheared[..., 1] = 0.5
    assert dsr_distortion(sheared).item() > 0
    # A unit square mapped with E = G = 4 (scale 2) has area 4.
    torch.testing.assert_close(total_area(torch.tensor([4.0, 0.0, 4.0]).expand(1, 3, 5, 3)),
                               torch.tensor([12.0]))


def test_random_rigid_motions() -> None:
    gen = torch.Generator().manual_seed(3)
    rot, trans = random_rigid(200, 0.2, gen, torch.device("cpu"))
    eye = torch.eye(3).expand(200, 3, 3)
    torch.testing.assert_close(rot @ rot.transpose(1, 2), eye, atol=1e-5, rtol=0)
    torch.testing.assert_close(torch.linalg.det(rot), torch.ones(200), atol=1e-5, rtol=0)
    assert trans.abs().max() <= 0.2
    # A quarter turn about z maps x to y.
    quarter = axis_angle_matrix(torch.tensor([[0.0, 0.0, 1.0]]), torch.tensor([math.pi / 2]))
    torch.testing.assert_close(quarter[0] @ torch.tensor([1.0, 0, 0]), torch.tensor([0.0, 1, 0]),
                               atol=1e-6, rtol=0)


def test_rigid_target_carries_no_gradient() -> None:
    pred = torch.zeros(4, 3, requires_grad=True)
    target = torch.ones(4, 3, requires_grad=True)
    loss = rigid_target_loss(pred, target)
    loss.backward()
    assert loss.item() == pytest.approx(3.0)
    assert target.grad is None
    assert pred.grad is not None


def test_model_wires_encoder_to_decoder() -> None:
    model = AtlasModel(4, 8, (8, 16), (16, 16))
    codes = model.encoder(torch.randn(3, 100, 3))
    pts, jac = model.decoder(torch.rand(4, 5, 2), codes, jacobian=True)
    assert pts.shape == (3, 4, 5, 3)
    assert jac.shape == (3, 4, 5, 3, 2)


def test_geodesic_nearest_keeps_to_one_arm_of_a_hairpin() -> None:
    """Two parallel strips 0.1 apart, joined at one end by a half cylinder:
    the 300 points nearest the free end of one strip in space include the
    other strip; along the surface they do not."""
    from solver.model import geodesic_nearest

    rng = np.random.default_rng(0)
    s = rng.uniform(0, 1, 6000)  # along the strips: 1.2 + 1.2 + the bend pi * 0.05
    w = rng.uniform(0, 0.2, 6000)
    length, bend = 1.2, math.pi * 0.05
    total = 2 * length + bend
    t = s * total
    angle = np.clip((t - length) / 0.05, 0, math.pi)
    x = np.where(t < length, t, np.where(t < length + bend, length + 0.05 * np.sin(angle),
                                         2 * length + bend - t))
    y = np.where(t < length, 0.0, np.where(t < length + bend, 0.05 - 0.05 * np.cos(angle), 0.1))
    points = np.stack([x, y, w], axis=1)
    source = np.array([int(np.argmin(np.linalg.norm(points - [0.0, 0.0, 0.1], axis=1)))])
    along = geodesic_nearest(points, source, 300)[0]
    _, near = cKDTree(points).query(points[source[0]], k=300)
    assert (points[near, 1] > 0.05).any()  # the other arm, 0.1 away in space
    assert (points[along, 1] < 1e-9).all()  # only the source's own strip
    assert np.linalg.norm(points[along] - points[source[0]], axis=1).max() < 0.3
    with pytest.raises(ValueError, match="k must be"):
        geodesic_nearest(points, source, len(points) + 1)
    with pytest.raises(ValueError, match="sources"):
        geodesic_nearest(points, np.array([len(points)]), 5)
