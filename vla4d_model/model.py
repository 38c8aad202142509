"""A compact VLA-4D: visual tokens that know where (3D points) and when (time) they are, fused into a small
transformer over [visual, proprio, language] tokens, and an action head for A = [dx(3), dtheta(3), grip(1),
dt(1)].

The pieces follow the paper (``docs/methods.md``), scaled down to train on a CPU:

* learnable Fourier features ``psi(x) = 1/sqrt(d) [cos(x Wr^T) || sin(x Wr^T)]`` (:class:`FourierFeatures`);
* ``f4D = w_p [psi(p3D) || psi(t)]`` mapped by an MLP to the visual width (:class:`SpaceTimeEmbedding`);
* fusion ``f_v4D = f_v + softmax(q k^T / sqrt(d)) v`` with ``q = Wq f_v``, ``k = Wk f4D``, ``v = Wv f4D``
  (:class:`Fusion`; concatenation and weighting as the paper's alternatives);
* a transformer encoder in place of the 7B language model, with the instruction as word tokens (a vocabulary
  of the training tasks' words instead of a pretrained tokenizer: nothing is downloaded);
* an MLP head on a learned action query token; L1 on each of dx, dtheta, grip, dt (:func:`action_loss`);
  with ``action_horizon`` H > 1 the head predicts the next H commands and dt (an action chunk).

The visual encoder is a small convolutional patchifier trained from scratch (the paper uses Qwen2.5-VL's).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from vla4d_model.config import ModelConfig

SPATIAL_DIM = 6  # dx dy dz droll dpitch dyaw


class FourierFeatures(nn.Module):
    """Learnable Fourier features: psi(x) = 1/sqrt(d) [cos(x Wr^T) || sin(x Wr^T)], d output features."""

    def __init__(self, in_dim: int, d: int, sigma: float) -> None:
        super().__init__()
        self.d = d
        self.Wr = nn.Parameter(torch.randn(d // 2, in_dim) * sigma)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        proj = x @ self.Wr.T
        return torch.cat([torch.cos(proj), torch.sin(proj)], dim=-1) / math.sqrt(self.d)


class SpaceTimeEmbedding(nn.Module):
    """f4D = w_p [psi(p3D) || psi(t)], then an MLP to the visual width. Either part can be switched off."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        n_points = 3 * cfg.point_sub**2  # a token's points (one per sub-patch), concatenated
        self.spatial = FourierFeatures(n_points, cfg.fourier_dim, cfg.spatial_sigma) if cfg.spatial else None
        self.temporal = FourierFeatures(1, cfg.fourier_dim, cfg.temporal_sigma) if cfg.temporal else None
        n = cfg.fourier_dim * (int(cfg.spatial) + int(cfg.temporal))
        self.w_p = nn.Linear(n, n, bias=False)
        self.mlp = nn.Sequential(nn.Linear(n, cfg.width), nn.GELU(), nn.Linear(cfg.width, cfg.width))

    def forward(self, points: torch.Tensor, times: torch.Tensor) -> torch.Tensor:
        """points (B, N, 3 S^2) metres (a token's S^2 points), times (B, N, 1) seconds -> (B, N, width)."""
        parts = []
        if self.spatial is not None:
            parts.append(self.spatial(points))
        if self.temporal is not None:
            parts.append(self.temporal(times))
        return self.mlp(self.w_p(torch.cat(parts, dim=-1)))


class Fusion(nn.Module):
    """Visual features f_v with 4D features f4D: attention (the paper's), concatenation, or weighting."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.mode = cfg.fusion
        w = cfg.width
        if self.mode == "attention":
            self.q, self.k, self.v = nn.Linear(w, w), nn.Linear(w, w), nn.Linear(w, w)
        elif self.mode == "concat":
            self.proj = nn.Linear(2 * w, w)
        elif self.mode == "weight":
            self.alpha = nn.Parameter(torch.zeros(w))

    def forward(self, f_v: torch.Tensor, f_4d: torch.Tensor | None) -> torch.Tensor:
        if self.mode == "none" or f_4d is None:
            return f_v
        if self.mode == "attention":
            q, k, v = self.q(f_v), self.k(f_4d), self.v(f_4d)
            attn = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(q.shape[-1]), dim=-1)
            return f_v + attn @ v
        if self.mode == "concat":
            return self.proj(torch.cat([f_v, f_4d], dim=-1))
        return f_v + self.alpha * f_4d


class PatchEncoder(nn.Module):
    """(B, 3, S, S) uint8 images -> (B, (S / patch)^2, width) patch tokens, row-major like the point grid."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        c = max(cfg.width // 4, 16)
        k = cfg.patch // 4
        self.net = nn.Sequential(
            nn.Conv2d(3, c, 3, stride=2, padding=1),
            nn.GELU(),
            nn.Conv2d(c, 2 * c, 3, stride=2, padding=1),
            nn.GELU(),
            nn.Conv2d(2 * c, cfg.width, k, stride=k),
        )

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = images.float() / 127.5 - 1.0
        return self.net(x).flatten(2).transpose(1, 2)


class VLA4D(nn.Module):
    """The policy network. Inputs (a batch of samples, V views, F = history frames, G = grid^2 patches):

    * ``images`` (B, F, V, 3, S, S) uint8; ``points`` (B, F, V, G S^2, 3) world metres (the point grid,
      ``ModelConfig.point_grid`` squared); ``times`` (B, F) seconds
      from the episode start of each frame;
    * ``state`` (B, 9) proprioception (eef position, quaternion, gripper) in the dataset's convention;
    * ``words`` (B, L) int64 word ids (0 = padding).

    Output (B, 7 H + 1): normalised [dx(3), dtheta(3), grip] for each of the H = ``action_horizon`` predicted
    steps, then dt (see :class:`vla4d_model.data.Normalizer`); H = 1: [dx, dtheta, grip, dt].
    """

    def __init__(self, cfg: ModelConfig, vocab_size: int) -> None:
        super().__init__()
        self.cfg = cfg
        w, g2, v = cfg.width, cfg.grid**2, len(cfg.cameras)
        self.encoder = PatchEncoder(cfg)
        self.patch_pos = nn.Parameter(torch.zeros(1, 1, v, g2, w))  # per view and patch position
        self.frame_pos = nn.Parameter(torch.zeros(1, cfg.history, 1, 1, w))  # which history frame
        self.space_time = SpaceTimeEmbedding(cfg) if cfg.uses_4d else None
        self.fusion = Fusion(cfg)
        self.proprio = nn.Sequential(nn.Linear(9, w), nn.GELU(), nn.Linear(w, w)) if cfg.proprio else None
        self.words = nn.Embedding(vocab_size, w, padding_idx=0)
        self.word_pos = nn.Parameter(torch.zeros(1, cfg.max_words, w))
        self.query = nn.Parameter(torch.zeros(1, 1, w))
        self.type_emb = nn.Parameter(torch.zeros(4, w))  # visual, proprio, language, query
        layer = nn.TransformerEncoderLayer(
            w,
            cfg.heads,
            dim_feedforward=4 * w,
            dropout=cfg.dropout,
            activation="gelu",
            batch_first=True,
            norm_first=True,
        )
        self.transformer = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(w)
        self.head = nn.Sequential(nn.Linear(w, w), nn.GELU(), nn.Linear(w, cfg.out_dim))
        for p in (self.patch_pos, self.frame_pos, self.word_pos, self.query, self.type_emb):
            nn.init.normal_(p, std=0.02)

    def forward(
        self,
        images: torch.Tensor,
        points: torch.Tensor,
        times: torch.Tensor,
        state: torch.Tensor,
        words: torch.Tensor,
    ) -> torch.Tensor:
        b, f, v = images.shape[:3]
        cfg = self.cfg
        g2 = cfg.grid**2
        f_v = self.encoder(images.reshape(b * f * v, *images.shape[3:])).reshape(b, f, v, g2, cfg.width)
        f_v = (f_v + self.patch_pos + self.frame_pos[:, :f]).reshape(b, f * v * g2, cfg.width)
        f_4d = None
        if self.space_time is not None:
            if cfg.time_origin == "now":  # each frame's time relative to the current (last) frame
                times = times - times[:, -1:]
            t = times[:, :, None, None, None].expand(b, f, v, g2, 1).reshape(b, f * v * g2, 1)
            f_4d = self.space_time(token_points(points, cfg).reshape(b, f * v * g2, -1), t)  # (B, F*V*G, W)
            if cfg.fusion_identity:  # which view, patch and frame each 4D feature belongs to
                ident = (self.patch_pos + self.frame_pos[:, :f]).expand(b, f, v, g2, cfg.width)
                f_4d = f_4d + ident.reshape(b, f * v * g2, cfg.width)
        tokens = [self.fusion(f_v, f_4d) + self.type_emb[0]]
        if self.proprio is not None:
            tokens.append(self.proprio(state)[:, None] + self.type_emb[1])
        n_words = words.shape[1]
        tokens.append(self.words(words) + self.word_pos[:, :n_words] + self.type_emb[2])
        tokens.append(self.query.expand(b, 1, cfg.width) + self.type_emb[3])
        x = torch.cat(tokens, dim=1)
        pad = torch.zeros(x.shape[:2], dtype=torch.bool, device=x.device)
        pad[:, x.shape[1] - 1 - n_words : x.shape[1] - 1] = words == 0  # padding words are not attended to
        x = self.transformer(x, src_key_padding_mask=pad)
        return self.head(self.norm(x[:, -1]))


def token_points(points: torch.Tensor, cfg: ModelConfig) -> torch.Tensor:
    """(B, F, V, P^2, 3) points on the row-major P x P point grid (P = grid * point_sub, S = point_sub) ->
    (B, F, V, G, 3 S^2): each token's S x S sub-patch points, row-major within the patch, concatenated."""
    s, g = cfg.point_sub, cfg.grid
    if s == 1:
        return points
    b, f, v = points.shape[:3]
    x = points.reshape(b, f, v, g, s, g, s, 3).permute(0, 1, 2, 3, 5, 4, 6, 7)
    return x.reshape(b, f, v, g * g, s * s * 3)


def action_loss(
    pred: torch.Tensor, target: torch.Tensor, use_dt: bool = True, mask: torch.Tensor | None = None
) -> dict[str, torch.Tensor]:
    """L1 on each of dx, dtheta, grip and (with ``use_dt``) dt, on normalised values; ``total`` is their sum.

    ``pred`` and ``target`` are (B, 7 H + 1) (see :class:`VLA4D`); ``mask`` (B, H) marks the predicted steps
    that exist (an action chunk running past its episode's end is padded, and the padding is not learned).
    """
    b = pred.shape[0]
    h = (pred.shape[1] - 1) // 7
    p, t = pred[:, :-1].reshape(b, h, 7), target[:, :-1].reshape(b, h, 7)
    w = torch.ones(b, h, dtype=pred.dtype) if mask is None else mask.to(pred.dtype)
    n = w.sum().clamp(min=1.0)
    err = (p - t).abs()

    def masked(e: torch.Tensor) -> torch.Tensor:
        return (e * w).sum() / n

    parts = {
        "dx": masked(err[..., 0:3].mean(-1)),
        "dtheta": masked(err[..., 3:6].mean(-1)),
        "grip": masked(err[..., 6]),
    }
    if use_dt:
        parts["dt"] = (pred[:, -1] - target[:, -1]).abs().mean()
    parts["total"] = sum(parts.values())
    return parts


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
