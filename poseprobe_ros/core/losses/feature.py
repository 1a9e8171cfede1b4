"""Multi-layer feature-metric consistency L_Fea (eq:fea-con): cosine distance of features at aligned pixels."""
from __future__ import annotations

import torch
import torch.nn.functional as F


def feature_metric_error(feats_i: list[torch.Tensor], feats_j: list[torch.Tensor]) -> torch.Tensor:
    """e_x = sum_k 1 - cos(F_{j,k}(pi(S_x, P_j)), F_{i,k}(x)) per pixel.

    Args:
        feats_i: M tensors [N, C_k], features at x in view i.
        feats_j: M tensors [N, C_k], features at the reprojection of S_x in view j.
    Returns:
        [N] errors in [0, 2M].
    """
    if len(feats_i) != len(feats_j) or not feats_i:
        raise ValueError(f"need the same non-zero number of layers, got {len(feats_i)} and {len(feats_j)}")
    err = torch.zeros(feats_i[0].shape[0], dtype=feats_i[0].dtype, device=feats_i[0].device)
    for fi, fj in zip(feats_i, feats_j):
        err = err + (1.0 - F.cosine_similarity(fi, fj, dim=-1, eps=1e-8))
    return err


def feature_metric_loss(feats_i: list[torch.Tensor], feats_j: list[torch.Tensor],
                        visibility: torch.Tensor) -> torch.Tensor:
    """L_Fea = sum_x gamma_x e_x / sum_x gamma_x (visibility-weighted mean; 0 when nothing is visible).

    Args:
        visibility: [N] gamma_x in [0, 1] (0: out of view or occluded in view j).
    """
    gamma = visibility.to(feats_i[0])
    err = feature_metric_error(feats_i, feats_j)
    return (gamma * err).sum() / gamma.sum().clamp_min(1.0)
