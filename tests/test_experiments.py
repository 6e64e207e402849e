"""The benchmark scripts' own arithmetic: the FLOP count, the trace summary, the variants;
and the controller-tuning script run as a user runs it."""
import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import export

import dlo_jax.model.dynamics as dyn
from dlo_jax.config import ModelConfig
from dlo_jax.model.dynamics import ModelState, init_params, make_dynamics
from dlo_jax.model.networks import BiLSTM
from dlo_jax.model.train import fit_normalizer
from experiments import bench_model, pallas_cell, profile_step, roofline
from tests.conftest import ROOT


def test_dot_counts_scan_and_batch():
    def f(a, w, v):  # a scan of 3 matmuls [4, 5] x [5, 6], then one batched [2, 4, 6] x [2, 6, 7]
        def body(x, _):
            return x, x @ w
        _, ys = jax.lax.scan(body, a, None, length=3)
        return jnp.einsum("bmk,bkn->bmn", ys[:2], v)

    counts = roofline.dot_counts(jax.make_jaxpr(f)(jnp.ones((4, 5)), jnp.ones((5, 6)),
                                                   jnp.ones((2, 6, 7))))
    assert counts == {roofline.MatmulShape(1, 4, 5, 6, "float32"): 3,
                      roofline.MatmulShape(2, 4, 6, 7, "float32"): 1}
    assert roofline.total_flops(counts) == 3 * 2 * 4 * 5 * 6 + 2 * 2 * 4 * 6 * 7


def test_trace_summary_counts_overlap_once():
    # two streams: [0, 10) and [5, 20) overlap, [30, 40) apart: busy 30 ns of a 2-step window
    evs = [("gemm_a", 0, 10), ("loop_fusion", 5, 15), ("gemm_a", 30, 10)]
    assert profile_step.busy_ns(evs) == 30
    s = profile_step.summarize(evs, steps=2, wall_s=100e-9)
    assert s["busy_us_per_step"] == pytest.approx(15e-3)
    assert s["idle_fraction"] == pytest.approx(0.7)
    assert s["kernels_per_step"] == 1.5
    assert s["top_kernels"][0]["name"] == "gemm_a" and s["top_kernels"][0]["per_step"] == 1.0
    assert {r["name"] for r in s["by_kind"]} == {"gemm", "fusion"}


def test_trace_leaves_drop_enclosing_events():
    # a while thunk [0, 100) enclosing two body thunks; a later thunk apart
    evs = [("while.1", 0, 100), ("fusion.2", 10, 20), ("dot.3", 40, 30), ("copy.4", 120, 5)]
    assert [e[0] for e in profile_step.leaves(evs)] == ["fusion.2", "dot.3", "copy.4"]


@pytest.mark.parametrize("label", sorted(bench_model.VARIANTS))
def test_bench_variants_build_the_models_shapes(label, monkeypatch):
    """Each benchmarked variant stands in for the package's network with its signature."""
    monkeypatch.setattr(dyn, "make_network", bench_model.VARIANTS[label])
    rng = np.random.default_rng(0)
    x = rng.normal(size=(20, 4, 2)).astype(np.float32)
    norm = fit_normalizer(x, x, rng.normal(size=(20, 8)).astype(np.float32))
    cfg = ModelConfig(hidden=4, layers=1)
    params = init_params(cfg, 4, norm, jax.random.PRNGKey(0))
    _, step, _ = make_dynamics(cfg, 4, 0.02)
    s = step(params, ModelState(jnp.zeros((3, 4, 2)), jnp.zeros((3, 4, 2)), jnp.zeros((3, 8))),
             jnp.zeros((3, 8)))
    assert s.pos.shape == (3, 4, 2) and bool(jnp.isfinite(s.pos).all())


@pytest.mark.parametrize("rows", [4, 32])
def test_pallas_cells_equal_the_node_major_layer_under_vmap(rows):
    """The fused Pallas cell (interpreted on the CPU) gives the package's node-major biLSTM
    when the model is vmapped over samples and trials, as MPPI and the closed loop call it:
    the vmaps fold into the kernel's rows (32 rows: the kernel runs; 4: fewer than a
    Triton dot takes, the plain cell stands in)."""
    x = jax.random.normal(jax.random.PRNGKey(0), (2, rows // 2, 4, 12))  # [trials, K, n, F]
    ref = BiLSTM(16, 1, node_major=True)
    p = ref.init(jax.random.PRNGKey(1), x[0, :1])
    fused = pallas_cell.PallasBiLSTM(16, 1, interpret=True, block_h=8)

    def per_sample(m):
        return jax.vmap(jax.vmap(lambda xi: m.apply(p, xi[None])[0]))

    jaxpr = str(jax.make_jaxpr(per_sample(fused))(x))
    assert jaxpr.count("pallas_call") == (3 if rows >= pallas_cell.MIN_ROWS else 0)  # n - 1
    np.testing.assert_allclose(jax.jit(per_sample(fused))(x), per_sample(ref)(x), atol=1e-6)


def test_pallas_cell_lowers_to_one_triton_kernel_for_cuda():
    """Lowered for a GPU on this CPU (no GPU needed): one Triton kernel over (direction,
    row block, hidden slice), Triton's and not Mosaic GPU's lowering (which has no such dot)."""
    R, n, H = 128, 4, 64
    args = (jax.ShapeDtypeStruct((R, n, 8 * H), jnp.bfloat16),
            jax.ShapeDtypeStruct((R, 2, H), jnp.bfloat16),
            jax.ShapeDtypeStruct((R, 2, H), jnp.float32),
            jax.ShapeDtypeStruct((2, H, 4 * H), jnp.bfloat16))
    triton = "__gpu$xla.gpu.triton"
    exp = export.export(jax.jit(pallas_cell.make_cell(1)), platforms=["cuda"],
                        disabled_checks=[export.DisabledSafetyCheck.custom_call(triton)])(*args)
    txt = exp.mlir_module()
    assert txt.count("@" + triton) == 1
    bk, bh = pallas_cell.BLOCK_K, pallas_cell.BLOCK_H
    assert f"grid_x = 2 : i32, grid_y = {R // bk} : i32, grid_z = {H // bh} : i32" in txt


def test_tune_controller_runs_a_task_through_the_env_layer(tmp_path):
    """experiments/tune_controller.py as a user runs it (two trials started at rest in the
    U with the shipped MLP): its JSON row, and the shape kept for the 2 s."""
    r = subprocess.run([sys.executable, str(ROOT / "experiments" / "tune_controller.py"),
                        "--out", str(tmp_path), "--model", "pretrained:mlp_tracking",
                        "--trials", "2", "--max-time", "2", "--start", "target",
                        "--preset", "hold"], capture_output=True, text=True, timeout=300,
                       cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads((tmp_path / "tune_u_shape_from_target_pretrained_mlp_tracking.json")
                     .read_text())
    (row,) = res["rows"]
    assert row["controller"]["hold_to_ref"] is True and row["n_trials"] == 2
    assert row["held_per_trial"] == [True, True]
    assert max(row["max_err_after_first_success_cm"]) < 2.0
