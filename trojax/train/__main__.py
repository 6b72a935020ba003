"""python -m trojax.train --preset NAME [--data DIR] [--out DIR] [--resume [CKPT]] [--key.sub=value ...]

Examples:
  python -m trojax.train --preset tiny                          # the main job: data, VQ-VAE, denoiser, MJX check (CPU, ~10 min)
  python -m trojax.train --preset tiny --data DIR               # train on a dataset (trojax.data.generate)
  python -m trojax.train --preset tiny --stage vqvae --out runs/vq
  python -m trojax.train --preset tiny --init runs/vq --out runs/dm
  python -m trojax.train --preset 10M --out runs/10m --optim.lr=2e-4 --batch_per_device=32
  python -m trojax.train --preset 10M --out runs/10m --resume   # continue from the latest checkpoint
Any config field is an override by its dotted name (`--print-config` lists them with their values).
"""

from __future__ import annotations

import argparse
import json
import sys


def _parser(presets, stages) -> argparse.ArgumentParser:
  p = argparse.ArgumentParser(prog="python -m trojax.train", description=__doc__.split("\n")[0],
                              epilog="Other fields: --key.sub=value, e.g. --optim.lr=3e-4 "
                                     "--data.hands=32 --eval.every=500 --log.progress=false",
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--preset", default="tiny", choices=presets, help="training preset (default tiny)")
  p.add_argument("--data", metavar="DIR", help="dataset folder (python -m trojax.data.generate); "
                 "default: tiny runs the main job (makes its own), other presets synthetic geometry")
  p.add_argument("--out", metavar="DIR", help="output folder (default runs/PRESET-STAGE)")
  p.add_argument("--stage", choices=stages, help="vqvae or diffusion (default diffusion)")
  p.add_argument("--steps", type=int, help="total steps")
  p.add_argument("--init", metavar="CKPT", help="start from this checkpoint's parameters")
  p.add_argument("--resume", nargs="?", const=True, default=False, metavar="CKPT",
                 help="continue from the latest checkpoint in OUT (or from CKPT)")
  p.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
  return p


def main(argv=None) -> int:
  from trojax.train import shard, xla

  shard.initialize_distributed()  # before any other JAX call
  xla.use_training_flags()  # before the backend starts: XLA reads XLA_FLAGS once
  from trojax.errors import TrojaxError
  from trojax.train import config as config_lib
  from trojax.train.loop import train

  args, rest = _parser(list(config_lib.presets()), config_lib.STAGES).parse_known_args(argv)
  try:
    cfg = config_lib.apply_overrides(config_lib.preset(args.preset), config_lib.parse_overrides(rest))
    for flag, name in (("data", "data.dir"), ("stage", "stage"), ("steps", "steps"), ("init", "init")):
      if getattr(args, flag) is not None:
        cfg = config_lib.replace(cfg, name, getattr(args, flag))
    if args.print_config:
      print(json.dumps(config_lib.to_dict(cfg), indent=1))
      return 0
    if (args.preset == "tiny" and not rest and args.resume is False
        and all(getattr(args, f) is None for f in ("data", "stage", "steps", "init"))):
      from trojax.train import main_job

      main_job.run(args.out or "runs/tiny")
      return 0
    out = args.out or f"runs/{args.preset}-{cfg.stage}"
    result = train(cfg, out, resume=args.resume)
  except TrojaxError as e:
    print(f"python -m trojax.train: error: {e}", file=sys.stderr)
    return 2
  last = next((x for x in reversed(result.losses) if x is not None), None)
  print(f"trained {cfg.preset} ({cfg.stage}) to step {result.step}, {result.skipped} skipped, "
        f"last loss {last if last is None else f'{last:.4g}'}; checkpoint {result.checkpoint}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
