"""What the planner feels of a scorer: the candidates of one step ranked against each other.

The greedy planner only ever compares the candidates of one step (the neighbours of one pose in one
map), so beside the paper's global Spearman's rho over all samples this module measures, per group
of samples that share (scene, episode, step):

- within-step Spearman: rho between predicted and oracle scores inside each group, averaged over the
  groups whose oracle scores are not all equal;
- top-1 regret: (best oracle gain - oracle gain of the predicted best) / best oracle gain, averaged
  over the groups whose best gain is positive (0: the pick is always the oracle's best).

and gives the training pieces that act on those groups: a pairwise (RankNet) loss over the ordered
pairs of a group, a listwise (ListNet) loss over each group's softmax, and the mirror augmentation.
Reflecting a camera-aligned input grid across the camera's vertical plane (the left axis, H) gives
the input of the mirrored world, whose oracle label is the same, since the frustum is symmetric
about that plane: the label is kept.
"""

from __future__ import annotations

import numpy as np

MIRROR_AXIS = -2  # [.., C, D, H, W]: H runs along the camera's left axis, symmetric about the camera


def step_groups(scene: np.ndarray, episode: np.ndarray, step: np.ndarray) -> np.ndarray:
    """A group id per sample: equal for the samples of one (scene, episode, step)."""
    keys = np.stack([np.unique(np.asarray(scene), return_inverse=True)[1].ravel(),
                     np.asarray(episode, dtype=np.int64), np.asarray(step, dtype=np.int64)], axis=1)
    return np.unique(keys, axis=0, return_inverse=True)[1].ravel()


def _ranks(values: np.ndarray) -> np.ndarray:
    """Average ranks (ties share their mean rank), as Spearman's rho uses."""
    order = np.argsort(values, kind="stable")
    ranks = np.empty(len(values), dtype=np.float64)
    ranks[order] = np.arange(len(values), dtype=np.float64)
    unique, inverse = np.unique(values, return_inverse=True)
    if len(unique) < len(values):
        sums = np.bincount(inverse, weights=ranks)
        ranks = (sums / np.bincount(inverse))[inverse]
    return ranks


def step_values(prediction, target, groups) -> tuple[np.ndarray, np.ndarray]:
    """Per step group, in group-id order: within-step Spearman (NaN where the oracle scores are all
    equal or the group has one sample) and top-1 regret (NaN where the best oracle gain is not positive)."""
    prediction, target, groups = np.asarray(prediction, float), np.asarray(target, float), np.asarray(groups)
    order = np.argsort(groups, kind="stable")
    members = np.split(order, np.flatnonzero(np.diff(groups[order])) + 1) if len(order) else []
    rhos, regrets = np.full(len(members), np.nan), np.full(len(members), np.nan)
    for index, group in enumerate(members):
        p, t = prediction[group], target[group]
        if len(t) > 1 and np.ptp(t) > 0:
            rp, rt = _ranks(p), _ranks(t)
            spread = np.std(rp) * np.std(rt)
            rhos[index] = float(np.mean((rp - rp.mean()) * (rt - rt.mean())) / spread) if spread > 0 else 0.0
        best = t.max()
        if best > 0:
            regrets[index] = float((best - t[int(np.argmax(p))]) / best)
    return rhos, regrets


def within_step_metrics(prediction, target, groups) -> dict:
    """Mean within-step Spearman and mean top-1 regret over the groups, with the group counts."""
    rhos, regrets = (values[~np.isnan(values)] for values in step_values(prediction, target, groups))
    return {"within_step_spearman": float(np.mean(rhos)) if len(rhos) else None, "ranked_steps": len(rhos),
            "top1_regret": float(np.mean(regrets)) if len(regrets) else None, "regret_steps": len(regrets)}


def pairwise_loss(prediction, target, groups, temperature: float = 1.0):
    """RankNet loss: mean softplus(-(p_i - p_j) / temperature) over the pairs of one group with
    target_i > target_j (torch tensors; 0 when the batch holds no such pair)."""
    import torch  # torch loads in ~0.6 s: only where a network runs

    same = groups[:, None] == groups[None, :]
    ordered = same & (target[:, None] > target[None, :])
    if not bool(ordered.any()):
        return prediction.sum() * 0.0
    margins = (prediction[:, None] - prediction[None, :])[ordered] / temperature
    return torch.nn.functional.softplus(-margins).mean()


def listwise_loss(prediction, target, groups, temperature: float = 1.0):
    """ListNet loss: per group of two or more samples, the cross-entropy of the softmax of the
    predictions against the softmax of the targets (each over its group, scaled by 1 / temperature),
    averaged over those groups (torch tensors; 0 when no group has two samples)."""
    import torch  # torch loads in ~0.6 s: only where a network runs

    _, index, counts = torch.unique(groups, return_inverse=True, return_counts=True)
    if not bool((counts > 1).any()):
        return prediction.sum() * 0.0

    def group_log_softmax(values):
        peak = torch.full((len(counts),), -torch.inf, dtype=values.dtype, device=values.device)
        shifted = values - peak.scatter_reduce(0, index, values.detach(), "amax")[index]
        totals = torch.zeros(len(counts), dtype=values.dtype, device=values.device).index_add(0, index, shifted.exp())
        return shifted - totals.log()[index]

    weights = group_log_softmax(target / temperature).exp()
    cross = torch.zeros(len(counts), dtype=prediction.dtype, device=prediction.device)
    cross = cross.index_add(0, index, -weights * group_log_softmax(prediction / temperature))
    return cross[counts > 1].mean()


def mirror_inputs(inputs: np.ndarray, flip: np.ndarray) -> np.ndarray:
    """``inputs`` [N, C, D, H, W] with the samples where ``flip`` is true reflected along H."""
    out = np.array(inputs, copy=True)
    out[flip] = np.flip(inputs[flip], axis=MIRROR_AXIS)
    return out
