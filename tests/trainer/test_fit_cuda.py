"""The CUDA recipe's branches of `trainer fit`, tested on the CPU (issue 34 §2): bf16 autocast on the CPU
(`amp_cpu`), the sync-free NaN guard and deferred loss records (the CUDA path, taken here by mocking the
one predicate it branches on), DDP with a process group of one in-process and of two over gloo, and a
mocked `torch.cuda` where the code branches on it (NCCL, pin_memory, the autocast device type)."""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from trainer.run import guard, runtime
from trainer.run.config import TrainConfig
from trainer.training import fit as fit_mod
from trainer.training.fit import Trainer

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    from shard_fixtures import write_shards

    return write_shards(tmp_path_factory.mktemp("cuda_recipe") / "render", n=12, per_shard=6, row_group=3)


def _cfg(shards, out, optim=None, **top):
    from shard_fixtures import tiny_fit_config

    return tiny_fit_config(shards, out, optim, log_every=2, **top)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _no_launcher(monkeypatch):
    for k in ("WORLD_SIZE", "RANK", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        monkeypatch.delenv(k, raising=False)


def test_cuda_branches_with_a_mocked_torch_cuda(monkeypatch):
    _no_launcher(monkeypatch)
    cpu, cuda = torch.device("cpu"), torch.device("cuda:0")
    assert runtime.host_sync_is_free(cpu) and not runtime.host_sync_is_free(cuda)
    assert not runtime.pin_memory(cpu)
    cfg = TrainConfig(amp="bf16")
    assert runtime.amp_enabled(cfg, cuda) and not runtime.amp_enabled(cfg, cpu)
    assert runtime.amp_enabled(TrainConfig(amp="bf16", amp_cpu=True), cpu)
    assert not runtime.amp_enabled(TrainConfig(amp="none", amp_cpu=True), cpu)
    with runtime.autocast(cpu, True):
        assert torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16
    assert not runtime.Dist("auto").initialized  # no launcher: one plain process

    inits = []
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "set_device", lambda d: None)
    monkeypatch.setattr(torch.distributed, "init_process_group", lambda backend: inits.append(backend))
    assert runtime.pin_memory(cuda) and not runtime.pin_memory(cpu)
    monkeypatch.setenv("WORLD_SIZE", "1")
    monkeypatch.setenv("MASTER_ADDR", "127.0.0.1")
    d = runtime.Dist("auto")  # torchrun --nproc_per_node 1 on a GPU: the DDP path, over NCCL
    assert d.device == cuda and d.initialized and inits == ["nccl"]
    monkeypatch.setenv("LOCAL_RANK", "1")
    monkeypatch.setenv("WORLD_SIZE", "2")
    assert runtime.Dist("cuda").device == torch.device("cuda:1") and inits[-1] == "nccl"
    assert runtime.Dist("cpu").device == cpu and inits[-1] == "gloo"


def test_bf16_autocast_on_the_cpu(shards, tmp_path):
    """`amp: bf16` + `amp_cpu: true`: the forward runs in bf16 on the CPU, the weights stay float32, the loss
    is finite."""
    seen = set()

    def hook(module, args, out):
        if isinstance(module, torch.nn.Linear) and torch.is_tensor(out):
            seen.add(out.dtype)

    h = torch.nn.modules.module.register_module_forward_hook(hook)
    try:
        tr = Trainer(_cfg(shards, tmp_path / "amp", optim={"steps": 2}, amp="bf16", amp_cpu=True))
        res = tr.fit()
    finally:
        h.remove()
    assert tr.use_amp and torch.bfloat16 in seen
    assert all(p.dtype == torch.float32 for p in tr.model.parameters())
    assert [r["step"] for r in res["history"]] == [1, 2] and all(math.isfinite(r["loss"]) for r in res["history"])
    seen.clear()
    h = torch.nn.modules.module.register_module_forward_hook(hook)
    try:
        Trainer(_cfg(shards, tmp_path / "fp32", optim={"steps": 1, "warmup_steps": 0})).fit()
    finally:
        h.remove()
    assert seen == {torch.float32}  # amp: none (and amp: bf16 without amp_cpu) stays float32 on the CPU


class _HostReads:
    """Counts the host reads of tensors (bool/float/int/item/tolist/format) made from the training loop's
    own modules, with the step that was being trained when they happened. (The model's and the loss's
    reads are the remaining syncs listed in trainer.training.step_log.)"""

    WATCH = tuple(os.path.join("trainer", *f.split("/")) for f in (
        "training/fit.py", "training/step_log.py", "run/guard.py", "run/runtime.py", "run/state.py"))

    def __init__(self, monkeypatch):
        self.step, self.reads = None, []
        for name in ("__bool__", "__float__", "__int__", "__index__", "item", "tolist", "__format__", "numpy"):
            monkeypatch.setattr(torch.Tensor, name, self._wrap(name, getattr(torch.Tensor, name)))
        orig = Trainer.train_step

        def train_step(tr, it):
            self.step = tr.step + 1
            return orig(tr, it)

        monkeypatch.setattr(Trainer, "train_step", train_step)

    def _wrap(self, name, orig):
        def f(t, *a, **k):
            fn = sys._getframe(1).f_code.co_filename
            if self.step is not None and fn.endswith(self.WATCH):
                self.reads.append((self.step, name, Path(fn).name, sys._getframe(1).f_lineno))
            return orig(t, *a, **k)
        return f


@pytest.fixture(scope="module")
def cpu_path(shards, tmp_path_factory):
    """The CPU path's records (a sync every step), 4 steps."""
    return Trainer(_cfg(shards, tmp_path_factory.mktemp("cpu_path") / "run")).fit()["history"]


def test_the_cuda_path_reads_nothing_on_the_host_between_sync_points(shards, cpu_path, tmp_path, monkeypatch):
    """The CUDA path (deferred records, NaN guard on the device), taken on the CPU: the training loop reads
    no tensor on the host except at sync points (log steps and saves), and its records equal the CPU path's."""
    monkeypatch.setattr(fit_mod, "host_sync_is_free", lambda device: False)
    reads = _HostReads(monkeypatch)
    tr = Trainer(_cfg(shards, tmp_path / "cuda"))
    deferred = tr.fit()["history"]
    assert tr.sync_every == 2  # log.every
    assert {s for s, *_ in reads.reads} == {2, 4}, reads.reads  # sync points only, and the counter sees them
    assert deferred == cpu_path and all(isinstance(r["loss"], float) for r in deferred)


def test_the_cuda_path_resumes_exactly_through_a_loader_worker(shards, tmp_path, monkeypatch):
    """Stop after 2 steps + --resume on the CUDA path, with a DataLoader worker: the same records as one
    uninterrupted run of the same config (optimizer, scheduler and stream position restored). The
    uninterrupted run has the worker too: with one, training takes one intra-op thread on 2 cores
    (`runtime.cpu_threads`), and another thread count sums in another order (last-bit differences)."""
    monkeypatch.setattr(fit_mod, "host_sync_is_free", lambda device: False)

    def cfg(name):
        c = _cfg(shards, tmp_path / name)
        c.data.num_workers = 1
        return c

    whole = Trainer(cfg("whole")).fit()["history"]
    first = Trainer(cfg("resumed")).fit(stop_after=2)["history"]
    rest = Trainer(cfg("resumed")).fit(resume=True)["history"]
    assert [r["step"] for r in first + rest] == [1, 2, 3, 4]
    assert first + rest == whole


def test_the_cuda_path_skips_a_non_finite_step_on_the_device_and_stops_at_the_sync_point(shards, tmp_path,
                                                                                          monkeypatch):
    """lr 1e30 without clipping blows the loss up. On the CUDA path the bad step is seen only at the next
    sync point: the run stops with the same step and samples as the CPU path, its weights never took the
    bad update, and nothing was saved at or after it."""
    bad = {"lr": 1e30, "clip_grad_norm": 0.0, "steps": 12}
    with pytest.raises(guard.NonFiniteLoss) as now:
        Trainer(_cfg(shards, tmp_path / "cpu", optim=bad)).fit()
    monkeypatch.setattr(fit_mod, "host_sync_is_free", lambda device: False)
    out = tmp_path / "cuda"
    tr = Trainer(_cfg(shards, out, optim=bad, log={"every": 4, "image_every": 0, "tensorboard": False,
                                                   "progress": False}, checkpoint={"every": 4, "keep_last": 3}))
    with pytest.raises(guard.NonFiniteLoss) as later:
        tr.fit()
    e = later.value
    assert (e.step, e.sample_ids) == (now.value.step, now.value.sample_ids) and e.step >= 2
    assert tr.step == 4 * math.ceil(e.step / 4)  # seen at the first sync point at or after it
    assert all(bool(torch.isfinite(p).all()) for p in tr.params)  # the bad update never reached the weights
    saved = [int(p.name[5:]) for p in (out / "checkpoints").glob("step_*")] if (out / "checkpoints").is_dir() else []
    assert all(s < e.step for s in saved)


def test_ddp_with_a_process_group_of_one_and_torch_compile_switch(shards, tmp_path, monkeypatch):
    """Under a launcher with WORLD_SIZE=1 the trainer takes the DDP path (gloo here) and trains exactly as
    one plain process; `compile: true` sends the training forward through torch.compile once."""
    _no_launcher(monkeypatch)
    compiled = []

    def fake_compile(module, **kw):
        compiled.append(module)
        return module

    monkeypatch.setattr(torch, "compile", fake_compile)
    tr = Trainer(_cfg(shards, tmp_path / "plain", optim={"steps": 2}, compile=True))
    plain = tr.fit()["history"]
    assert compiled == [tr.model] and not tr.dist.initialized
    for k, v in {"WORLD_SIZE": "1", "RANK": "0", "LOCAL_RANK": "0", "MASTER_ADDR": "127.0.0.1",
                 "MASTER_PORT": str(_free_port())}.items():
        monkeypatch.setenv(k, v)
    tr = Trainer(_cfg(shards, tmp_path / "ddp", optim={"steps": 2}))
    ddp = tr.fit()["history"]
    assert isinstance(tr.ddp_model, torch.nn.parallel.DistributedDataParallel) and tr.dist.initialized
    assert len(compiled) == 1 and not torch.distributed.is_initialized()  # compile off; the group closed
    assert ddp == plain


_TWO_RANKS = textwrap.dedent("""
    import os, sys, torch
    from trainer.run.guard import NonFiniteLoss, NonFiniteWatch
    from trainer.run.runtime import Dist
    dist = Dist("cpu")
    rank = dist.rank
    watch = NonFiniteWatch(dist.device)
    flags = []
    for step in (1, 2, 3):
        loss = torch.tensor(float("inf") if (rank == 1 and step == 2) else 0.5)
        watch.loss(step, loss, [f"r{rank}/s{step}"])
        flags.append(float(watch.found_inf(step, torch.tensor(1.0), dist.max_)))
    try:
        watch.check(None)
        print("NOCHECK", flags)
    except NonFiniteLoss as e:
        print("STOP", flags, e.step, e.sample_ids, str(e))
    dist.close()
""")


def test_two_ranks_over_gloo_skip_and_stop_on_the_same_step(tmp_path):
    """DDP over gloo, two processes: a loss that is inf on rank 1 only makes both ranks skip that step (the
    flag's max over ranks) and stop at the same check, each naming its own samples."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1", WORLD_SIZE="2", MASTER_ADDR="127.0.0.1",
               MASTER_PORT=str(_free_port()))
    procs = [subprocess.Popen([sys.executable, "-c", _TWO_RANKS], cwd=ROOT, text=True, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, env=dict(env, RANK=str(r), LOCAL_RANK=str(r))) for r in (0, 1)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-2000:] for o in outs]
    r0, r1 = (o[0].strip().splitlines()[-1] for o in outs)
    assert r0.startswith("STOP [0.0, 1.0, 0.0] 2 ['r0/s2']") and "another rank's loss is not finite" in r0, r0
    assert r1.startswith("STOP [0.0, 1.0, 0.0] 2 ['r1/s2']") and "loss is inf" in r1, r1
