"""PLUTO-style planning model: scene encoder, reference-line × longitudinal-mode decoder.

Shapes follow ``batch_keys`` (``B`` batch, ``NA`` agents, ``H1`` history frames, ``NM``
polylines, ``P`` points, ``R`` reference lines, ``NR`` reference samples, ``M`` longitudinal
modes = ``ModelConfig.num_lon_modes``, ``T`` = 80 steps, ``D`` = ``ModelConfig.d_model``).

Architecture (``../shared/ANCHORS.md`` §3, shrunk for 2 CPU cores):

- one token per element: ego (MLP of ``EGO_STATE``), agent (MLP of its flattened history
  relative to its current position, with its kind one-hot), polyline (MLP of its flattened
  points relative to its first point, with type / on-route / light one-hots and the speed
  limit: one-hots into the first linear layer are per-attribute embeddings, summed, in one
  matmul); each token gets a sinusoidal (Fourier-feature) embedding of its pose (x, y at
  wavelengths 2–400 m, cos θ, sin θ; agents: now, polylines: first point, ego: zero) and a
  token-type embedding;
- a pre-norm transformer encoder over ``[ego, agents, polylines]`` with key padding masks
  (the ego token is never masked); padded elements are zeroed before encoding, so whatever
  lies in their slots (even NaN) cannot reach the output;
- a query decoder: ``R × M`` queries = reference-line embedding + learned longitudinal mode
  embedding, pre-norm layers of self-attention over the queries (invalid reference lines
  masked as keys) and cross-attention to the scene; heads give per query an 80-step
  trajectory ``[x, y, cos, sin]`` and a score logit; queries of invalid reference lines
  score ``INVALID_SCORE``; training computes only the target mode's trajectory (the others
  get no gradient). ``ModelConfig.trajectory_frame`` says what the trajectory head predicts:

  - ``"reference"``: per step, in the Frenet frame of the query's own reference line, a
    non-negative progress increment (cumulative sum from the rear axle's projection on the
    line → arc length s), a lateral offset l from the line (+ = left) and a heading
    residual (unit cos, sin) relative to the line's heading at s; converted to the ego frame
    by piecewise-linear interpolation of the line (extrapolated along its first / last
    non-degenerate segment; the line's heading is interpolated between its samples, and
    l acts along that heading's normal), see ``frenet.reference_geometry`` /
    ``frenet.frenet_to_ego``;
  - ``"ego"``: x, y as cumulative sums of per-step ego-frame displacements, cos, sin
    normalised (checkpoints from before ``trajectory_frame``);
- a two-layer projection head ``g`` on the encoded ego token for the contrastive loss;
- with ``ModelConfig.ego_query_residual``: a linear map of the encoded ego token added to
  every mode query before the decoder layers (zero-initialised, so a policy grown with it
  plans exactly as before), the path by which the contrasted vector reaches the heads;
  ``plan_embedding`` is the contrastive embedding taken after the decoder (the score-
  weighted mean of the decoded queries the heads read).

Training state dropout (PLUTO): while ``self.training``, each sample's ``[a, steer]`` in
``EGO_STATE`` is zeroed with probability ``FeatureConfig.state_dropout``; the feature
builder and dataset must not apply it again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from dtccl.planners.learned import batch_keys as bk
from dtccl.planners.learned.config import FeatureConfig, ModelConfig
from dtccl.planners.learned.frenet import frenet_to_ego, reference_geometry

# Logit given to queries of invalid reference lines: finite (NaN-free softmax / CE, fits
# float16) and far below any real logit, so its softmax probability underflows to 0.
INVALID_SCORE = -1.0e4

# Input scales (metres → tens of metres, m/s → tens of m/s ...), keeping encoder inputs O(1).
_POS_SCALE = 0.1  # 1 / m
_VEL_SCALE = 0.1  # s / m
_SIZE_SCALE = 0.2  # 1 / m
_EGO_SCALE = (0.1, 0.5, 2.0)  # v (m/s), a (m/s²), steer (rad)
# Per-step displacement unit of the trajectory head (m per 0.1 s; 15 m/s ≈ 1.5 m).
_STEP_SCALE = 0.5
# Lateral-offset unit (m) of the trajectory head in the "reference" frame.
_LATERAL_SCALE = 1.0
# Wavelengths (m) of the sinusoidal position embedding: 2 m … 400 m, geometric.
_POS_WAVELENGTHS = (2.0, 5.0, 12.0, 30.0, 70.0, 160.0, 400.0)
# Polyline attributes beside the points: type, on-route, light one-hot and the speed limit.
_MAP_ATTRIBUTES = bk.NUM_POLYLINE_TYPES + 2 + bk.NUM_LIGHT_STATES + 1


@dataclass(frozen=True)
class SceneEncoding:
    """The encoder's output.

    - ``tokens (B, 1 + NA + NM, D)``: encoded tokens, ego first
    - ``padding_mask (B, 1 + NA + NM) bool``: True where a token is padding (ignore it)
    - ``ego (B, D)``: the encoded ego token (``tokens[:, 0]``), input of the projection head
    """

    tokens: Tensor
    padding_mask: Tensor
    ego: Tensor


@dataclass(frozen=True)
class ModeOutput:
    """The decoder's output: ``queries (B, R, M, D)`` per mode, ``logits (B, R, M)``.

    Logits of invalid reference lines are ``INVALID_SCORE``; ``PlutoModel.trajectories``
    turns queries into trajectories.
    """

    queries: Tensor
    logits: Tensor


@dataclass(frozen=True)
class PlanOutput:
    """What ``PlutoModel.plan`` returns (ego frame at "now", ``[x, y, cos ψ, sin ψ]``).

    - ``trajectory (B, T, 4)``: the best-scored mode's trajectory
    - ``all_trajectories (B, R, M, T, 4)``: every mode's trajectory
    - ``scores (B, R * M)``: softmax probabilities (exactly 0 for invalid reference lines)
    - ``best_mode (B,) int64``: flat index ``r * M + m`` of the chosen mode
    """

    trajectory: Tensor
    all_trajectories: Tensor
    scores: Tensor
    best_mode: Tensor


def _mlp(d_in: int, d_hidden: int, d_out: int) -> nn.Sequential:
    """Linear → LayerNorm → GELU → Linear (the LayerNorm absorbs input-scale surprises)."""
    return nn.Sequential(
        nn.Linear(d_in, d_hidden), nn.LayerNorm(d_hidden), nn.GELU(), nn.Linear(d_hidden, d_out)
    )


class PoseEmbedding(nn.Module):
    """Sinusoidal embedding of a pose ``(x, y, cos θ, sin θ) (..., 4)`` → ``(..., D)``."""

    freqs: Tensor

    def __init__(self, d_model: int) -> None:
        super().__init__()
        freqs = torch.tensor([2.0 * math.pi / w for w in _POS_WAVELENGTHS])
        self.register_buffer("freqs", freqs, persistent=False)  # (F,)
        self.proj = nn.Linear(4 * len(_POS_WAVELENGTHS) + 2, d_model)

    def forward(self, pose: Tensor) -> Tensor:
        phase = pose[..., :2, None] * self.freqs  # (..., 2, F)
        feats = torch.cat(
            [phase.sin().flatten(-2), phase.cos().flatten(-2), pose[..., 2:4]], dim=-1
        )  # (..., 4F + 2)
        return self.proj(feats)


class TransformerBlock(nn.Module):
    """Pre-norm transformer block: self-attention, optional cross-attention, GELU FFN.

    Attention through fused ``scaled_dot_product_attention`` with boolean masks
    ``(B, 1, 1, N)`` (True = attend); ``dropout`` acts on the residual branches only (no
    attention-probability dropout: on CPU it costs more than the attention itself).
    """

    def __init__(self, d: int, heads: int, ffn_ratio: int, dropout: float, *, cross: bool) -> None:
        super().__init__()
        self.heads = heads
        self.dropout = dropout
        self.norm_self = nn.LayerNorm(d)
        self.q_self = nn.Linear(d, d)
        self.k_self = nn.Linear(d, d)
        self.v_self = nn.Linear(d, d)
        self.out_self = nn.Linear(d, d)
        self.cross = cross
        if cross:
            self.norm_cross = nn.LayerNorm(d)
            self.q_cross = nn.Linear(d, d)
            self.k_cross = nn.Linear(d, d)
            self.v_cross = nn.Linear(d, d)
            self.out_cross = nn.Linear(d, d)
        self.norm_ffn = nn.LayerNorm(d)
        self.ffn = nn.Sequential(
            nn.Linear(d, ffn_ratio * d), nn.GELU(), nn.Linear(ffn_ratio * d, d)
        )

    def _heads(self, x: Tensor) -> Tensor:
        b, n, _ = x.shape  # (B, N, D) → (B, H, N, D / H)
        return x.view(b, n, self.heads, -1).transpose(1, 2)

    def _merge(self, x: Tensor) -> Tensor:
        b, _, n, _ = x.shape  # (B, H, N, D / H) → (B, N, D)
        return x.transpose(1, 2).reshape(b, n, -1)

    def _residual(self, x: Tensor, branch: Tensor) -> Tensor:
        if self.training and self.dropout > 0:
            branch = F.dropout(branch, self.dropout, training=True)
        return x + branch

    def forward(
        self,
        x: Tensor,
        attend: Tensor,
        memory: Tensor | None = None,
        memory_attend: Tensor | None = None,
    ) -> Tensor:
        """``x (B, N, D)``, ``attend (B, 1, 1, N)``; cross: ``memory (B, S, D)`` and
        ``memory_attend (B, 1, 1, S)`` (True = attend)."""
        h = self.norm_self(x)
        q, k, v = (self._heads(proj(h)) for proj in (self.q_self, self.k_self, self.v_self))
        attn = F.scaled_dot_product_attention(q, k, v, attn_mask=attend)
        x = self._residual(x, self.out_self(self._merge(attn)))
        if self.cross:
            if memory is None or memory_attend is None:
                raise ValueError("TransformerBlock(cross=True) needs memory and memory_attend")
            q = self._heads(self.q_cross(self.norm_cross(x)))
            k, v = self._heads(self.k_cross(memory)), self._heads(self.v_cross(memory))
            attn = F.scaled_dot_product_attention(q, k, v, attn_mask=memory_attend)
            x = self._residual(x, self.out_cross(self._merge(attn)))
        return self._residual(x, self.ffn(self.norm_ffn(x)))


class PlutoModel(nn.Module):
    """PLUTO-style planner; see the module docstring for the architecture.

    Use ``forward(batch) -> (loss, loss_dict)`` for training, ``plan(batch)`` for inference
    (call ``eval()`` first: dropout and state dropout act in training mode), ``encode`` and
    ``project`` / ``embed`` for the contrastive loss.
    """

    ego_scale: Tensor

    def __init__(self, feature_config: FeatureConfig, model_config: ModelConfig) -> None:
        super().__init__()
        self.feature_config = feature_config
        self.model_config = model_config
        fc, mc = feature_config, model_config
        d = mc.d_model
        h1 = fc.history_steps + 1
        self.num_refs = fc.num_refs
        self.num_modes = mc.num_lon_modes
        self.steps = mc.trajectory_steps

        self.register_buffer("ego_scale", torch.tensor(_EGO_SCALE), persistent=False)
        # Per-element encoders.
        self.ego_encoder = _mlp(bk.EGO_STATE_CHANNELS, d, d)
        # Categorical attributes enter the first linear layer one-hot: the same as adding an
        # embedding per attribute (and a linear of the speed limit), in one matmul.
        self.agent_encoder = _mlp(h1 * bk.AGENT_CHANNELS + bk.NUM_AGENT_KINDS, d, d)
        map_inputs = fc.polyline_points * bk.MAP_CHANNELS + _MAP_ATTRIBUTES
        self.map_encoder = _mlp(map_inputs, d, d)
        self.pose_embedding = PoseEmbedding(d)
        self.token_type = nn.Parameter(torch.zeros(3, d))  # ego, agent, polyline
        nn.init.normal_(self.token_type, std=0.02)

        self.encoder_layers = nn.ModuleList(
            TransformerBlock(d, mc.num_heads, mc.ffn_ratio, mc.dropout, cross=False)
            for _ in range(mc.encoder_layers)
        )
        self.encoder_norm = nn.LayerNorm(d)

        # Decoder: R × M queries.
        self.ref_encoder = _mlp(fc.ref_points * bk.REF_CHANNELS, 2 * d, d)
        self.lon_modes = nn.Parameter(torch.zeros(self.num_modes, d))
        nn.init.normal_(self.lon_modes, std=1.0)
        self.decoder_layers = nn.ModuleList(
            TransformerBlock(d, mc.num_heads, mc.ffn_ratio, mc.dropout, cross=True)
            for _ in range(mc.decoder_layers)
        )
        self.decoder_norm = nn.LayerNorm(d)
        # Starts near "stand still, heading straight": small displacements, cos bias 1.
        trajectory_out = nn.Linear(d, self.steps * bk.TRAJECTORY_CHANNELS)
        nn.init.normal_(trajectory_out.weight, std=1e-3)
        with torch.no_grad():
            bias = torch.zeros(self.steps, bk.TRAJECTORY_CHANNELS)
            bias[:, 2] = 1.0
            trajectory_out.bias.copy_(bias.flatten())
        self.trajectory_head = nn.Sequential(nn.Linear(d, d), nn.GELU(), trajectory_out)
        self.score_head = nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Linear(d, 1))

        # Contrastive projection head g (two layers) on the encoded ego token.
        self.projection = nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Linear(d, mc.projection_dim))
        self.ego_to_query: nn.Linear | None = None
        if mc.ego_query_residual:
            self.ego_to_query = nn.Linear(d, d)
            zero_init_(self.ego_to_query)

    # ----------------------------------------------------------------------------- encoder
    def encode(self, batch: dict[str, Tensor], state_keep: Tensor | None = None) -> SceneEncoding:
        """Encode the scene tokens ``[ego, agents, polylines]`` (features only).

        ``state_keep (B,) bool``: in training mode, which rows keep ``[a, steer]`` (state
        dropout drawn by the caller, e.g. once per triplet for its three views); None: drawn
        here per row with probability ``FeatureConfig.state_dropout``.
        """
        _check_features(batch, self.feature_config)
        ego_state = batch[bk.EGO_STATE]  # (B, 3)
        b = ego_state.shape[0]
        if self.training and self.feature_config.state_dropout > 0:
            if state_keep is None:
                rand = torch.rand(b, 1, device=ego_state.device)
                keep = (rand >= self.feature_config.state_dropout).to(ego_state.dtype)  # (B, 1)
            else:
                if tuple(state_keep.shape) != (b,):
                    raise ValueError(
                        f"PlutoModel.encode: state_keep has shape {tuple(state_keep.shape)}, "
                        f"expected ({b},)"
                    )
                keep = state_keep.to(ego_state.dtype)[:, None]  # (B, 1)
            ego_state = torch.cat([ego_state[:, :1], ego_state[:, 1:] * keep], dim=-1)
        ego_pose = ego_state.new_zeros(b, 4)
        ego_pose[:, 2] = 1.0  # heading 0: cos 1, sin 0
        ego = self.ego_encoder(ego_state * self.ego_scale) + self.pose_embedding(ego_pose)
        ego = ego + self.token_type[0]  # (B, D)

        agents, agent_pose = self._agent_inputs(batch)  # (B, NA, H1 * 9 + kinds), (B, NA, 4)
        agent_tokens = (
            self.agent_encoder(agents) + self.pose_embedding(agent_pose) + self.token_type[1]
        )  # (B, NA, D)

        map_tokens = self._map_tokens(batch)  # (B, NM, D)

        tokens = torch.cat([ego[:, None], agent_tokens, map_tokens], dim=1)  # (B, N, D)
        padding = torch.cat(
            [
                torch.zeros(b, 1, dtype=torch.bool, device=tokens.device),
                ~batch[bk.AGENT_MASK],
                ~batch[bk.MAP_MASK],
            ],
            dim=1,
        )  # (B, N), True = ignore
        attend = (~padding)[:, None, None, :]  # (B, 1, 1, N), True = attend
        for layer in self.encoder_layers:
            tokens = layer(tokens, attend)
        encoded = self.encoder_norm(tokens)  # (B, N, D)
        return SceneEncoding(tokens=encoded, padding_mask=padding, ego=encoded[:, 0])

    def _agent_inputs(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        mask = batch[bk.AGENT_MASK]  # (B, NA)
        feats = batch[bk.AGENT_FEATURES]  # (B, NA, H1, 9)
        feats = torch.where(mask[..., None, None], feats, 0.0)
        valid = feats[..., 8:9] > 0.5  # (B, NA, H1, 1): frames not valid are zeroed (even NaN)
        now = feats[:, :, -1]  # (B, NA, 9)
        rel_xy = (feats[..., 0:2] - now[:, :, None, 0:2]) * _POS_SCALE
        parts = [
            rel_xy,
            feats[..., 2:4],
            feats[..., 4:6] * _VEL_SCALE,
            feats[..., 6:8] * _SIZE_SCALE,
            valid.to(feats.dtype),
        ]
        flat = torch.where(valid, torch.cat(parts, dim=-1), 0.0).flatten(2)  # (B, NA, H1 * 9)
        kind = _one_hot(batch[bk.AGENT_KIND], mask, bk.NUM_AGENT_KINDS, flat.dtype)
        return torch.cat([flat, kind], dim=-1), now[..., 0:4]

    def _map_tokens(self, batch: dict[str, Tensor]) -> Tensor:
        mask = batch[bk.MAP_MASK]  # (B, NM)
        points = torch.where(mask[..., None, None], batch[bk.MAP_POINTS], 0.0)  # (B, NM, P, 8)
        first = points[:, :, 0]  # (B, NM, 8)
        origin = first[:, :, None, 0:2]
        rel = torch.cat(
            [
                (points[..., 0:2] - origin) * _POS_SCALE,
                points[..., 2:4],
                (points[..., 4:6] - origin) * _POS_SCALE,
                (points[..., 6:8] - origin) * _POS_SCALE,
            ],
            dim=-1,
        ).flatten(2)  # (B, NM, P * 8)
        speed = torch.where(mask, batch[bk.MAP_SPEED_LIMIT], 0.0)[..., None] * _VEL_SCALE
        inputs = torch.cat(
            [
                rel,
                _one_hot(batch[bk.MAP_TYPE], mask, bk.NUM_POLYLINE_TYPES, rel.dtype),
                _one_hot(batch[bk.MAP_ON_ROUTE], mask, 2, rel.dtype),
                _one_hot(batch[bk.MAP_LIGHT], mask, bk.NUM_LIGHT_STATES, rel.dtype),
                speed,
            ],
            dim=-1,
        )  # (B, NM, P * 8 + attributes)
        return (
            self.map_encoder(inputs) + self.pose_embedding(first[..., 0:4]) + self.token_type[2]
        )  # (B, NM, D)

    def project(self, ego: Tensor) -> Tensor:
        """Projection head ``g``: encoded ego token ``(B, D)`` → unit vectors ``(B, proj)``."""
        return F.normalize(self.projection(ego), dim=-1)

    def embed(self, batch: dict[str, Tensor]) -> Tensor:
        """L2-normalised contrastive embedding ``(B, projection_dim)`` of each scene."""
        return self.project(self.encode(batch).ego)

    def plan_embedding(self, modes: ModeOutput) -> Tensor:
        """Projection ``g`` of the decoded plan: the mean of the decoded queries ``(B, R, M,
        D)`` weighted by the mode probabilities (weights detached: the embedding moves the
        queries, not the scores) → unit vectors ``(B, projection_dim)``. The heads read these
        queries, so a contrastive loss on this embedding sends its gradient through the
        decoder into the vector the plan is decoded from."""
        weights = torch.softmax(modes.logits.flatten(1), dim=-1).detach()  # (B, R * M)
        pooled = (weights[..., None] * modes.queries.flatten(1, 2)).sum(1)  # (B, D)
        return self.project(pooled)

    # ----------------------------------------------------------------------------- decoder
    def decode(self, batch: dict[str, Tensor], encoding: SceneEncoding) -> ModeOutput:
        """Decoded query of every mode ``(B, R, M, D)`` and its score logit ``(B, R, M)``."""
        ref_mask = batch[bk.REF_MASK]  # (B, R)
        ref = torch.where(ref_mask[..., None, None], batch[bk.REF_POINTS], 0.0)  # (B, R, NR, 8)
        b, r = ref_mask.shape
        m = self.num_modes
        ref_scale = ref.new_tensor([_POS_SCALE, _POS_SCALE, 1.0, 1.0, _VEL_SCALE, 1.0, 1.0, 1.0])
        ref_emb = self.ref_encoder((ref * ref_scale).flatten(2))  # (B, R, D)
        queries = ref_emb[:, :, None] + self.lon_modes  # (B, R, M, D)
        if self.ego_to_query is not None:
            queries = queries + self.ego_to_query(encoding.ego)[:, None, None]
        queries = queries.flatten(1, 2)  # (B, R * M, D)
        # Queries of invalid lines are hidden as keys; the centre line (always valid by the
        # contract) stays visible so that no attention row is empty even on bad input.
        attend_refs = ref_mask.clone()
        attend_refs[:, 0] = True
        query_attend = attend_refs[:, None, None, :, None].expand(b, 1, 1, r, m).flatten(3)
        memory_attend = (~encoding.padding_mask)[:, None, None, :]  # (B, 1, 1, N)
        for layer in self.decoder_layers:
            queries = layer(queries, query_attend, encoding.tokens, memory_attend)
        decoded = self.decoder_norm(queries).view(b, r, m, -1)  # (B, R, M, D)
        logits = self.score_head(decoded)[..., 0]
        logits = logits.masked_fill(~ref_mask[:, :, None], INVALID_SCORE)  # (B, R, M)
        return ModeOutput(queries=decoded, logits=logits)

    def trajectories(self, queries: Tensor, ref_points: Tensor | None = None) -> Tensor:
        """Trajectory head: decoded queries ``(..., D)`` → ``(..., T, 4)`` [x, y, cos, sin].

        ``ref_points (..., NR, ≥ 4)``: each query's own reference line ([x, y, cos, sin, …]
        in the ego frame; leading dims broadcast against the queries'), needed by the
        "reference" frame. "ego" frame: x, y are cumulative sums of per-step displacements;
        cos, sin are normalised.
        """
        raw = self.trajectory_head(queries).unflatten(-1, (self.steps, bk.TRAJECTORY_CHANNELS))
        if self.model_config.trajectory_frame == "ego":
            xy = torch.cumsum(raw[..., 0:2] * _STEP_SCALE, dim=-2)  # (..., T, 2)
            heading = F.normalize(raw[..., 2:4], dim=-1, eps=1e-6)  # (..., T, 2)
            return torch.cat([xy, heading], dim=-1)  # (..., T, 4)
        if ref_points is None:
            raise ValueError(
                'PlutoModel.trajectories: trajectory_frame "reference" needs ref_points'
            )
        table, s0 = reference_geometry(ref_points)  # (..., NR - 1, 11), (...)
        ds = F.softplus(raw[..., 0]) * _STEP_SCALE  # (..., T) ≥ 0
        s = s0[..., None] + torch.cumsum(ds, dim=-1)  # (..., T)
        lateral = raw[..., 1] * _LATERAL_SCALE  # (..., T)
        residual = F.normalize(raw[..., 2:4], dim=-1, eps=1e-6)  # (..., T, 2)
        return frenet_to_ego(table, s, lateral, residual)

    # ---------------------------------------------------------------------------- training
    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        """Imitation loss ``reg + cls_weight · cls`` and its terms (detached floats).

        ``reg``: smooth-L1 of the target mode (``TARGET_REF · M + TARGET_LON``) against
        ``TARGET_TRAJECTORY`` over x, y (m) and cos, sin; ``cls``: cross-entropy of the score
        logits over all ``R · M`` modes; ``ade`` / ``fde``: mean / final xy error (m) of the
        target mode. Raises ``FloatingPointError`` naming a non-finite term.
        """
        return self.imitation_loss(batch, self.decode(batch, self.encode(batch)))

    def imitation_loss(
        self, batch: dict[str, Tensor], modes: ModeOutput
    ) -> tuple[Tensor, dict[str, float]]:
        """The loss of ``forward`` from ``decode``'s output (reusable by other trainers).

        Only the target mode's trajectory is computed: the others get no gradient anyway.
        """
        target, target_mode, target_ok = self._targets(batch)  # (B, T, 4), (B,), ()
        b = modes.logits.shape[0]
        queries = modes.queries.flatten(1, 2)  # (B, R * M, D)
        rows = torch.arange(b, device=queries.device)
        chosen = queries[rows, target_mode]  # (B, D)
        refs = self._ref_points(batch)[rows, target_mode // self.num_modes]  # (B, NR, 8)
        predicted = self.trajectories(chosen, refs)  # (B, T, 4)
        reg = F.smooth_l1_loss(predicted, target)
        cls = F.cross_entropy(modes.logits.flatten(1), target_mode)
        loss = reg + self.model_config.cls_weight * cls
        with torch.no_grad():
            err = torch.linalg.vector_norm(predicted[..., 0:2] - target[..., 0:2], dim=-1)
            ade, fde = err.mean(), err[:, -1].mean()
        values = torch.stack(
            [loss.detach(), reg.detach(), cls.detach(), ade, fde, target_ok.to(ade.dtype)]
        ).tolist()  # one device sync for all checks
        if values.pop() < 1.0:
            raise ValueError(
                f"PlutoModel: {bk.TARGET_REF} / {bk.TARGET_LON} out of range or pointing at an "
                f"invalid reference line (REF_MASK false); R = {self.num_refs}, "
                f"M = {self.num_modes}"
            )
        loss_dict = dict(zip(("loss", "reg", "cls", "ade", "fde"), values, strict=True))
        for name in ("reg", "cls", "loss"):
            if not math.isfinite(loss_dict[name]):
                raise FloatingPointError(
                    f"PlutoModel: the {name!r} loss is {loss_dict[name]} (non-finite); "
                    "check the batch for NaN/inf features or targets"
                )
        return loss, loss_dict

    def _targets(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
        """Target trajectory, flat target mode (clamped in range) and a validity flag."""
        for key in bk.TARGET_KEYS:
            if key not in batch:
                raise KeyError(f"PlutoModel.forward: batch lacks the target {key!r}")
        target = batch[bk.TARGET_TRAJECTORY]
        expected = (batch[bk.EGO_STATE].shape[0], self.steps, bk.TRAJECTORY_CHANNELS)
        if tuple(target.shape) != expected:
            raise ValueError(
                f"PlutoModel: {bk.TARGET_TRAJECTORY} has shape {tuple(target.shape)}, "
                f"expected {expected}"
            )
        ref, lon = batch[bk.TARGET_REF], batch[bk.TARGET_LON]  # (B,), (B,)
        in_range = (ref >= 0) & (ref < self.num_refs) & (lon >= 0) & (lon < self.num_modes)
        ref = ref.clamp(0, self.num_refs - 1)
        lon = lon.clamp(0, self.num_modes - 1)
        on_valid = batch[bk.REF_MASK].gather(1, ref[:, None])[:, 0]  # (B,)
        return target, ref * self.num_modes + lon, (in_range & on_valid).all()

    @staticmethod
    def _ref_points(batch: dict[str, Tensor]) -> Tensor:
        """``REF_POINTS (B, R, NR, 8)``, zeroed on invalid lines (whatever they hold)."""
        return torch.where(batch[bk.REF_MASK][..., None, None], batch[bk.REF_POINTS], 0.0)

    # --------------------------------------------------------------------------- inference
    @torch.no_grad()
    def plan(self, batch: dict[str, Tensor]) -> PlanOutput:
        """Best-scored trajectory per scene (no targets used); see ``PlanOutput``."""
        modes = self.decode(batch, self.encode(batch))
        refs = self._ref_points(batch)[:, :, None]  # (B, R, 1, NR, 8)
        trajectories = self.trajectories(modes.queries, refs)  # (B, R, M, T, 4)
        b = modes.logits.shape[0]
        valid = batch[bk.REF_MASK][:, :, None].expand_as(modes.logits).flatten(1)  # (B, R * M)
        scores = torch.softmax(modes.logits.flatten(1), dim=-1).masked_fill(~valid, 0.0)
        best = scores.argmax(dim=-1)  # (B,)
        flat = trajectories.flatten(1, 2)  # (B, R * M, T, 4)
        best_trajectory = flat[torch.arange(b, device=flat.device), best]
        return PlanOutput(
            trajectory=best_trajectory,
            all_trajectories=trajectories,
            scores=scores,
            best_mode=best,
        )


def grow_ego_query_residual(model: PlutoModel) -> PlutoModel:
    """``model`` with the ego → query path (``ModelConfig.ego_query_residual``) added,
    zero-initialised: the grown model plans exactly as ``model`` (same device, same mode).
    A model that has the path already is returned as it is."""
    if model.model_config.ego_query_residual:
        return model
    import dataclasses

    config = dataclasses.replace(model.model_config, ego_query_residual=True)
    grown = PlutoModel(model.feature_config, config)
    missing, unexpected = grown.load_state_dict(model.state_dict(), strict=False)
    if unexpected or set(missing) != {"ego_to_query.weight", "ego_to_query.bias"}:
        raise ValueError(
            f"grow_ego_query_residual: unexpected state (missing {missing}, extra {unexpected})"
        )
    assert grown.ego_to_query is not None
    zero_init_(grown.ego_to_query)
    device = next(model.parameters()).device
    return grown.to(device).train(model.training)


def zero_init_(layer: nn.Linear) -> None:
    """Weights and bias 0: a residual branch that adds nothing until it is trained."""
    nn.init.zeros_(layer.weight)
    if layer.bias is not None:
        nn.init.zeros_(layer.bias)


def _one_hot(index: Tensor, mask: Tensor, size: int, dtype: torch.dtype) -> Tensor:
    """``(..., size)`` one-hot of ``index`` (clamped in range), all zeros where padded."""
    hot = F.one_hot(index.clamp(0, size - 1), size).to(dtype)
    return hot * mask[..., None].to(dtype)


def _check_features(batch: dict[str, Tensor], fc: FeatureConfig) -> None:
    """Shapes of the feature tensors against ``fc`` (``batch_keys``); raises ``ValueError``."""
    missing = [key for key in bk.FEATURE_KEYS if key not in batch]
    if missing:
        raise KeyError(f"PlutoModel: batch lacks the feature(s) {missing}")
    b = batch[bk.EGO_STATE].shape[0]
    na, nm, r = fc.max_agents, fc.max_polylines, fc.num_refs
    expected = {
        bk.EGO_STATE: (b, bk.EGO_STATE_CHANNELS),
        bk.AGENT_FEATURES: (b, na, fc.history_steps + 1, bk.AGENT_CHANNELS),
        bk.AGENT_KIND: (b, na),
        bk.AGENT_MASK: (b, na),
        bk.MAP_POINTS: (b, nm, fc.polyline_points, bk.MAP_CHANNELS),
        bk.MAP_TYPE: (b, nm),
        bk.MAP_ON_ROUTE: (b, nm),
        bk.MAP_LIGHT: (b, nm),
        bk.MAP_SPEED_LIMIT: (b, nm),
        bk.MAP_MASK: (b, nm),
        bk.REF_POINTS: (b, r, fc.ref_points, bk.REF_CHANNELS),
        bk.REF_MASK: (b, r),
    }
    for key, shape in expected.items():
        if tuple(batch[key].shape) != shape:
            raise ValueError(
                f"PlutoModel: {key} has shape {tuple(batch[key].shape)}, expected {shape} "
                "(batch_keys contract with this FeatureConfig)"
            )
    for key in (bk.AGENT_MASK, bk.MAP_MASK, bk.REF_MASK):
        if batch[key].dtype != torch.bool:
            raise ValueError(f"PlutoModel: {key} must be bool, got {batch[key].dtype}")
