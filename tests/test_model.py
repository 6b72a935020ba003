"""The Graph++ model: presets, denoiser properties, diffusion, representation, trojax.sample."""

from __future__ import annotations

import dataclasses
import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import trojax
from trojax import model, optim
from trojax.model import denoiser, diffusion, graph, patches, representation, vqvae
from trojax.model.presets import NOMINAL
from trojax.sample import Grasps, denoise

from hands import random_configs
from kernels import edge_mlp_softmax, edge_softmax

ONE_LINK_URDF = """<robot name="paddle">
 <link name="palm"><collision><geometry><box size="0.08 0.1 0.02"/></geometry></collision></link>
</robot>
"""


@dataclasses.dataclass(frozen=True)
class PointScene:
  """Stand-in for trojax.Scene: sample() needs only these two clouds."""

  object_points: np.ndarray
  env_points: np.ndarray


def table_scene(seed=0, planar=False):
  rng = np.random.default_rng(seed)
  obj = rng.normal(size=(512, 3)) * np.array([0.04, 0.03, 0.05]) + np.array([0.0, 0.0, 0.06])
  if planar:
    obj[:, 2] = 0.06  # every object point in one plane
  env = np.concatenate([rng.uniform(-0.4, 0.4, size=(2048, 2)), np.zeros((2048, 1))], axis=1)
  return PointScene(obj, env)


def f32(cfg: model.ModelConfig, **kw) -> model.ModelConfig:
  return dataclasses.replace(cfg, denoiser=dataclasses.replace(cfg.denoiser, dtype="float32", **kw))


def jiggle(tree, key, scale=0.05):
  """Untrained adaLN-zero blocks are the identity; perturb every parameter so they are not."""
  leaves, tdef = jax.tree.flatten(tree)
  keys = jax.random.split(key, len(leaves))
  return tdef.unflatten([x + scale * jax.random.normal(k, x.shape, x.dtype) for x, k in zip(leaves, keys)])


@pytest.fixture(scope="module")
def hand():
  return trojax.load_hand("procedural:1")


@pytest.fixture(scope="module")
def tiny():
  p = model.init("tiny", key=jax.random.key(0))
  return dataclasses.replace(p, denoiser=jiggle(p.denoiser, jax.random.key(1)))


@pytest.fixture(scope="module")
def scene_nodes(tiny):
  s = table_scene()
  return jax.jit(lambda v: graph.encode_scene(v, tiny.config.patches, s.object_points, s.env_points))(tiny.vqvae)


def forward_fn(cfg, links, scale):
  return jax.jit(lambda p, x, t, s, lk: denoiser.apply(p, cfg.denoiser, x, t, lk, s, scale))


# Presets ------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["10M", "50M", "0.2B", "1B"])
def test_preset_shapes_and_size(name, hand):
  cfg = model.preset(name)
  shapes = model.shapes(cfg)
  n = shapes.num_parameters()["denoiser"]
  assert abs(n / NOMINAL[name] - 1) <= 0.15, f"{name}: {n:,} parameters"
  assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(shapes))
  links = graph.link_inputs(hand.features)
  scene = graph.SceneNodes(*(jax.ShapeDtypeStruct(s, jnp.float32) for s in
                             [(25, 3), (25,), (25, 64), (25, 3), (25,), (25, 64)]))
  x = jax.ShapeDtypeStruct((25, 9), jnp.float32)
  out = jax.eval_shape(lambda p, x, s: denoiser.apply(p, cfg.denoiser, x, 10, links, s, 0.05),
                       shapes.denoiser, x, scene)
  assert out.shape == (25, 9) and out.dtype == jnp.float32


def test_unknown_preset_is_a_clear_error():
  with pytest.raises(trojax.TrojaxError, match="unknown model preset"):
    model.preset("3B")


def test_10m_forward_under_jit(hand):
  params = model.init("10M", key=jax.random.key(0))
  assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(params))
  s = table_scene()
  scene, frame = jax.jit(lambda v: graph.encode_scene(v, params.config.patches, s.object_points,
                                                      s.env_points))(params.vqvae)
  links = graph.link_inputs(hand.features)
  p = jiggle(params.denoiser, jax.random.key(2), 0.02)
  x = jax.random.normal(jax.random.key(1), (25, 9), jnp.float32)
  out = forward_fn(params.config, links, frame.scale)(p, x, 500, scene, links)
  assert out.shape == (25, 9) and out.dtype == jnp.float32
  assert np.all(np.isfinite(out)) and float(jnp.abs(out).max()) > 0
  assert np.all(np.asarray(out)[~hand.features.mask] == 0)


# Denoiser properties ------------------------------------------------------------------------

def test_invariant_to_patch_order(tiny, scene_nodes, hand):
  scene, frame = scene_nodes
  links = graph.link_inputs(hand.features)
  f = forward_fn(tiny.config, links, frame.scale)
  x = jax.random.normal(jax.random.key(3), (25, 9), jnp.float32)
  base = f(tiny.denoiser, x, 300, scene, links)
  po, pe = np.random.default_rng(0).permutation(25), np.random.default_rng(1).permutation(25)
  perm = graph.SceneNodes(scene.obj_centre[po], scene.obj_scale[po], scene.obj_token[po],
                          scene.env_centre[pe], scene.env_scale[pe], scene.env_token[pe])
  np.testing.assert_allclose(f(tiny.denoiser, x, 300, perm, links), base, atol=2e-5)


def test_padded_links_change_no_real_output(tiny, scene_nodes, hand):
  scene, frame = scene_nodes
  links = graph.link_inputs(hand.features)
  pad = ~np.asarray(links.mask)
  f = forward_fn(tiny.config, links, frame.scale)
  x = jax.random.normal(jax.random.key(4), (25, 9), jnp.float32)
  base = f(tiny.denoiser, x, 700, scene, links)
  rng = np.random.default_rng(0)
  noisy = lambda a: jnp.where(pad.reshape((-1,) + (1,) * (a.ndim - 1)),
                              jnp.asarray(rng.normal(size=a.shape) * 5, a.dtype), a)
  garbage = links._replace(bps=noisy(links.bps), centroid=noisy(links.centroid),
                           radius=noisy(links.radius), pos=noisy(links.pos), kin=noisy(links.kin))
  out = f(tiny.denoiser, noisy(x), 700, scene, garbage)
  np.testing.assert_allclose(np.asarray(out)[~pad], np.asarray(base)[~pad], atol=1e-5)
  assert np.all(np.asarray(out)[pad] == 0)


@pytest.mark.parametrize("mode,kernel", [("dense", None), ("fused", "reference"), ("fused", "interpret"),
                                         ("folded", None), ("fused_mlp", "reference"), ("fused_mlp", "interpret")])
def test_edge_attention_orders_agree(mode, kernel, tiny, scene_nodes, hand, monkeypatch):
  """Every evaluation order is the factored one's function; "fused" and "fused_mlp" with their
  Pallas kernels emulated (interpret) check the wiring into the model: padded links, both blocks,
  the scene's two edge kinds with their own folded weights, vmap. The edge MLPs' biases are
  jiggled off zero, so the folded key and value shifts are checked too."""
  if kernel:
    monkeypatch.setattr(edge_softmax, "implementation", lambda: kernel)
    monkeypatch.setattr(edge_mlp_softmax, "implementation", lambda: kernel)
  scene, frame = scene_nodes
  links = graph.link_inputs(hand.features)
  x = jax.random.normal(jax.random.key(5), (2, 25, 9), jnp.float32)
  outs = [jax.vmap(lambda xi: forward_fn(f32(tiny.config, edge_attention=m), links, frame.scale)(
              tiny.denoiser, xi, 100, scene, links))(x) for m in ("factored", mode)]
  np.testing.assert_allclose(outs[0], outs[1], atol=1e-5)
  assert float(jnp.abs(outs[0]).max()) > 1e-2  # the jiggled blocks are not the identity


@pytest.mark.parametrize("mode", ["fused", "folded", "fused_mlp"])
def test_edge_attention_gradient_is_the_factored_one(mode, tiny, scene_nodes, hand, monkeypatch):
  """Training through "fused" or "fused_mlp" (the kernels' custom VJPs) or through the folded
  weights gives the factored order's gradient, for every parameter (the edge MLPs' last layers
  reach the loss only through fold_layers in the folded orders)."""
  monkeypatch.setattr(edge_softmax, "implementation", lambda: "interpret")
  monkeypatch.setattr(edge_mlp_softmax, "implementation", lambda: "interpret")
  scene, frame = scene_nodes
  links = graph.link_inputs(hand.features)
  x = jax.random.normal(jax.random.key(6), (25, 9), jnp.float32)
  def grad(mode):
    cfg = f32(tiny.config, edge_attention=mode).denoiser
    loss = lambda p: jnp.sum(denoiser.apply(p, cfg, x, 100, links, scene, frame.scale) ** 2)
    return jax.jit(jax.grad(loss))(tiny.denoiser)
  for a, b in zip(jax.tree.leaves(grad("factored")), jax.tree.leaves(grad(mode))):
    np.testing.assert_allclose(a, b, atol=1e-5 * max(1.0, float(jnp.abs(a).max())))


def test_footprint_ablation_ignores_footprint(tiny, scene_nodes, hand):
  scene, frame = scene_nodes
  links = graph.link_inputs(hand.features)
  cfg = dataclasses.replace(tiny.config, denoiser=dataclasses.replace(tiny.config.denoiser, footprint=False))
  p = jiggle(denoiser.init(jax.random.key(6), cfg.denoiser), jax.random.key(7))
  assert model.nn.count(p) < model.nn.count(tiny.denoiser)
  x = jax.random.normal(jax.random.key(8), (25, 9), jnp.float32)
  shuffled = links._replace(pos=links.pos[::-1], kin=links.kin[::-1])
  ablated = forward_fn(cfg, links, frame.scale)
  np.testing.assert_array_equal(ablated(p, x, 50, scene, links), ablated(p, x, 50, scene, shuffled))
  full = forward_fn(tiny.config, links, frame.scale)
  assert not np.allclose(full(tiny.denoiser, x, 50, scene, links), full(tiny.denoiser, x, 50, scene, shuffled))


def test_finite_on_degenerate_scene_and_one_link_hand(tiny, tmp_path):
  path = tmp_path / "paddle.urdf"
  path.write_text(ONE_LINK_URDF)
  one = trojax.load_hand(str(path))
  assert one.num_joints == 0 and int(one.features.mask.sum()) == 1
  flat = table_scene(planar=True)
  line = PointScene(np.linspace([0, 0, 0], [0.1, 0, 0], 512), np.zeros((2048, 3)))  # env: one point
  for s in (flat, line):
    scene, frame = graph.encode_scene(tiny.vqvae, tiny.config.patches, s.object_points, s.env_points)
    assert all(np.all(np.isfinite(a)) for a in scene)
    links = graph.link_inputs(one.features)
    x = jax.random.normal(jax.random.key(9), (25, 9), jnp.float32)
    out = forward_fn(tiny.config, links, frame.scale)(tiny.denoiser, x, 999, scene, links)
    assert np.all(np.isfinite(out))
  grasps = trojax.sample(tiny, flat, one, num_grasps=2, key=jax.random.key(0))
  assert grasps.q.shape == (2, 0) and np.all(np.isfinite(grasps.T_world_root))


# Patches and VQ-VAE -------------------------------------------------------------------------

def test_fps_and_groups():
  pts = jnp.asarray(np.random.default_rng(0).normal(size=(512, 3)), jnp.float32)
  idx = patches.farthest_point_sample(pts, 25)
  assert len(set(np.asarray(idx).tolist())) == 25
  perm = np.random.default_rng(1).permutation(512)
  idx_perm = patches.farthest_point_sample(pts[perm], 25)
  assert sorted(perm[np.asarray(idx_perm)].tolist()) == sorted(np.asarray(idx).tolist())
  p = patches.patches(pts, 25, 32)
  assert p.local.shape == (25, 32, 3)
  np.testing.assert_allclose(np.linalg.norm(p.local, axis=-1).max(axis=-1), 1.0, atol=1e-5)


def test_vqvae_straight_through_and_loss(tiny):
  cfg, p = tiny.config.object_vq, tiny.vqvae["object"]
  local = patches.patches(jnp.asarray(table_scene().object_points, jnp.float32), 25, cfg.points).local
  tok = vqvae.tokens(p, local)
  assert tok.shape == (25, cfg.token_dim)
  d = jnp.sum(jnp.square(tok[:, None] - p["codebook"][None]), -1)
  assert np.all(np.asarray(d.min(-1)) < 1e-10)  # every token is a codebook entry
  (value, metrics), g = jax.value_and_grad(lambda q: vqvae.loss(q, cfg, local), has_aux=True)(p)
  assert np.isfinite(value) and 1 <= int(metrics["codes_used"]) <= 25
  # The decoder's gradient reaches the encoder through the straight-through estimator.
  assert float(jnp.abs(g["point"][0]["w"]).max()) > 0 and float(jnp.abs(g["codebook"]).max()) > 0


# Representation -----------------------------------------------------------------------------

@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_representation_round_trip(dtype, hand):
  T, _ = random_configs(hand, 64, seed=0, dtype=dtype)
  frame = representation.Frame(jnp.asarray([0.1, -0.2, 0.3], dtype), jnp.asarray(0.07, dtype))
  x = representation.encode(T, frame)
  assert x.shape == (64, 9) and x.dtype == dtype
  np.testing.assert_allclose(representation.decode(x, frame), T, atol=1e-6)
  np.testing.assert_allclose(representation.encode(representation.decode(x, frame), frame), x, atol=1e-6)


# Diffusion ----------------------------------------------------------------------------------

def test_schedule():
  cfg = diffusion.DiffusionConfig()
  ab = diffusion.alpha_bar(cfg)
  assert ab.shape == (1000,) and np.all(np.diff(ab) < 0) and 0.999 < ab[0] < 1 and ab[-1] < 1e-4
  ts, prev = diffusion.ddim_timesteps(cfg)
  assert ts[0] == 999 and prev[-1] == -1 and len(ts) == 20 and np.all(prev[:-1] == ts[1:])
  t_star, M = diffusion.condition_start(cfg)
  assert abs((1 - ab[t_star]) - (np.pi / 2 / 1.596) ** 2) < 2e-3 and 1 <= M < 20


def training_batch(params, hands, seed=0):
  s = table_scene(seed)
  scene, frame = graph.encode_scene(params.vqvae, params.config.patches, s.object_points, s.env_points)
  xs, links = [], []
  for i, h in enumerate(hands):
    T, q = random_configs(h, 1, seed=i, dtype=jnp.float32)
    T = T.at[0, :3, 3].set(frame.centre - jnp.asarray([0.0, 0.0, 0.08], jnp.float32))
    T_link = trojax.forward_kinematics(h, T[0], q[0])[np.asarray(h.features.link_index)]
    T_link = jnp.where(jnp.asarray(h.features.mask)[:, None, None], T_link, jnp.eye(4))
    xs.append(representation.encode(T_link, frame))
    links.append(graph.link_inputs(h.features))
  stack = lambda *a: jnp.stack(a)
  B = len(hands)
  return diffusion.TrainBatch(jnp.stack(xs), jax.tree.map(stack, *links),
                              jax.tree.map(lambda a: jnp.broadcast_to(a, (B,) + a.shape), scene),
                              jnp.full((B,), frame.scale))


def test_loss_falls_10x_overfitting_one_batch(hand):
  params = model.init("tiny", key=jax.random.key(0))
  batch = training_batch(params, [hand, trojax.load_hand("procedural:11")])
  cfg = params.config
  opt = optim.AdamWConfig(lr=3e-3, warmup_steps=10, weight_decay=0.0, clip_norm=1.0)
  key = jax.random.key(1)  # the same timesteps and noise every step: one batch to memorise

  @jax.jit
  def step(p, state):
    (value, _), g = jax.value_and_grad(diffusion.loss, has_aux=True)(p, cfg, batch, key=key)
    p, state, _ = optim.update(opt, g, state, p)
    return p, state, value

  p, state = params.denoiser, optim.init(params.denoiser)
  losses = []
  for _ in range(100):
    p, state, value = step(p, state)
    losses.append(float(value))
  assert losses[-1] < losses[0] / 10, (losses[0], losses[-1])


def test_ddim_deterministic_with_fixed_key(tiny, scene_nodes, hand):
  scene, frame = scene_nodes
  links = graph.link_inputs(hand.features)
  run = jax.jit(lambda p, k: diffusion.sample_links(p, tiny.config, links, scene, frame.scale, key=k))
  a, b = run(tiny.denoiser, jax.random.key(0)), run(tiny.denoiser, jax.random.key(0))
  np.testing.assert_array_equal(a, b)
  assert not np.allclose(a, run(tiny.denoiser, jax.random.key(1)))
  assert a.shape == (25, 9) and np.all(np.isfinite(a))


@pytest.mark.parametrize("scan", [True, False])
def test_ddim_step_invariant_work_hoisted_changes_nothing(tiny, scene_nodes, hand, scan):
  # sample_links computes the scene's keys and values, the link geometry and every step's adaLN
  # modulations once, before the loop; the reference runs the whole denoiser at each step's t.
  scene, frame = scene_nodes
  links = graph.link_inputs(hand.features)
  cfg = dataclasses.replace(tiny.config, denoiser=dataclasses.replace(tiny.config.denoiser,
                                                                       scan_layers=scan))
  ts, ts_prev = diffusion.ddim_timesteps(cfg.diffusion)

  def reference(p, key):
    k0, k1 = jax.random.split(key)
    x_T = jax.random.normal(k0, (links.mask.shape[0], 9), jnp.float32)
    eps = lambda x, t: denoiser.apply(p, cfg.denoiser, x, t, links, scene, frame.scale)
    return diffusion.ddim(eps, x_T, cfg.diffusion, ts, ts_prev, jnp.asarray(ts), key=k1)

  hoisted = jax.jit(lambda p, k: diffusion.sample_links(p, cfg, links, scene, frame.scale, key=k))
  for seed in range(2):
    key = jax.random.key(seed)
    a, b = hoisted(tiny.denoiser, key), jax.jit(reference)(tiny.denoiser, key)
    assert not np.allclose(a[:3], 0)
    np.testing.assert_allclose(a, b, atol=2e-5, rtol=1e-5)


def test_palm_guidance_rotates_the_implied_palm():
  rng = np.random.default_rng(0)
  R = jax.vmap(trojax.se3.exp_so3)(jnp.asarray(rng.normal(size=(26, 3)), jnp.float32))
  x = jnp.concatenate([jnp.asarray(rng.normal(size=(25, 3)), jnp.float32),
                       trojax.se3.matrix_to_6d(R[:25])], axis=-1)
  w = jnp.asarray(rng.uniform(size=25), jnp.float32)
  R_lp = jax.vmap(trojax.se3.exp_so3)(jnp.asarray(rng.normal(size=(25, 3)), jnp.float32))
  palm = diffusion.palm_rotation(x, R_lp, w)
  np.testing.assert_allclose(diffusion.palm_rotation(diffusion.rotate_links(x, R[25]), R_lp, w),
                             R[25] @ palm, atol=1e-5)
  # s(M) = 0.5: the last step moves the palm halfway (in angle) to the target.
  guide = diffusion.palm_guide(R[25], R_lp, w, 4)
  after = diffusion.palm_rotation(guide(x, 4), R_lp, w)
  full = np.linalg.norm(trojax.se3.log_so3(R[25] @ palm.T))
  np.testing.assert_allclose(np.linalg.norm(trojax.se3.log_so3(R[25] @ after.T)), full / 2, atol=1e-4)


# trojax.sample ------------------------------------------------------------------------------

def test_sample_end_to_end(tiny, hand):
  s = table_scene()
  g = trojax.sample(tiny, s, hand, num_grasps=3, key=jax.random.key(0))
  L, J = hand.num_links, hand.num_joints
  assert isinstance(g, Grasps)
  assert g.T_world_root.shape == (3, 4, 4) and g.q.shape == (3, J)
  assert g.T_world_link.shape == (3, L, 4, 4) and g.ik_error.shape == (3,)
  assert all(np.all(np.isfinite(a)) for a in (g.T_world_root, g.q, g.T_world_link, g.ik_error))
  assert g.q.dtype == jnp.float32 and int(g.target_mask.sum()) == int(hand.features.mask.sum())
  assert np.all(np.asarray(g.q) >= hand.lower - 1e-5) and np.all(np.asarray(g.q) <= hand.upper + 1e-5)
  again = trojax.sample(tiny, s, hand, num_grasps=3, key=jax.random.key(0))
  np.testing.assert_array_equal(again.q, g.q)
  T, mask = denoise(tiny, s, hand, num_grasps=3, key=jax.random.key(0))
  np.testing.assert_allclose(np.asarray(T)[:, np.asarray(mask)], np.asarray(g.T_world_link)[:, np.asarray(mask)])
  R = trojax.se3.exp_so3(jnp.asarray([0.0, np.pi / 2, 0.0]))
  c = trojax.sample(tiny, s, hand, num_grasps=2, key=jax.random.key(1), condition=R)
  assert c.q.shape == (2, J) and np.all(np.isfinite(c.T_world_link))


def test_sample_evaluation_order(tiny, hand, monkeypatch):
  """`edge_attention` and `unroll` change how the denoiser is evaluated, not what it computes: on
  a GPU the default is GPU_ORDER (here its Pallas kernel emulated) with the layer loop unrolled,
  elsewhere "folded" with the model's own loop."""
  sample_lib = importlib.import_module("trojax.sample")  # the module (trojax.sample is the function)
  s = table_scene()
  assert tiny.config.denoiser.scan_layers
  factored, _ = denoise(tiny, s, hand, num_grasps=2, key=jax.random.key(3), edge_attention="factored",
                        unroll=False)
  on_cpu = sample_lib._evaluated_as(tiny, None, None).config.denoiser
  assert on_cpu.edge_attention == "folded" and on_cpu.scan_layers  # the CPU: folded, the stored loop
  assert not sample_lib._evaluated_as(tiny, None, True).config.denoiser.scan_layers
  folded, mask = denoise(tiny, s, hand, num_grasps=2, key=jax.random.key(3))
  m = np.asarray(mask)
  np.testing.assert_allclose(np.asarray(folded)[:, m], np.asarray(factored)[:, m], atol=1e-4)
  monkeypatch.setattr(sample_lib, "_on_gpu", lambda: True)
  monkeypatch.setattr(edge_softmax, "implementation", lambda: "interpret")
  monkeypatch.setattr(edge_mlp_softmax, "implementation", lambda: "interpret")
  on_gpu = sample_lib._evaluated_as(tiny, None, None).config.denoiser
  assert on_gpu.edge_attention == sample_lib.GPU_ORDER and not on_gpu.scan_layers
  assert sample_lib._evaluated_as(tiny, None, False).config.denoiser.scan_layers  # asked for: kept
  kernel, _ = denoise(tiny, s, hand, num_grasps=2, key=jax.random.key(3))
  np.testing.assert_allclose(np.asarray(kernel)[:, m], np.asarray(factored)[:, m], atol=1e-4)
  assert float(np.abs(np.asarray(factored)[:, m, :3, 3]).max()) > 1e-3  # not an empty comparison
  dense = dataclasses.replace(tiny, config=dataclasses.replace(
      tiny.config, denoiser=dataclasses.replace(tiny.config.denoiser, edge_attention="dense")))
  assert sample_lib._evaluated_as(dense, None, None).config.denoiser.edge_attention == "dense"  # kept
  with pytest.raises(trojax.TrojaxError, match="edge_attention"):
    trojax.sample(tiny, s, hand, num_grasps=1, key=jax.random.key(0), edge_attention="flash")
  with pytest.raises(trojax.TrojaxError, match="unroll"):
    trojax.sample(tiny, s, hand, num_grasps=1, key=jax.random.key(0), unroll="yes")


def test_sample_rejects_bad_inputs(tiny, hand):
  s = table_scene()
  with pytest.raises(trojax.TrojaxError, match="env_points"):
    trojax.sample(tiny, PointScene(s.object_points, s.env_points[:10]), hand, num_grasps=1, key=jax.random.key(0))
  with pytest.raises(trojax.TrojaxError, match="condition"):
    trojax.sample(tiny, s, hand, num_grasps=1, key=jax.random.key(0), condition=np.ones((3, 3)))
  with pytest.raises(trojax.TrojaxError, match="num_grasps"):
    trojax.sample(tiny, s, hand, num_grasps=0, key=jax.random.key(0))


@pytest.mark.parametrize("mode", ["factored", "dense", "folded"])
def test_flop_count_matches_xla(mode, tiny, scene_nodes, hand):
  """The analytic count the benchmark reports agrees with XLA's (layer loop unrolled); the
  folded order's weight products (once a call) are counted apart."""
  scene, frame = scene_nodes
  links = graph.link_inputs(hand.features)
  cfg = dataclasses.replace(tiny.config.denoiser, edge_attention=mode, scan_layers=False)
  x = jnp.zeros((25, 9), jnp.float32)
  flops = _xla_flops(lambda p, x: denoiser.apply(p, cfg, x, 5, links, scene, frame.scale), tiny.denoiser, x)
  assert abs(flops / (denoiser.flops(cfg) + denoiser.fold_flops(cfg)) - 1) < 0.1


def _xla_flops(fn, *args):
  cost = jax.jit(fn).lower(*args).compile().cost_analysis()
  return (cost[0] if isinstance(cost, (list, tuple)) else cost)["flops"]


def test_flop_count_shares_the_scene_among_batched_graphs(tiny, scene_nodes, hand):
  """What vmap computes once per scene and timestep: XLA's saving per graph at B = 4 is the count's."""
  scene, frame = scene_nodes
  links = graph.link_inputs(hand.features)
  cfg = dataclasses.replace(tiny.config.denoiser, scan_layers=False)
  one = lambda p, x: denoiser.apply(p, cfg, x, 5, links, scene, frame.scale)
  x = jnp.zeros((4, 25, 9), jnp.float32)
  per_graph = {1: _xla_flops(one, tiny.denoiser, x[0]),
               4: _xla_flops(jax.vmap(one, in_axes=(None, 0)), tiny.denoiser, x) / 4}
  K = scene.obj_centre.shape[0] + scene.env_centre.shape[0]
  count = {b: denoiser.flops(cfg, scene_nodes=K, graphs_per_scene=b, graphs_per_timestep=b) for b in (1, 4)}
  saving = per_graph[1] - per_graph[4]
  assert saving > 0.02 * per_graph[1]  # the property is not lost in the noise of the counts
  assert abs(saving / (count[1] - count[4]) - 1) < 0.05
