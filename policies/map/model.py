"""The MAP network (paper §3.1–3.4), with its ablations and a UniV2X-style baseline head.

Shapes: B batch, C BEV channels, S = bev_size, N = (S / stride)² BEV tokens of D channels,
Q = map classes, T = 10 future steps. Coordinates are the ego frame (x forward, y left, m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from policies.map.config import MapConfig

# Fixed input scales of the ego status (speed m/s, accel_lon, accel_lat m/s², yaw rate rad/s,
# heading rad) so the MLP sees values of order 1.
EGO_SCALE = (10.0, 3.0, 3.0, 0.5, math.pi)


def sine_positions(side: int, dim: int) -> torch.Tensor:
    """2-D sinusoidal positional encoding (side², dim) for a side × side token grid."""
    quarter = dim // 4
    freq = torch.exp(torch.arange(quarter) * (-math.log(10000.0) / max(quarter, 1)))
    coords = torch.arange(side, dtype=torch.float32)
    yy, xx = torch.meshgrid(coords, coords, indexing="ij")
    parts = []
    for c in (yy.reshape(-1, 1), xx.reshape(-1, 1)):
        parts += [torch.sin(c * freq), torch.cos(c * freq)]
    pe = torch.cat(parts, dim=1)
    return F.pad(pe, (0, dim - pe.shape[1]))


def _conv(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
        nn.GroupNorm(min(8, c_out // 4), c_out),
        nn.ReLU(inplace=True),
    )


class BevEncoder(nn.Module):
    """CNN standing in for BEVFormer: BEV raster (B, C, S, S) -> tokens F_BEV (B, N, D) with
    positional encoding added, and pixel features (B, D, S/mask_stride, S/mask_stride).

    A patchify stem goes straight to the mask resolution (the rasters are sparse binary
    layers, so nothing is lost that a strided stack would keep), then stride-2 stages reach
    the token resolution; the pixel features fuse both levels.
    """

    def __init__(self, cfg: MapConfig) -> None:
        super().__init__()
        width = cfg.dim // 2
        self.stem = nn.Sequential(
            nn.Conv2d(cfg.bev_channels, width, cfg.mask_stride, stride=cfg.mask_stride),
            nn.GroupNorm(min(8, width // 4), width),
            nn.ReLU(inplace=True),
            _conv(width, width),
        )
        downs, c_in = [], width
        for _ in range(int(math.log2(cfg.stride // cfg.mask_stride))):
            downs += [_conv(c_in, cfg.dim, stride=2), _conv(cfg.dim, cfg.dim)]
            c_in = cfg.dim
        self.down = nn.Sequential(*downs)
        self.skip = nn.Conv2d(width, cfg.dim, 1)
        self.pixel = nn.Sequential(nn.ReLU(inplace=True), nn.Conv2d(cfg.dim, cfg.dim, 1))
        self.register_buffer("pos", sine_positions(cfg.bev_size // cfg.stride, cfg.dim), persistent=False)

    def forward(self, bev: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        fine = self.stem(bev)  # (B, D/2, S/ms, S/ms)
        top = self.down(fine)  # (B, D, S/stride, S/stride)
        up = F.interpolate(top, size=fine.shape[-2:], mode="bilinear", align_corners=False)
        pixel = self.pixel(up + self.skip(fine))  # (B, D, S/ms, S/ms)
        # (B, N, D): a view of the channels-last activation; flatten(2) would copy it first
        tokens = top.permute(0, 2, 3, 1).flatten(1, 2)
        return tokens, tokens + self.pos, pixel


def few_query_attention(attn: nn.MultiheadAttention, q: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
    """``attn(q, memory, memory)`` for M queries (B, M, D) over N ≫ M memory tokens (B, N, D),
    without projecting the memory: (B, M, D).

    Per head h, the scores Q_h · (W_k,h m + b_k,h) are (W_k,hᵀ Q_h) · m plus a per-query
    constant that the softmax removes, and since the weights sum to one the output is
    W_v,h (softmax · m) + b_v,h. That costs O(B·H·M·N·D) instead of the O(B·N·D²) of
    projecting keys and values, and never materialises (B, N, D) keys or values, whose memory
    traffic made a batch of 32 slower per frame than one. Same function, other float rounding.
    """
    b, m, d = q.shape
    h = attn.num_heads
    wq, wk, wv = attn.in_proj_weight.split(d)
    bq, _, bv = attn.in_proj_bias.split(d)
    query = F.linear(q, wq, bq).view(b, m, h, d // h).transpose(1, 2)  # (B, H, M, d/H)
    keys = torch.einsum("bhmk,hkd->bhmd", query, wk.view(h, d // h, d)) / math.sqrt(d // h)
    weights = torch.einsum("bhmd,bnd->bhmn", keys, memory).softmax(-1)
    context = torch.einsum("bhmn,bnd->bhmd", weights, memory)  # (B, H, M, D)
    out = torch.einsum("bhmd,hkd->bhmk", context, wv.view(h, d // h, d)) + bv.view(1, h, 1, d // h)
    return attn.out_proj(out.transpose(1, 2).reshape(b, m, d))


def cross_attention(attn: nn.MultiheadAttention, q: torch.Tensor, memory: torch.Tensor, folded: bool) -> torch.Tensor:
    """Queries (B, M, D) over memory (B, N, D) by ``few_query_attention`` or torch's own."""
    if folded:
        return few_query_attention(attn, q, memory)
    return attn(q, memory, memory, need_weights=False)[0]


class CrossBlock(nn.Module):
    """Pre-norm cross-attention + FFN: queries (B, M, D) attend to memory (B, N, D)."""

    def __init__(self, dim: int, heads: int, folded: bool = False) -> None:
        super().__init__()
        self.folded = folded
        self.norm_q, self.norm_ff = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.ff = nn.Sequential(nn.Linear(dim, 2 * dim), nn.ReLU(inplace=True), nn.Linear(2 * dim, dim))

    def forward(self, q: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        q = q + cross_attention(self.attn, self.norm_q(q), memory, self.folded)
        return q + self.ff(self.norm_ff(q))


def decoder_layer(layer: nn.TransformerDecoderLayer, q: torch.Tensor, memory: torch.Tensor, folded: bool) -> torch.Tensor:
    """A pre-norm ``nn.TransformerDecoderLayer`` (no dropout, no masks) with its
    cross-attention by ``cross_attention``: what ``layer(q, memory)`` computes when not folded."""
    if not folded:
        return layer(q, memory)
    x = q + layer.self_attn(*(3 * [layer.norm1(q)]), need_weights=False)[0]
    x = x + few_query_attention(layer.multihead_attn, layer.norm2(x), memory)
    return x + layer.linear2(layer.activation(layer.linear1(layer.norm3(x))))


class StatusEncoder(nn.Module):
    """Linear components (B, 5) through an MLP and the command (B,) through an embedding,
    encoded separately and concatenated: (B, out_dim)."""

    def __init__(self, cfg: MapConfig, out_dim: int) -> None:
        super().__init__()
        half = out_dim // 2
        self.linear = nn.Sequential(nn.Linear(cfg.ego_dims, half), nn.ReLU(inplace=True), nn.Linear(half, half))
        self.command = nn.Embedding(cfg.commands, out_dim - half)
        self.register_buffer("scale", torch.tensor(EGO_SCALE), persistent=False)

    def forward(self, ego_status: torch.Tensor, command: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.linear(ego_status / self.scale), self.command(command)], dim=-1)


class MapDecoder(nn.Module):
    """Plan-enhancing Online Mapping (Panoptic-SegFormer-style mask decoder).

    One learned query per map class attends (self-attention, then cross-attention over the
    BEV tokens) through ``map_layers`` layers; each layer predicts a mask per query (dot
    product with the pixel features) and a presence logit. The mapping memory M_map is the
    BEV tokens enriched with the last layer's mask probabilities: (B, N, D).
    """

    def __init__(self, cfg: MapConfig) -> None:
        super().__init__()
        self.queries = nn.Embedding(cfg.map_classes, cfg.dim)
        self.layers = nn.ModuleList(
            nn.TransformerDecoderLayer(cfg.dim, cfg.heads, 2 * cfg.dim, dropout=0.0, batch_first=True, norm_first=True)
            for _ in range(cfg.map_layers)
        )
        self.norm = nn.LayerNorm(cfg.dim)
        self.mask_embed = nn.Sequential(nn.Linear(cfg.dim, cfg.dim), nn.ReLU(inplace=True), nn.Linear(cfg.dim, cfg.dim))
        self.presence = nn.Linear(cfg.dim, 1)
        self.memory = nn.Linear(cfg.dim + cfg.map_classes, cfg.dim)
        self.pool = cfg.stride // cfg.mask_stride
        self.folded = cfg.folded_attention

    def forward(self, tokens_pos: torch.Tensor, tokens: torch.Tensor, pixel: torch.Tensor):
        q = self.queries.weight.unsqueeze(0).expand(tokens.shape[0], -1, -1)
        masks, presence = [], []
        for layer in self.layers:
            q = decoder_layer(layer, q, tokens_pos, self.folded)
            h = self.norm(q)
            masks.append(torch.einsum("bqd,bdhw->bqhw", self.mask_embed(h), pixel))  # (B, Q, h, w)
            presence.append(self.presence(h).squeeze(-1))  # (B, Q)
        probs = F.avg_pool2d(torch.sigmoid(masks[-1]), self.pool).flatten(2).transpose(1, 2)  # (B, N, Q)
        memory = self.memory(torch.cat([tokens, probs], dim=-1))
        return memory, masks, presence, h


class OccupancyBranch(nn.Module):
    """The collision-aware MAP's light agent branch: the other agents' future occupancy at every
    planning step, as logits (B, T, h, w) at the mask resolution from the BEV pixel features,
    and the occupancy memory M_occ (B, N, D): the BEV tokens enriched with those probabilities,
    max-pooled to the token grid (a car covers a fraction of a token; averaging would fade
    it), for the planning query to cross-attend. The agents are the ones the BEV shows; the
    supervision (``losses.occupancy_targets``) is their recorded future boxes."""

    def __init__(self, cfg: MapConfig) -> None:
        super().__init__()
        self.head = nn.Sequential(_conv(cfg.dim, cfg.dim // 2), nn.Conv2d(cfg.dim // 2, cfg.future_steps, 1))
        self.memory = nn.Linear(cfg.dim + cfg.future_steps, cfg.dim)
        self.pool = cfg.stride // cfg.mask_stride

    def forward(self, tokens: torch.Tensor, pixel: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        logits = self.head(pixel)  # (B, T, h, w)
        probs = F.max_pool2d(torch.sigmoid(logits), self.pool).flatten(2).transpose(1, 2)  # (B, N, T)
        return self.memory(torch.cat([tokens, probs], dim=-1)), logits


@dataclass
class MapOutput:
    """Network outputs. traj (B, T, 2) waypoints m; sigma (B, T, 2) m and rho (B, T) of the
    Gaussian plan head (None from the "mean" head);
    alpha (B,) fusion weight (NaN for the UniV2X head); mask_logits / presence_logits one
    entry per decoder layer: (B, Q, h, w) and (B, Q); occupancy_logits (B, T, h, w), the
    agents' future occupancy, from the collision-aware head only (else None)."""

    traj: torch.Tensor
    sigma: torch.Tensor | None
    rho: torch.Tensor | None
    alpha: torch.Tensor
    mask_logits: list[torch.Tensor]
    presence_logits: list[torch.Tensor]
    occupancy_logits: torch.Tensor | None = None


def bivariate_gaussian_activation(raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """UniV2X planning-head activation on (..., 5): mu as is, sigma = exp, rho = tanh."""
    return raw[..., :2], torch.exp(raw[..., 2:4]), torch.tanh(raw[..., 4])


def plan_outputs(cfg: MapConfig) -> int:
    """Decoder outputs per future step: μ (2), then raw σ (2) and raw ρ for the Gaussian head."""
    return 5 if cfg.plan_head == "gaussian" else 2


def plan_decoder(cfg: MapConfig) -> nn.Sequential:
    """The planning query (B, D) -> per future step ``plan_outputs``: (B, T·k)."""
    return nn.Sequential(nn.Linear(cfg.dim, cfg.dim), nn.ReLU(inplace=True), nn.Linear(cfg.dim, cfg.future_steps * plan_outputs(cfg)))


class MapNet(nn.Module):
    """BEV + ego status + command -> trajectory, map masks, fusion weight.

    With ``fusion="ego_mlp"`` it is the ego-status-only baseline in the manner of AD-MLP (Zhai
    et al., 2023): the status encoding through an MLP to the same decoder, with no BEV encoder,
    no mapping and no adapter (``mask_logits`` and ``presence_logits`` are empty, α is NaN).
    With ``fusion="occ"`` it is the collision-aware MAP: MAP as it is, then the fused planning
    query cross-attends the ``OccupancyBranch``'s memory before the decoder, as the paper's
    future work proposes (a light agent branch in place of UniV2X's removed modules).
    """

    def __init__(self, cfg: MapConfig) -> None:
        super().__init__()
        self.cfg = cfg
        if cfg.fusion == "ego_mlp":
            self.ego = StatusEncoder(cfg, cfg.dim)
            self.ego_mlp = nn.Sequential(nn.Linear(cfg.dim, cfg.dim), nn.ReLU(inplace=True), nn.Linear(cfg.dim, cfg.dim),
                                         nn.ReLU(inplace=True))
            self.decoder = plan_decoder(cfg)
            return
        # Construction order fixes the seeded initial weights: keep it.
        if cfg.dropped_channels:  # (1, C, 1, 1): 0 for a channel the network must not see
            self.register_buffer("kept_channels", torch.tensor(cfg.kept_channels, dtype=torch.float32).view(1, -1, 1, 1),
                                 persistent=False)
        self.bev = BevEncoder(cfg)
        self.pom = MapDecoder(cfg)
        self.ego = StatusEncoder(cfg, cfg.dim)
        folded = cfg.folded_attention
        self.pom_attn = CrossBlock(cfg.dim, cfg.heads, folded)
        self.ep_attn = nn.ModuleList(CrossBlock(cfg.dim, cfg.heads, folded) for _ in range(cfg.ep_layers))
        # Weight adapter: its own status encoding -> 64-d -> one logit -> sigmoid = alpha.
        self.adapter_status = StatusEncoder(cfg, 64)
        self.adapter = nn.Sequential(nn.Linear(64, 64), nn.ReLU(inplace=True), nn.Linear(64, 1))
        if cfg.fusion == "univ2x":
            # UniV2X: upstream queries (map queries + ego) concatenated and MLP-fused, then BEV.
            self.univ2x_fuse = nn.Sequential(
                nn.Linear((cfg.map_classes + 1) * cfg.dim, cfg.dim), nn.ReLU(inplace=True), nn.Linear(cfg.dim, cfg.dim)
            )
            self.univ2x_attn = nn.ModuleList(CrossBlock(cfg.dim, cfg.heads, folded) for _ in range(cfg.ep_layers))
        self.decoder = plan_decoder(cfg)
        if cfg.fusion == "occ":
            self.occupancy = OccupancyBranch(cfg)
            self.occ_attn = CrossBlock(cfg.dim, cfg.heads, folded)
        # Conv weights in channels-last layout: oneDNN then runs the encoder without reordering
        # every activation: 1.13x training throughput on CPU (benchmarks/bench_map.py); same maths.
        self.to(memory_format=torch.channels_last)

    @torch.no_grad()
    def plan(self, bev: torch.Tensor, ego_status: torch.Tensor, command: torch.Tensor) -> MapOutput:
        """Inference: ``forward`` without gradients, in chunks of at most ``cfg.inference_batch``
        frames (each frame's outputs are those of its chunk's forward pass)."""
        n = self.cfg.inference_batch
        if len(bev) <= n:
            return self(bev, ego_status, command)
        parts = [self(bev[k : k + n], ego_status[k : k + n], command[k : k + n]) for k in range(0, len(bev), n)]
        layers = range(len(parts[0].mask_logits))
        return MapOutput(
            *(None if getattr(parts[0], f) is None else torch.cat([getattr(p, f) for p in parts])
              for f in ("traj", "sigma", "rho", "alpha")),
            [torch.cat([p.mask_logits[k] for p in parts]) for k in layers],
            [torch.cat([p.presence_logits[k] for p in parts]) for k in layers],
            None if parts[0].occupancy_logits is None else torch.cat([p.occupancy_logits for p in parts]),
        )

    def forward(self, bev: torch.Tensor, ego_status: torch.Tensor, command: torch.Tensor) -> MapOutput:
        """bev (B, C, S, S) float in [0, 1]; ego_status (B, 5); command (B,) long."""
        cfg = self.cfg
        if cfg.fusion == "ego_mlp":
            return self._decode(self.ego_mlp(self.ego(ego_status, command)), torch.full((bev.shape[0],), float("nan"), device=bev.device), [], [])
        if cfg.dropped_channels:
            bev = bev * self.kept_channels
        tokens, tokens_pos, pixel = self.bev(bev)
        memory, masks, presence, map_queries = self.pom(tokens_pos, tokens, pixel)
        e_ego = self.ego(ego_status, command).unsqueeze(1)  # (B, 1, D)
        b = bev.shape[0]
        if cfg.fusion == "univ2x":
            q = self.univ2x_fuse(torch.cat([map_queries.flatten(1), e_ego.squeeze(1)], dim=-1)).unsqueeze(1)
            for block in self.univ2x_attn:
                q = block(q, tokens_pos)
            fused, alpha = q, torch.full((b,), float("nan"), device=bev.device)
        else:
            q_map = self.pom_attn(e_ego, memory + self.bev.pos)  # Q_map: ego over M_map
            q_plan = e_ego
            for block in self.ep_attn:  # Q_plan: ego over F_BEV, blind to the mapping outputs
                q_plan = block(q_plan, tokens_pos)
            if cfg.fusion == "no_pom":
                alpha = torch.ones(b, device=bev.device)
            elif cfg.fusion == "no_ep":
                alpha = torch.zeros(b, device=bev.device)
            else:
                alpha = torch.sigmoid(self.adapter(self.adapter_status(ego_status, command))).squeeze(-1)
            a = alpha.view(b, 1, 1)
            fused = a * q_plan + (1 - a) * q_map
        occupancy = None
        if cfg.fusion == "occ":  # the fused query over where the other agents will be
            occ_memory, occupancy = self.occupancy(tokens, pixel)
            fused = self.occ_attn(fused, occ_memory + self.bev.pos)
        return self._decode(fused.squeeze(1), alpha, masks, presence, occupancy)

    def _decode(
        self, query: torch.Tensor, alpha: torch.Tensor, masks: list, presence: list, occupancy: torch.Tensor | None = None
    ) -> MapOutput:
        """The planning query (B, D) through the decoder to waypoints (and, from the Gaussian
        head, each step's σ and ρ)."""
        raw = self.decoder(query).view(query.shape[0], self.cfg.future_steps, plan_outputs(self.cfg))
        mu, sigma, rho = bivariate_gaussian_activation(raw) if self.cfg.plan_head == "gaussian" else (raw, None, None)
        return MapOutput(torch.cumsum(mu, dim=1), sigma, rho, alpha, masks, presence, occupancy)

