"""`trainer fit`: train the Scale-Aware Prompt Encoder (`trainer.training.fit.Trainer`).

    trainer fit                                   # the device's default recipe on the datasets under data/
    trainer fit --config configs/train/NAME.yaml [--resume] [--backbone-weights PATH] [--set KEY=VALUE]

Without --config the recipe is chosen for the device (`trainer.training.defaults`).
"""

from __future__ import annotations

import sys

from trainer.data.errors import DataError
from trainer.errors import CLIError
from trainer.run.config import ConfigError, load_config, merge, parse_set
from trainer.run.guard import GuardError
from trainer.run.resolve import CheckpointNotFound
from trainer.run.state import ResumeError
from trainer.training.fit import Trainer


def add_parser(sub) -> None:
    p = sub.add_parser("fit", help="train the SAPE (frozen DA-v2 backbone) from a YAML config")
    p.add_argument("--config", default=None,
                   help="configs/train/NAME.yaml (default: the device's recipe on the datasets under data/)")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in out_dir")
    p.add_argument("--overwrite", action="store_true",
                   help="delete the run already in out_dir and start over (without it, a fresh run there is refused)")
    p.add_argument("--allow-data-mismatch", action="store_true",
                   help="train on an incomplete datagen dataset, or resume although its shards changed")
    p.add_argument("--backbone-weights", default=None, help="official depth_anything_v2_vit*.pth (overrides config)")
    p.add_argument("--init-weights", default=None, help="official Any2Full_vit*.pth to start the SAPE from")
    p.add_argument("--out-dir", default=None, help="override out_dir")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set optim.steps=100 (repeatable)")
    p.add_argument("--stop-after", type=int, default=None, metavar="N",
                   help="checkpoint and exit after N more steps (for preemptible jobs; continue with --resume)")


def run(args) -> int:
    from trainer.training import defaults

    try:
        over = parse_set(args.set)
        if args.backbone_weights:
            over = merge(over, {"model": {"backbone_weights": args.backbone_weights}})
        if args.init_weights:
            over = merge(over, {"model": {"init_weights": args.init_weights}})
        if args.out_dir:
            over["out_dir"] = args.out_dir
        if args.config is None:
            path, device = defaults.default_config()
            over = merge({"data": {"discover": defaults.DATA_DIR}}, over)
            cfg = load_config(path, over)
            defaults.use_rendered_sensors(cfg, over)
            print(defaults.describe_choice(path, device, cfg), flush=True)
        else:
            cfg = load_config(args.config, over)
        for note in cfg.skipped_sources:
            print(f"trainer fit: {note}", file=sys.stderr)
        Trainer(cfg, allow_data_mismatch=args.allow_data_mismatch).fit(
            resume=args.resume, stop_after=args.stop_after, overwrite=args.overwrite)
    except (ConfigError, DataError, ResumeError, CheckpointNotFound, GuardError) as e:
        raise CLIError(str(e)) from None
    return 0
