"""The paper's training objective (FishDreamer §Training, after LaMa): each loss is a plain function.

Conventions: images are float [B,3,H,W] in [0,1]; ``blind_mask`` is float [B,1,H,W], 1 = blind area;
segmentation targets are int64 [B,H,W] class indices with ``ignore_index`` for pixels not trained.
The discriminator returns logits (the probability of "real" is their sigmoid).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def reconstruction_l1(predicted_image: Tensor, image: Tensor) -> Tensor:
    """L_rec = ||x̂ - x||_1, averaged over every pixel of the complete image (paper eq. for L_rec)."""
    return F.l1_loss(predicted_image.float(), image.float())


def discriminator_fake_target(blind_mask: Tensor, logits_hw: Sequence[int]) -> Tensor:
    """1 where a discriminator patch intersects the blind area (a "fake" patch), 0 where fully visible.

    Max-pooling the pixel mask onto the logit grid makes any patch touching the blind area fake
    (LaMa's ``mask_scale_mode="maxpool"``).
    """
    return F.adaptive_max_pool2d(blind_mask.float(), tuple(logits_hw))


def adversarial_generator_loss(fake_logits: Tensor) -> Tensor:
    """Non-saturating generator loss L_G = -E[log D(x̂)] = E[softplus(-D(x̂))] over all patches."""
    return F.softplus(-fake_logits.float()).mean()


def adversarial_discriminator_loss(real_logits: Tensor, fake_logits: Tensor, blind_mask: Tensor) -> Tensor:
    """Non-saturating discriminator loss with the blind area as the fake target (LaMa).

    Real images are real everywhere; on the prediction, patches that intersect the blind area are
    fake and the visible patches are real. (The paper's L_D writes the masks the other way round;
    its text — blind patches fake, visible parts real — and LaMa's code are what is implemented.)
    """
    fake_target = discriminator_fake_target(blind_mask, fake_logits.shape[-2:])
    real_logits, fake_logits = real_logits.float(), fake_logits.float()
    real_term = F.softplus(-real_logits).mean()
    fake_term = fake_target * F.softplus(fake_logits) + (1.0 - fake_target) * F.softplus(-fake_logits)
    return real_term + fake_term.mean()


def r1_penalty(real_logits: Tensor, real_images: Tensor) -> Tensor:
    """R1 gradient penalty E_x ||∇_x D(x)||² on real images (Mescheder et al. 2018), as in LaMa.

    ``real_images`` must have ``requires_grad=True`` and ``real_logits = D(real_images)``; the
    penalty keeps its graph so it can be minimised w.r.t. the discriminator's parameters.
    """
    (grad,) = torch.autograd.grad(real_logits.float().sum(), real_images, create_graph=True)
    return grad.float().pow(2).flatten(1).sum(1).mean()


def feature_matching_loss(fake_features: Sequence[Tensor], real_features: Sequence[Tensor]) -> Tensor:
    """Discriminator feature matching (pix2pixHD): mean over layers of the MSE to the real features."""
    if len(fake_features) != len(real_features) or not fake_features:
        raise ValueError("feature matching needs the same non-empty list of layers for fake and real")
    per_layer = [F.mse_loss(f.float(), r.detach().float()) for f, r in zip(fake_features, real_features, strict=True)]
    return torch.stack(per_layer).mean()


def hrf_perceptual_loss(feature_net: nn.Module, predicted_image: Tensor, image: Tensor) -> Tensor:
    """High-receptive-field perceptual loss L_hp = M(D(φ(x̂), φ(x))²) (LaMa's HRF-PL).

    φ is ``feature_net`` (dilated convolutions, returning a list of feature maps); D is the
    element-wise squared difference; M is the two-stage mean: mean within each layer, then the mean
    over layers. The target's features carry no gradient.
    """
    predicted_features = feature_net(predicted_image)
    with torch.no_grad():
        target_features = feature_net(image)
    per_layer = [F.mse_loss(p.float(), t.float()) for p, t in zip(predicted_features, target_features, strict=True)]
    return torch.stack(per_layer).mean()


def segmentation_cross_entropy(logits: Tensor, target: Tensor, ignore_index: int = 255) -> Tensor:
    """Pixel-wise cross-entropy; pixels equal to ``ignore_index`` do not count (0 if none are left)."""
    if bool((target == ignore_index).all()):
        return logits.sum() * 0.0  # keeps the graph; F.cross_entropy would return NaN
    return F.cross_entropy(logits.float(), target, ignore_index=ignore_index)


def lovasz_jaccard_gradient(foreground_sorted: Tensor) -> Tensor:
    """Per-position increments of the Jaccard loss along a sorted error order (Berman et al. 2018, Alg. 1).

    ``foreground_sorted`` is [P, C] (1 where the pixel belongs to the class), rows sorted by
    decreasing error per class; entry i is Δ_J({π_1..π_i}) - Δ_J({π_1..π_{i-1}}).
    """
    total = foreground_sorted.sum(0, keepdim=True)
    intersection = total - foreground_sorted.cumsum(0)
    union = total + (1.0 - foreground_sorted).cumsum(0)
    jaccard = 1.0 - intersection / union
    return torch.cat([jaccard[:1], jaccard[1:] - jaccard[:-1]], dim=0)


def lovasz_softmax(logits: Tensor, target: Tensor, ignore_index: int = 255) -> Tensor:
    """Lovász-softmax loss (Berman et al. 2018): the Lovász extension of the Jaccard loss, per class.

    For class c the pixel errors are m_i = |[y_i = c] - p_i(c)| with p the softmax; sorting them
    decreasingly, the loss is Σ_i m_(i) g_i with g the Jaccard increments, averaged over the classes
    present in ``target`` (Berman's ``classes="present"``), all pixels of the batch pooled together.
    """
    num_classes = logits.shape[1]
    probabilities = logits.float().softmax(1).permute(0, 2, 3, 1).reshape(-1, num_classes)
    labels = target.reshape(-1)
    keep = labels != ignore_index
    probabilities, labels = probabilities[keep], labels[keep]
    if labels.numel() == 0:
        return logits.sum() * 0.0
    present = torch.bincount(labels, minlength=num_classes).nonzero().squeeze(1)
    foreground = (labels.unsqueeze(1) == present.unsqueeze(0)).to(probabilities.dtype)  # [P, present]
    errors = (foreground - probabilities[:, present]).abs()
    errors_sorted, order = errors.sort(dim=0, descending=True)
    foreground_sorted = foreground.gather(0, order)
    return (errors_sorted * lovasz_jaccard_gradient(foreground_sorted)).sum(0).mean()
