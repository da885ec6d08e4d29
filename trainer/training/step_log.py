"""A training step's logged scalars kept on the device until a log point (the CUDA recipe: no host
sync per step).

    rec = records.add(step, terms, grad_norm, lr)   # device tensors in, the record dict out (values pending)
    records.flush(dist)                             # one stack, one collective, one host read for all pending

`add` returns the record dict at once (fit's history holds it); `flush` fills in its floats, the loss terms
averaged over the ranks (as `Dist.mean` did per step before), so a record reads the same whichever
interval it was flushed in.

Host syncs per training step on CUDA (what `trainer fit` still waits for; the trainer's own loop has none
between sync points, tests/trainer/test_fit_cuda.py):
- the model's input checks, `trainer.model.any2full` (NaN, inf, negative, an empty sample): 4 reads;
- the SAPE's nearest fill, `trainer.model.sape.fill_within_patches`: a `nonzero`, then one read per dilation
  (up to the patch size; it stops when nothing grows);
- the first prompt block's masked keys, `trainer.model.dinov2`: `int(counts.max())` and 1-2 reads;
- the loss's empty-mask check, `trainer.training.losses.Any2FullLoss`: 1 read per micro-batch.
And at sync points only: `StepRecords.flush` (1 read) and `NonFiniteWatch.check` (1 read, 2 more on a bad step).
"""

from __future__ import annotations

import torch


class StepRecords:
    """Records whose tensor values are not read yet; `flush` reads them all in one host sync."""

    def __init__(self) -> None:
        self.pending: list[tuple[dict, list[str], list[torch.Tensor]]] = []

    def add(self, step: int, terms: dict[str, torch.Tensor], grad_norm: torch.Tensor, lr: float) -> dict:
        """The record {step, loss, <terms>, lr, grad_norm}; `terms` holds "total" and the loss terms (0-d
        tensors, already averaged over the micro-batches)."""
        names = ["total", *(k for k in terms if k != "total")]
        rec = {"step": step, "loss": None, **{k: None for k in names[1:]}, "lr": lr, "grad_norm": None}
        self.pending.append((rec, names, [terms[k].detach().float() for k in names] + [grad_norm.detach().float()]))
        return rec

    def flush(self, dist=None) -> None:
        """Fill in the pending records' values (a collective under DDP: call it on every rank at the same steps)."""
        if not self.pending:
            return
        rows = torch.stack([torch.stack(vals) for _, _, vals in self.pending]).to(torch.float64)
        terms = rows[:, :-1].contiguous()
        if dist is not None:
            dist.mean_(terms)
        values = torch.cat([terms, rows[:, -1:]], dim=1).tolist()  # the one host sync
        for (rec, names, _), row in zip(self.pending, values):
            for k, v in zip(names, row[:-1]):
                rec["loss" if k == "total" else k] = v
            rec["grad_norm"] = row[-1]
        self.pending.clear()
