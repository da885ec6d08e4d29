"""`trainer fit`: train the Scale-Aware Prompt Encoder (`trainer.training.fit.Trainer`).

    trainer fit                                   # the device's default recipe on the datasets under data/
    trainer fit --config configs/train/NAME.yaml [--resume] [--backbone-weights PATH] [--set KEY=VALUE]

Without --config the recipe is chosen for the device (`trainer.training.defaults`).
"""

from __future__ import annotations

import contextlib
import os
import shlex
import signal
import sys
from pathlib import Path

from trainer.data.errors import DataError
from trainer.errors import CLIError
from trainer.run.config import ConfigError, load_config, merge, parse_set
from trainer.run.guard import GuardError
from trainer.run.resolve import FINAL_WEIGHTS, CheckpointNotFound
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
        with _signals_stop() as stopped_by:
            try:
                Trainer(cfg, allow_data_mismatch=args.allow_data_mismatch).fit(
                    resume=args.resume, stop_after=args.stop_after, overwrite=args.overwrite)
            except KeyboardInterrupt:
                if _main_rank():
                    print(stopped_note(cfg, args, stopped_by[0] or "SIGINT"), file=sys.stderr, flush=True)
                return 128 + (signal.SIGTERM if stopped_by[0] == "SIGTERM" else signal.SIGINT)
        if _main_rank() and (not (Path(cfg.out_dir) / FINAL_WEIGHTS).is_file() or args.stop_after is not None):
            note = stopped_note(cfg, args, f"--stop-after {args.stop_after}")
            if note:
                print(note, flush=True)
    except (ConfigError, DataError, ResumeError, CheckpointNotFound, GuardError) as e:
        raise CLIError(str(e)) from None
    return 0


def _main_rank() -> bool:
    return os.environ.get("RANK", "0") == "0"  # torchrun's ranks share the run: one says where it stopped


@contextlib.contextmanager
def _signals_stop():
    """SIGTERM (a scheduler's preemption, `kill`) stops the run as Ctrl-C does, so the note below is printed;
    yields a one-element list that names the signal that arrived."""
    got: list[str | None] = [None]

    def on_term(signum, frame):
        got[0] = "SIGTERM"
        raise KeyboardInterrupt

    try:
        old = signal.signal(signal.SIGTERM, on_term)
    except ValueError:  # not the main thread: leave the signals alone
        yield got
        return
    try:
        yield got
    finally:
        signal.signal(signal.SIGTERM, old)


def resume_command(args) -> str:
    """The `trainer fit` command line that continues this run (the same config and overrides, --resume)."""
    parts = ["trainer", "fit"]
    for flag, value in (("--config", args.config), ("--out-dir", args.out_dir),
                        ("--backbone-weights", args.backbone_weights), ("--init-weights", args.init_weights)):
        if value:
            parts += [flag, value]
    for kv in args.set:
        parts += ["--set", kv]
    if args.allow_data_mismatch:
        parts.append("--allow-data-mismatch")
    return shlex.join([*parts, "--resume"])


def stopped_note(cfg, args, why: str) -> str | None:
    """Where a run that stopped before `optim.steps` left its checkpoint and how to continue (None: it finished)."""
    from trainer.run.state import CheckpointManager, read_state

    out = Path(cfg.out_dir)
    try:
        latest = CheckpointManager(out, 1).latest()
        step = read_state(latest)["step"] if latest is not None else None
    except (ResumeError, KeyError):
        latest, step = None, None
    if isinstance(step, int) and step >= cfg.optim.steps and (out / FINAL_WEIGHTS).is_file():
        return None
    if latest is None:
        return (f"trainer fit: stopped ({why}) before its first checkpoint (checkpoint.every = "
                f"{cfg.checkpoint.every} steps): nothing to resume in {out}")
    return (f"trainer fit: stopped ({why}) at step {step} of {cfg.optim.steps}: its checkpoint is {latest} "
            f"({out}/{FINAL_WEIGHTS} is written when the run finishes); continue with `{resume_command(args)}`; "
            f"`--checkpoint {out}` evaluates, predicts or exports this checkpoint")
