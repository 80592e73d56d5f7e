"""The training recipe of the ``stems`` detector (:mod:`~bonnbot_opt.perception.stems`), apart from torch so that the
CLI can show its defaults without importing torch."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class StemTraining:
    """A training recipe (the committed weights': :data:`TRAINING`). Rows: ``rows`` synthetic rows of
    ``length_m`` m, crops alternating sugar beet / corn, seeds ``seed_base + i``, every ``frame_stride``-th frame;
    ``iterations`` Adam steps (``lr``) of ``batch`` random ``crop``×``crop`` input crops; ``width`` the net's
    base channel count; ``seed`` for torch and numpy. Training runs torch on one thread (deterministic, and on a
    shared 2-core machine two spinning threads were 10× slower than one)."""

    rows: int = 10
    length_m: float = 4.0
    frame_stride: int = 3
    seed_base: int = 1000
    iterations: int = 6000
    batch: int = 16
    crop: int = 96
    lr: float = 4e-3
    width: int = 16
    seed: int = 0
    size_weight: float = 0.2


#: the recipe of ``weights/stems.pt`` (``bonnbot-opt train-stems`` with its defaults)
TRAINING = StemTraining()
