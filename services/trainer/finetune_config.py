"""What a fine-tuning run is told: the method, its budget and weights, each method's defaults
(``METHOD_DEFAULTS``); ``FinetuneConfig`` validates itself (``ConfigError``)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from dtccl.planners.learned.config import ConfigError
from services.trainer import losses

METHODS = ("direct-il", "augmented-il", "dtccl", "dtccl-plus")
CONTRAST_ON = ("ego", "plan")

# Options whose default depends on the method (None in ``FinetuneConfig``): the paper's
# DTCCL contrasts the encoded ego token with one fixed negative and no action; DTCCL-plus
# contrasts the decoded plan, with in-batch negatives, imitates the negatives' own actions,
# warms the projection head up, sets w2 from the gradient norms and grows the ego → query
# path into the policy (docs/LEARNING.md, "DTCCL-plus").
METHOD_DEFAULTS: dict[str, dict[str, Any]] = {
    "paper": {
        "contrast_on": "ego",
        "in_batch_negatives": False,
        "negative_imitation": False,
        "g_warmup_steps": 0,
        "w2_grad_ratio": False,
        "grow_ego_path": False,
    },
    "dtccl-plus": {
        "contrast_on": "plan",
        "in_batch_negatives": True,
        "negative_imitation": True,
        "g_warmup_steps": 50,
        "w2_grad_ratio": True,
        "grow_ego_path": True,
    },
}
# The encoder's modules (``PlutoModel``), trained at ``encoder_lr_factor`` × lr.
ENCODER_MODULES = (
    "ego_encoder", "agent_encoder", "map_encoder", "pose_embedding", "token_type",
    "encoder_layers", "encoder_norm",
)  # fmt: skip


@dataclass(frozen=True)
class FinetuneConfig:
    """Fine-tuning configuration; validates itself (``ConfigError``).

    ``steps`` and ``batch_size`` (triplets per step, capped at the number of triplets) are
    the budget, the same for every method; ``max_epochs`` (None: no cap) caps it at that
    many passes over the triplets, ``ceil(max_epochs · triplets / batch)`` steps, so that a
    small round (a handful of clips) is not drilled hundreds of times over the same anchors;
    ``replay_ratio``: replayed pretraining samples per imitated disengagement sample (the
    same ratio for every method: direct-il imitates anchors, the others anchors and
    positives, dtccl-plus also the labelled negatives); ``w3`` (any method; None: 1 for
    the contrastive methods, 0 for the others): weight of ``L_stab``; ``stab_l2``: weight of
    the L2 weight penalty inside ``L_stab``; ``min_triplets``: fewer triplets is an error.

    Method-dependent options (None: ``METHOD_DEFAULTS``; ``option(name)`` resolves them):
    ``contrast_on`` ("ego": the encoded ego token, the paper; "plan": the decoded queries
    the heads read), ``in_batch_negatives``, ``negative_imitation`` (imitate each labelled
    negative's expert plan), ``g_warmup_steps`` (steps training the projection head alone
    before the update), ``w2_grad_ratio`` (w2 × ‖∇L_BC‖ / ‖∇L_CL‖ over the shared weights,
    measured on the first batch), ``grow_ego_path`` (add the zero-initialised ego → query
    path to a policy that lacks it). ``encoder_lr_factor``: the encoder's learning rate
    relative to ``lr``; ``stab_eval_mode``: the student of ``L_stab`` runs in eval mode (no
    state dropout), as the teacher; ``shared_state_dropout``: a triplet's three views share
    one state-dropout draw; ``select_every``: with a selector (``finetune(selector=...)``),
    judge a checkpoint every that many steps (and at the end) and keep the selector's best.
    """

    method: str = "dtccl"
    w1: float = 1.0
    w2: float = 1.0
    w3: float | None = None  # None: 1 for the contrastive methods, 0 for the others
    tau: float = 0.1
    replay_ratio: float = 1.0
    stab_l2: float = 0.0
    steps: int = 200
    batch_size: int = 32
    max_epochs: float | None = None
    lr: float = 1e-4
    weight_decay: float = 1e-4
    warmup_fraction: float = 0.05
    min_lr: float = 1e-6
    grad_clip: float = 5.0
    seed: int = 0
    min_triplets: int = 4
    threads: int | None = None
    contrast_on: str | None = None
    in_batch_negatives: bool | None = None
    negative_imitation: bool | None = None
    g_warmup_steps: int | None = None
    w2_grad_ratio: bool | None = None
    grow_ego_path: bool | None = None
    encoder_lr_factor: float = 1.0
    stab_eval_mode: bool = True
    shared_state_dropout: bool = True
    select_every: int = 0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(f"FinetuneConfig.method {self.method!r} not in {METHODS}")
        for name in ("w1", "w2", "w3", "replay_ratio", "stab_l2", "weight_decay", "min_lr"):
            v = self.option(name) if name == "w3" else getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"FinetuneConfig.{name} must be finite and >= 0, got {v!r}")
        try:
            losses.check_tau(self.tau)
        except ValueError as exc:
            raise ConfigError(f"FinetuneConfig: {exc}") from exc
        for name in ("steps", "batch_size", "min_triplets"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ConfigError(f"FinetuneConfig.{name} must be an integer >= 1, got {v!r}")
        if not (self.lr > 0 and self.grad_clip > 0 and math.isfinite(self.lr)):
            raise ConfigError("FinetuneConfig: lr and grad_clip must be > 0")
        if not 0.0 <= self.warmup_fraction < 1.0:
            raise ConfigError("FinetuneConfig.warmup_fraction must be in [0, 1)")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ConfigError(f"FinetuneConfig.seed must be an integer >= 0, got {self.seed!r}")
        if self.max_epochs is not None and not (
            isinstance(self.max_epochs, int | float)
            and math.isfinite(self.max_epochs)
            and self.max_epochs > 0
        ):
            raise ConfigError(f"FinetuneConfig.max_epochs must be > 0, got {self.max_epochs!r}")
        if self.threads is not None and self.threads < 1:
            raise ConfigError("FinetuneConfig.threads must be >= 1 or None")
        if self.contrast_on is not None and self.contrast_on not in CONTRAST_ON:
            raise ConfigError(
                f"FinetuneConfig.contrast_on {self.contrast_on!r} not in {CONTRAST_ON}"
            )
        if self.g_warmup_steps is not None and not (
            isinstance(self.g_warmup_steps, int) and self.g_warmup_steps >= 0
        ):
            raise ConfigError(
                "FinetuneConfig.g_warmup_steps must be an integer >= 0, got "
                f"{self.g_warmup_steps!r}"
            )
        if not (math.isfinite(self.encoder_lr_factor) and 0 < self.encoder_lr_factor <= 1):
            raise ConfigError(
                f"FinetuneConfig.encoder_lr_factor must be in (0, 1], got {self.encoder_lr_factor}"
            )
        if not (isinstance(self.select_every, int) and self.select_every >= 0):
            raise ConfigError(
                f"FinetuneConfig.select_every must be an integer >= 0, got {self.select_every!r}"
            )
        if self.contrastive and self.w1 + self.w2 + self.stab_weight == 0:
            raise ConfigError(f"FinetuneConfig: {self.method} needs w1, w2 or w3 > 0")
        if self.stab_weight > 0 and self.replay_ratio == 0 and not self.stab_l2:
            raise ConfigError(
                "FinetuneConfig: w3 > 0 but L_stab has nothing to act on "
                "(replay_ratio = 0 and stab_l2 = 0)"
            )

    @property
    def contrastive(self) -> bool:
        """A method with the contrastive term (``dtccl``, ``dtccl-plus``)."""
        return self.method in ("dtccl", "dtccl-plus")

    @property
    def stab_weight(self) -> float:
        """``w3`` resolved: the weight of ``L_stab`` in this run."""
        return float(self.option("w3"))

    def option(self, name: str) -> Any:
        """A method-dependent option: its value, or the method's default when None."""
        value = getattr(self, name)
        if value is not None:
            return value
        if name == "w3":
            return 1.0 if self.contrastive else 0.0
        return METHOD_DEFAULTS["dtccl-plus" if self.method == "dtccl-plus" else "paper"][name]

    def resolved(self) -> dict[str, Any]:
        """Every field with the method-dependent options resolved (what a run used)."""
        out = self.to_dict()
        for name in (*METHOD_DEFAULTS["paper"], "w3"):
            out[name] = self.option(name)
        return out

    @property
    def uses_positives(self) -> bool:
        return self.method != "direct-il"

    @property
    def uses_negatives(self) -> bool:
        """The step needs the negatives' features (contrast or imitation)."""
        return self.contrastive and (self.w2 > 0 or bool(self.option("negative_imitation")))

    def steps_for(self, triplets: int) -> int:
        """The steps a run on ``triplets`` triplets takes: ``steps``, capped by ``max_epochs``."""
        if self.max_epochs is None:
            return self.steps
        per_step = min(self.batch_size, triplets)
        return max(1, min(self.steps, math.ceil(self.max_epochs * triplets / per_step)))

    def replay_per_step(self, imitated_per_step: float) -> int:
        """Replayed samples per step for ``imitated_per_step`` imitated disengagement rows."""
        return round(self.replay_ratio * imitated_per_step)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
