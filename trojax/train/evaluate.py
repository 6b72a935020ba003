"""The evaluation hook: every `eval.every` steps (and at the end) an evaluator scores the params.

An evaluator is any callable `(params, step) -> {name: number}`; `EVALUATORS` maps
`--eval.kind` names to factories `(TrainConfig) -> evaluator`, and `register` adds one. The
issue asks for the MJX success rate and diversity of grasps sampled on held-out objects: "mjx"
(MJXEvaluator, below) does that on a dataset's held-out objects. "synthetic", for runs on the
synthetic source, samples grasps for held-out synthetic scenes and hands (procedural:1_000_000
+ i, never trained on) and reports what can be measured without a
simulator: finiteness, the IK error of the retargeted grasps, how near the hand comes to the
object, and the spread of the wrist positions (a crude diversity).
"""

from __future__ import annotations

import dataclasses
import itertools
import threading
from typing import Callable, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from trojax.errors import TrojaxError
from trojax.model.params import Params


class Evaluator(Protocol):
  def __call__(self, params: Params, step: int) -> dict[str, float]: ...


EVALUATORS: dict[str, Callable] = {}


def register(name: str, factory: Callable) -> None:
  """`factory(train_config) -> evaluator`; selected with --eval.kind=name."""
  EVALUATORS[name] = factory


def make(cfg) -> Evaluator | None:
  if cfg.eval.every <= 0:
    return None
  if cfg.eval.kind not in EVALUATORS:
    raise TrojaxError(f"eval.kind: no evaluator {cfg.eval.kind!r}; known: {', '.join(EVALUATORS)}")
  return EVALUATORS[cfg.eval.kind](cfg)


def _local(params: Params) -> Params:
  """Replicated (possibly multi-host) params -> an uncommitted copy on the default device, as
  `trojax.load_checkpoint` gives them, so evaluation and users share one compiled program."""
  from trojax.train import shard

  return jax.tree.map(jnp.asarray, shard.to_host(params))


class SyntheticEvaluator:
  """Held-out synthetic scenes; geometry only, no success rate (see the module docstring)."""

  def __init__(self, cfg):
    from trojax.train.synthetic import SyntheticSource

    e = cfg.eval
    data = dataclasses.replace(cfg.data, hands=e.hands, library_hands=())
    source = SyntheticSource(data, global_batch=1, held_out=True)
    self.scenes = [source.scene(j) for j in range(e.hands * e.scenes)]
    self.grasps, self.ik_seeds = e.grasps, e.ik_seeds
    self.key = jax.random.key(cfg.seed + 1)

  def __call__(self, params: Params, step: int) -> dict[str, float]:
    import trojax

    params = _local(params)
    finite, ik, near, spread = [], [], [], []
    for i, (scene, hand) in enumerate(self.scenes):
      g = trojax.sample(params, scene, hand, num_grasps=self.grasps, num_seeds=self.ik_seeds,
                        key=jax.random.fold_in(self.key, i))
      T = np.asarray(g.T_world_link)[:, np.asarray(g.target_mask)]  # (G,n,4,4) denoised targets
      ok = np.all(np.isfinite(T), axis=(1, 2, 3)) & np.isfinite(np.asarray(g.ik_error))
      finite.append(ok)
      if ok.any():
        ik.append(np.asarray(g.ik_error)[ok])
        d = np.linalg.norm(T[ok][:, :, None, :3, 3] - scene.object_points[None, None], axis=-1)
        near.append(d.min(axis=(1, 2)))  # nearest graph link to the object, per grasp
        wrist = np.asarray(g.T_world_root)[ok][:, :3, 3]
        spread.append(np.linalg.norm(wrist - wrist.mean(axis=0), axis=-1).mean())
    cat = lambda xs: np.concatenate(xs) if xs else np.full(1, np.nan)
    return {"finite": float(np.mean(np.concatenate(finite))),
            "ik_error_mean": float(np.mean(cat(ik))), "ik_error_median": float(np.median(cat(ik))),
            "nearest_link_m": float(np.mean(cat(near))),
            "wrist_spread_m": float(np.mean(spread)) if spread else float("nan")}


register("synthetic", SyntheticEvaluator)


def _eval_sim():
  from trojax.sim.build import SimOptions

  # Obstacles as the oriented boxes stage 3 settled them as, and each collision function limited
  # to its 32 nearest pairs: the first check of an Allegro scene with 24 obstacles (2 cores)
  # took 6 min with their hulls, 221 s as boxes, 69 s with both (MJX otherwise computes every
  # listed pair). A training-time monitor; the protocol's own default checks every pair.
  return SimOptions(obstacle_geometry="box", max_geom_pairs=32)


def first_scenes(held, n: int) -> list:
  """The first annotation of each of `n` distinct scenes of a dataset view (or a list of its
  annotations), one hand at a time in turn: a dataset lists each hand's annotations together,
  and the first scenes of a four-hand held-out view were all Allegro's, a hand with no training
  rows there (docs/BENCHMARKS.md, 2026-12-21). With one hand these are the view's first `n`
  distinct scenes."""
  scenes: dict[int, object] = {}
  for i in range(len(held)):
    scenes.setdefault(held[i].scene_id, held[i])
  return hands_in_turn(list(scenes.values()))[:n]


def hands_in_turn(annotations: list) -> list:
  """`annotations` reordered to take one of each (hand, hand_params) in turn, each hand's in order."""
  groups: dict[tuple[str, str], list] = {}
  for a in annotations:
    groups.setdefault((a.hand, a.hand_params), []).append(a)
  rows = itertools.zip_longest(*groups.values())
  return [a for row in rows for a in row if a is not None]


def rates_by_hand(names: list[str], successes: list[int], grasps: int) -> dict[str, float]:
  """`success_rate_<hand>` of each hand over its scenes (scene i: hand `names[i]`, `successes[i]`
  of `grasps`), when there are several hands: a hand the training never saw then shows apart."""
  if len(set(names)) < 2:
    return {}
  out = {}
  for n in dict.fromkeys(names):
    mine = [c for m, c in zip(names, successes) if m == n]
    out[f"success_rate_{n}"] = sum(mine) / (len(mine) * grasps)
  return out


class MJXEvaluator:
  """Held-out objects of the dataset (`data.dir`): sample grasps, retarget, check in MJX.

  Takes up to `eval.scenes` annotations of held-out target objects (trojax.train.data.split),
  one per scene and the hands in turn (`first_scenes`), rebuilds each scene, samples
  `eval.grasps` grasps with `trojax.sample` and runs the clutter protocol (trojax.sim.check):
  success rate over all grasps (with several hands, `success_rate_<hand>` for each), T(R,O)'s
  diversity (trojax.sim.metrics.diversity_std) over each scene's successful ones, averaged (NaN
  when no scene has two), the failure reasons, and `data_success_rate`: the same protocol and
  options on the first scenes x grasps held-out annotations (hands in turn), each in its own
  scene (computed once; eval.data_reference), the rate a model that reproduced its data would
  reach. With `eval.relax` `unrelaxed_success_rate` is the same protocol on the grasps as
  sampled, in C MuJoCo, and those it rejects at once for penetration are relaxed before the MJX
  check (trojax.sim.relax, as stage 1 relaxes its own; `checked`). With `eval.close`,
  `closed_success_rate` checks the same wrists, in C MuJoCo, with each finger closed from the
  checked q until it touches the target's hull: the model's wrist poses under a simple grasp
  controller that replaces its q (an untrained model's wrists get nothing from it,
  docs/BENCHMARKS.md). Each sampled scene compiles its own simulation once; later evaluations
  reuse it, and `start_warm(params)` compiles them (and the sampler) in a thread while training
  runs, which the first evaluation waits for (the training loop starts it; on a CPU one scene's
  MJX compile takes ~105 s). The reference runs in C MuJoCo
  (trojax.sim.check.reference_check_grasps), which needs no compile: every annotation is a scene
  of its own (its target's resting pose), and an MJX program per annotation would cost minutes.
  After a call, `last` holds per scene with a finite sample what was checked (item index,
  T_world_root, q, reason), for trojax.train.report's pictures, and its counts (`success`, and
  `unrelaxed` / `closed` where enabled; `ik_error` of every sample), for per-hand breakdowns
  (experiments/bench_checkpoint.py).
  """

  def __init__(self, cfg):
    from trojax.train.data import split

    if cfg.data.dir is None:
      raise TrojaxError("eval.kind=mjx: needs a dataset (--data DIR) to take held-out scenes from")
    _, held = split(cfg)
    if len(held) == 0:
      raise TrojaxError(f"eval.kind=mjx: no held-out annotations in {cfg.data.dir}; set data.held_out "
                        f"or data.held_out_fraction")
    self.grasps, self.ik_seeds = cfg.eval.grasps, cfg.eval.ik_seeds
    rows = [held[i] for i in range(len(held))]  # read once: scenes and references both take from it
    firsts = first_scenes(rows, cfg.eval.scenes)
    self.items = [(a.scene(), a.hand_model(), a.target_id) for a in firsts]
    self.hands = [(a.hand, a.hand_params) for a in firsts]  # row names, for pictures (train/report.py)
    self.last: list[dict] = []  # what the latest call checked (the class docstring)
    self.references = hands_in_turn(rows)[:cfg.eval.scenes * cfg.eval.grasps]
    self.data_reference, self.data_success_rate = cfg.eval.data_reference, None
    self.relax, self.close = cfg.eval.relax, cfg.eval.close
    self.key = jax.random.key(cfg.seed + 2)
    self._warming: threading.Thread | None = None
    self.warm_error: Exception | None = None

  def _hand_names(self) -> list[str]:
    """Each item's hand, by name (with its derived-hand parameters when it has some)."""
    return [h if not p else f"{h}({p})" for h, p in self.hands]

  def start_warm(self, params: Params) -> None:
    """Compile, in a daemon thread, what the first evaluation runs: the sampler for params of
    this shape (one sample of each scene, values unused) and each scene's MJX check for
    `eval.grasps` grasps (trojax.sim.compile_check, nothing simulated)."""
    if self._warming is None:
      self._warming = threading.Thread(target=self._warm, args=(params,), name="trojax-eval-warm", daemon=True)
      self._warming.start()

  def _warm(self, params: Params) -> None:
    import trojax
    from trojax.sim.check import compile_check

    try:
      for scene, hand, _ in self.items:
        trojax.sample(params, scene, hand, num_grasps=self.grasps, num_seeds=self.ik_seeds, key=self.key)
        compile_check(hand, scene, self.grasps, protocol="clutter", options=_eval_sim())
    except Exception as e:  # the evaluation itself compiles again and raises what is wrong
      self.warm_error = e

  def ready(self) -> bool:
    """True once nothing is left compiling in the warm-up thread (or none was started)."""
    return self._warming is None or not self._warming.is_alive()

  def _join(self) -> None:
    if self._warming is not None:
      self._warming.join()

  def sample(self, params: Params, i: int):
    """Scene i's grasps as trojax.sample returns them (its key: fold_in(self.key, i))."""
    import trojax

    scene, hand, _ = self.items[i]
    return trojax.sample(params, scene, hand, num_grasps=self.grasps, num_seeds=self.ik_seeds,
                         key=jax.random.fold_in(self.key, i))

  def sampled(self, params: Params, i: int, grasps=None) -> tuple[np.ndarray, np.ndarray]:
    """Scene i's sampled grasps (`grasps`, or sampled here) with finite values, q within limits
    -> (G,4,4), (G,J) float64."""
    g = self.sample(params, i) if grasps is None else grasps
    hand = self.items[i][1]
    T, q = np.asarray(g.T_world_root, np.float64), np.asarray(g.q, np.float64)
    ok = np.all(np.isfinite(T), axis=(1, 2)) & np.all(np.isfinite(q), axis=1)
    return T[ok], np.clip(q[ok], hand.lower, hand.upper)

  def checked(self, scene, hand, T, q, reason=None) -> tuple[np.ndarray, np.ndarray]:
    """The grasps the check runs. With `eval.relax`, those the clutter check rejects at once as
    sampled (penetration of the object or the environment; `reason` (G,): the C MuJoCo check's
    reasons for T, q, computed here when not given) are relaxed for that check (one C MuJoCo
    process: fingers opened, the wrist backed off the object and the environment); the others go
    as sampled. Relaxing a grasp the check would simulate anyway only loosens it: relaxed whole,
    the main job's 8 of 16 held-out grasps that held as sampled all failed by not_lifted
    (2026-12-21). Without `eval.relax`, every grasp goes as sampled."""
    from trojax.sim.check import PENETRATION_ENV, PENETRATION_OBJECT
    from trojax.sim.relax import relax_scenes

    if not self.relax:
      return T, q
    if reason is None:
      reason = self._reference(scene, hand, T, q).reason
    bad = np.isin(np.asarray(reason), (PENETRATION_ENV, PENETRATION_OBJECT))
    if not bad.any():
      return T, q
    (Tr, qr, _), = relax_scenes(hand, [(scene, T[bad], q[bad])], protocol="clutter", options=_eval_sim())
    T, q = T.copy(), q.copy()
    T[bad], q[bad] = Tr, qr
    return T, q

  @staticmethod
  def closed(scene, hand, T, q) -> np.ndarray:
    """(G,J) q of the checked grasps with each finger closed from it until it touches the target's
    hull (trojax.sim.grasps.close_until_contact, the hand's own feature points); wrists kept."""
    from trojax.sim.closing import closing_signs
    from trojax.sim.grasps import close_until_contact

    signs = closing_signs(hand)
    return np.stack([close_until_contact(hand, T[k], scene, q0=q[k], signs=signs) for k in range(len(T))])

  def _check(self, scene, hand, T, q):
    from trojax.sim.check import check_grasps

    # batch_size = grasps: one compiled program per scene, whatever the count of finite samples.
    return check_grasps(hand, scene, T, q, protocol="clutter", options=_eval_sim(),
                        batch_size=self.grasps)

  @staticmethod
  def _reference(scene, hand, T, q):
    """The GraspReport of the same protocol and options in C MuJoCo (no compile)."""
    from trojax.sim.check import reference_check_grasps

    return reference_check_grasps(hand, scene, T, q, protocol="clutter", options=_eval_sim())

  def _data_success_rate(self) -> float:
    ok = [bool(self._reference(a.scene(), a.hand_model(), a.T_world_root[None], a.q[None]).success[0])
          for a in self.references]
    return float(np.mean(ok))

  def __call__(self, params: Params, step: int) -> dict[str, float]:
    from trojax.sim.check import REASONS
    from trojax.sim.metrics import diversity_std

    self._join()
    params = _local(params)
    succ, raw, closed, T_all, q_all = 0, 0, 0, [], []
    per_item = [0] * len(self.items)
    reasons = np.zeros(len(REASONS), int)
    self.last = []
    for i, (scene, hand, _) in enumerate(self.items):
      g = self.sample(params, i)
      T, q = self.sampled(params, i, g)  # a non-finite sample counts as a failure
      if not len(T):
        continue
      rec = dict(item=i, ik_error=np.asarray(g.ik_error))
      if self.relax:
        before = self._reference(scene, hand, T, q)
        rec["unrelaxed"] = int(np.asarray(before.success).sum())
        raw += rec["unrelaxed"]
        T, q = self.checked(scene, hand, T, q, reason=before.reason)
      rep = self._check(scene, hand, T, q)
      s = np.asarray(rep.success)
      succ += int(s.sum())
      per_item[i] = int(s.sum())
      reasons += np.bincount(np.asarray(rep.reason), minlength=len(REASONS))
      T_all.append(T[s])
      q_all.append(q[s])
      if self.close:
        shut = self._reference(scene, hand, T, self.closed(scene, hand, T, q))
        rec["closed"] = int(np.asarray(shut.success).sum())
        closed += rec["closed"]
      self.last.append(dict(rec, T_world_root=T, q=q, reason=np.asarray(rep.reason), success=per_item[i]))
    total = len(self.items) * self.grasps
    out = {"success_rate": succ / total, "grasps": total}
    out.update(rates_by_hand(self._hand_names(), per_item, self.grasps))
    if self.relax:
      out["unrelaxed_success_rate"] = raw / total
    if self.close:
      out["closed_success_rate"] = closed / total
    # Diversity over the successes of each scene (vectors of different hands do not mix), averaged.
    div = [diversity_std(T, q) for T, q in zip(T_all, q_all) if len(T) >= 2]
    out["diversity"] = float(np.mean(div)) if div else float("nan")
    out.update({f"fail_{n}": int(c) for n, c in zip(REASONS, reasons) if n != "success" and c})
    if self.data_reference:
      if self.data_success_rate is None:
        self.data_success_rate = self._data_success_rate()
      out["data_success_rate"] = self.data_success_rate
    return out


register("mjx", MJXEvaluator)
