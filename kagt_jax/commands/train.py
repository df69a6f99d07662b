"""Train a model of the family (default: KAGT, st_graph) on one leave-one-out scene.

    python bin/train.py --scene hotel
    python bin/train.py --scene eth --model s_graph --alpha 0.1 --epochs 50 --seed 1
    python bin/train.py --config configs/ablation_t_graph.toml --scene zara1
    python bin/train.py --scene hotel --resume          # continue an interrupted run
    python bin/train.py --config runs/x/config.json     # a run's own config.json
    python bin/train.py --data-root DIR --scene mine     # your data: DIR/mine/{train,val}/

Writes ``--workdir`` (default ``runs/<scene>-<model>-a<alpha>-s<seed>``): config.json,
metrics.jsonl (one line per epoch), best.json and orbax checkpoints (latest and best by
validation NLL). Evaluate with ``python bin/eval.py --run <workdir>``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from kagt_jax.commands.options import add_conversion, conversion
from kagt_jax.variants import VARIANTS


def devices_arg(text: str):
    """``--devices``: ``auto`` or a count of at least 1 (an argparse ``type``; the benchmarks
    read the same option)."""
    if text == "auto":
        return text
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be 'auto' or a whole number (got {text!r})") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1 (got {n})")
    return n


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--config", default=None, help="a configs/*.toml file (default: the paper's)")
    p.add_argument("--scene", default=None,
                   help="eth, hotel, univ, zara1, zara2, or any scene folder under --data-root "
                        "(one with train/ and val/ inside)")
    p.add_argument("--model", default=None, choices=list(VARIANTS))
    p.add_argument("--alpha", type=float, default=None, help="MMD weight (paper: 0.3)")
    p.add_argument("--epochs", type=int, default=None,
                   help="epochs to train (default: the config's train.epochs; the paper's "
                        "config: 250)")
    p.add_argument("--lr", type=float, default=None,
                   help="the SGD learning rate before train.lr_decay_epoch (paper: 0.01)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--data-seed", type=int, default=None, help="the shuffle's seed")
    p.add_argument("--max-train-windows", type=int, default=None,
                   help="train on a random subset of this many windows (smoke runs)")
    p.add_argument("--workdir", default=None)
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint")
    p.add_argument("--resume-from", choices=["latest", "best"], default="latest",
                   help="with --resume: the checkpoint to continue from (best: when the latest "
                        "one is damaged)")
    p.add_argument("--data-root", default=None)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_conversion(p)
    tb = p.add_mutually_exclusive_group()
    tb.add_argument("--tensorboard", dest="tensorboard", action="store_true", default=None,
                    help="write TensorBoard event files under WORKDIR/tb (default: when "
                         "tensorboardX is installed, pip install -e \".[tensorboard]\")")
    tb.add_argument("--no-tensorboard", dest="tensorboard", action="store_false")
    p.add_argument("--devices", type=devices_arg, default="auto",
                   help="split each update's micro-batches over this many CPU devices (cores); "
                        "default auto: 2 where this process may use 2 cores or more, else 1 "
                        "(docs/decisions.md, \"Two devices by default in bin/train.py\"); "
                        "the count is recorded in metrics.jsonl")
    p.add_argument("--no-compile-cache", action="store_true",
                   help="do not use the persistent compilation cache (kagt_jax.runtime)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    a = parse_args(argv)
    # The config and the data folders are checked before JAX is imported (a refused command
    # line answers at once); the files themselves are read and checked by train().
    from kagt_jax.config import load_config
    from kagt_jax.data import resolve_data_root, split_files
    from kagt_jax.errors import UserError

    try:
        cfg = load_config(a.config)
        over: dict = {"train": {}, "model": {}}
        for arg, sec, key in (("alpha", "train", "alpha"), ("epochs", "train", "epochs"),
                              ("lr", "train", "lr"),
                              ("seed", "train", "seed"), ("data_seed", "train", "data_seed"),
                              ("max_train_windows", "train", "max_train_windows"),
                              ("model", "model", "variant")):
            if getattr(a, arg) is not None:
                over[sec][key] = getattr(a, arg)
        over["data"] = conversion(a)  # pixels, frame rate (recorded in config.json)
        if a.data_root:  # recorded in config.json: a run on own data says where it was
            over["data"]["data_root"] = str(Path(a.data_root).resolve())
        cfg = cfg.replace(**over, **({"scene": a.scene} if a.scene else {}))
        from kagt_jax.config import validate

        validate(cfg)
        root = resolve_data_root(cfg.data.data_root)  # --data-root is in cfg by now
        for split in ("train", "val"):
            split_files(root, cfg.scene, split)
    except (UserError, FileNotFoundError) as e:  # DataError is a UserError
        print(f"error: {e}", file=sys.stderr)
        return 2
    from kagt_jax.runtime import configure

    configure(devices=a.devices if a.devices == "auto" or a.devices > 1 else None,
              cache=not a.no_compile_cache)
    from kagt_jax.errors import TrainingDiverged
    from kagt_jax.training.loop import default_workdir, train

    workdir = a.workdir or default_workdir(cfg)
    print(f"training {cfg.model.variant} on {cfg.scene} (alpha {cfg.train.alpha:g}, seed "
          f"{cfg.train.seed}, {cfg.train.epochs} epochs) -> {workdir}", file=sys.stderr)
    try:
        r = train(cfg, workdir, resume=a.resume, data_root=a.data_root, progress=not a.quiet,
                  devices=a.devices, resume_from=a.resume_from,
                  report=lambda line: print(line, file=sys.stderr), tensorboard=a.tensorboard)
    except (UserError, FileExistsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except TrainingDiverged as e:
        print(f"error: {e}", file=sys.stderr)
        return 3
    # epochs counted from 1, as the progress line counts them (the run folder's
    # checkpoints/<n> and best.json count from 0)
    print(f"done in {r['wall_s']:.1f} s; best validation NLL {r['best_val']:.4f} at epoch "
          f"{r['best_epoch'] + 1}/{cfg.train.epochs}; evaluate with: python bin/eval.py "
          f"--run {workdir}")
    return 0



def cli() -> int:
    """The ``kagt-train`` entry point (and ``bin/train.py``)."""
    from kagt_jax.cli import run_cli

    return run_cli(main)


if __name__ == "__main__":
    sys.exit(cli())
