"""Shortcuts in the Any2Full forward that must not change anything: the one-pass depth checks and the
norm1 shared by a prompt block's two streams."""

from __future__ import annotations

import pytest
import torch

from trainer.model.any2full import validate_inputs
from trainer.model.dinov2 import Block


def _depth(b=3, h=5, w=6):
    return torch.rand(b, 1, h, w, generator=torch.Generator().manual_seed(0)) + 0.5


@pytest.mark.parametrize("value,message", [
    (float("-inf"), "inf"),  # -inf is reported as inf (not as a negative depth), as the separate checks did
    (float("inf"), "inf"),
    (float("nan"), "NaN"),
    (-0.25, r"negative values \(min -0.25 m"),
])
def test_one_pass_depth_checks_name_the_defect(value, message):
    d = _depth()
    d[1, 0, 2, 3] = value
    with pytest.raises(ValueError, match=message):
        validate_inputs(torch.zeros(3, 3, 5, 6), d)


def test_nan_is_named_before_a_negative_value_and_empty_samples_are_listed():
    d = _depth()
    d[0, 0, 0, 0], d[2, 0, 1, 1] = -1.0, float("nan")
    with pytest.raises(ValueError, match="NaN"):
        validate_inputs(torch.zeros(3, 3, 5, 6), d)
    d = _depth()
    d[0], d[2] = 0, 0
    with pytest.raises(ValueError, match=r"sample\(s\) \[0, 2\]"):
        validate_inputs(torch.zeros(3, 3, 5, 6), d)
    validate_inputs(torch.zeros(3, 3, 5, 6), _depth())  # a good input passes


def test_block_given_its_norm1_is_the_same_arithmetic():
    torch.manual_seed(0)
    blk = Block(32, 2, prompt=True).eval()
    x, p = torch.randn(2, 7, 32), torch.randn(2, 7, 32)
    valid = torch.rand(2, 7, 1) > 0.3
    valid[:, 0] = True
    normed = blk.norm1(x)
    assert torch.equal(blk(x), blk(x, normed))
    assert torch.equal(blk.prompt_step(x, p, valid), blk.prompt_step(x, p, valid, normed))
