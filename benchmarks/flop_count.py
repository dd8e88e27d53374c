"""Analytic FLOP counts of the benchmarked kernels (one multiply-add = 2 FLOPs).

Only matrix products are counted (they are >98% of a ViT's work at these sizes); layer norms,
softmax, GELU, residual adds and the position-embedding resampling are left out, which is the
usual convention of MFU figures (PaLM, appendix B).

Encoder on an image pair of ``H x W`` at patch ``p``, width ``C``, ``L`` blocks, MLP ratio
``r``, grid ``h = H/p``, ``w = W/p`` and ``N = 2*h*w`` tokens (both frames attend jointly)::

    patch embed   2 * (2*h*w) * (3*p^2) * C           the 3 x p x p conv as a matmul, 2 frames
    per block     qkv   2 * N * C * 3C
                  proj  2 * N * C * C
                  mlp   2 * N * C * rC  +  2 * N * rC * C
                  attn  2 * N * N * C   (Q K^T, summed over heads)
                      + 2 * N * N * C   (softmax(.) V)
                  = (8 + 4r) * N * C^2 + 4 * N^2 * C
    forward       patch embed + L * per block
    backward      2 * L * per block + patch embed
                  (every block matmul: a gradient of its input and one of its weight; the patch
                  embedding only the weight's, since no gradient flows into the pixels), i.e.
                  2 * forward less the patch embedding's input gradient (0.1% at ViT-L)
"""

from __future__ import annotations

__all__ = ["matmul_flops", "vit_encoder_flops"]


def matmul_flops(m: int, k: int, n: int) -> int:
    """FLOPs of an ``(m, k) @ (k, n)`` product: ``2*m*k*n``."""
    return 2 * m * k * n


def vit_encoder_flops(
    height: int,
    width: int,
    *,
    embed_dim: int,
    depth: int,
    patch_size: int = 16,
    mlp_ratio: float = 4.0,
    batch: int = 1,
) -> dict[str, int]:
    """Matmul FLOPs of one two-frame encoder pass (see the module docstring).

    Args:
        height, width: image size in pixels, multiples of ``patch_size``.
        embed_dim, depth, patch_size, mlp_ratio: the ViT's size.
        batch: pairs per call.

    Returns:
        ``patch_embed``, ``per_block``, ``forward``, ``backward`` and ``forward_backward``,
        all in FLOPs for the whole batch.
    """
    if height % patch_size or width % patch_size:
        raise ValueError(
            f"vit_encoder_flops: image {height}x{width} is not a multiple of patch {patch_size}"
        )
    grid = (height // patch_size) * (width // patch_size)
    tokens = 2 * grid
    hidden = int(embed_dim * mlp_ratio)
    patch_embed = 2 * matmul_flops(grid, 3 * patch_size**2, embed_dim)
    per_block = (
        matmul_flops(tokens, embed_dim, 3 * embed_dim)  # qkv
        + matmul_flops(tokens, embed_dim, embed_dim)  # proj
        + matmul_flops(tokens, embed_dim, hidden)  # mlp fc1
        + matmul_flops(tokens, hidden, embed_dim)  # mlp fc2
        + 2 * matmul_flops(tokens, embed_dim, tokens)  # Q K^T and A V over all heads
    )
    forward = batch * (patch_embed + depth * per_block)
    backward = batch * (2 * depth * per_block + patch_embed)
    return {
        "patch_embed": batch * patch_embed,
        "per_block": batch * per_block,
        "forward": forward,
        "backward": backward,
        "forward_backward": forward + backward,
    }
