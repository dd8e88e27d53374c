"""The four colour-jitter ops on ``(H,W,3)`` float32 RGB arrays in [0, 1], as torchvision's.

Each op computes the formula of ``torchvision.transforms.v2.functional.adjust_*`` (for float
input) on a channels-last numpy array, so the uint8 ``(H,W,3)`` images the datasets read
need no layout copy: the two blends as one per-pixel affine map (``cv2.transform``), the hue
shift through OpenCV's float32 HSV conversion. Each op returns its result (in place where
the docstring says so: pass a working copy). On a Sintel frame pair this is ~8x faster than
torchvision's tensor kernels, whose hue op alone (``_rgb_to_hsv``/``_hsv_to_rgb`` with an
indexed gather) was ~85% of a training sample's augmentation time. The results equal
torchvision's up to float32 rounding (~1e-6;
``tests/test_transforms_colour_reference.py`` checks each op and the whole jitter against
torchvision on real Sintel and KITTI frames).

Formulas (torchvision, float images): ``grey = 0.2989 R + 0.587 G + 0.114 B``;
``blend(a, b, r) = clamp(r a + (1 - r) b, 0, 1)``; brightness ``clamp(f x, 0, 1)``; contrast
``blend(x, mean(grey(x)), f)`` with the mean over the whole array (the only op that depends
on more than one pixel); saturation ``blend(x, grey(x), f)`` per pixel; hue: RGB -> HSV, add
``shift`` (a fraction of the circle) to H modulo 1, HSV -> RGB, per pixel.
"""

from __future__ import annotations

import cv2
import numpy as np

#: torchvision's ``rgb_to_grayscale`` weights (ITU-R 601-2 luma as torchvision rounds them:
#: 0.2989, not OpenCV's 0.299)
LUMA = np.array([0.2989, 0.587, 0.114])


def grey(image: np.ndarray) -> np.ndarray:
    """Per-pixel luma ``(H,W)`` float32 of an ``(H,W,3)`` float32 RGB image."""
    return cv2.transform(image, LUMA[None].astype(np.float32)).reshape(image.shape[:2])


def _blend_map(image: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``clamp(matrix @ [r, g, b(, 1)], 0, 1)`` per pixel (``cv2.transform``, one pass); a
    new ``(H,W,3)`` float32 array. Both blends below are such per-pixel affine maps."""
    out = cv2.transform(image, matrix.astype(np.float32))
    return np.clip(out, 0.0, 1.0, out=out)


def adjust_brightness(image: np.ndarray, factor: float) -> np.ndarray:
    """``clamp(factor * image, 0, 1)``, in place; ``(H,W,3)`` float32."""
    np.multiply(image, np.float32(factor), out=image)
    return np.clip(image, 0.0, 1.0, out=image)


def adjust_contrast(image: np.ndarray, factor: float) -> np.ndarray:
    """``blend(image, mean luma of the whole image, factor)``; new ``(H,W,3)`` float32.

    The mean is summed in float64 (torchvision's float32 cascade sum differs by ~1e-8).
    """
    mean = grey(image).mean(dtype=np.float64)
    matrix = np.concatenate([factor * np.eye(3), np.full((3, 1), (1.0 - factor) * mean)], 1)
    return _blend_map(image, matrix)  # [factor * I | (1 - factor) * mean]


def adjust_saturation(image: np.ndarray, factor: float) -> np.ndarray:
    """``blend(image, its own per-pixel luma, factor)``; new ``(H,W,3)`` float32."""
    matrix = factor * np.eye(3) + (1.0 - factor) * np.ones((3, 1)) * LUMA[None]
    return _blend_map(image, matrix)  # factor * I + (1 - factor) * 1 luma^T


def adjust_hue(image: np.ndarray, shift: float) -> np.ndarray:
    """Rotate the hue by ``shift`` (fraction of the circle, in [-0.5, 0.5]), in place.

    OpenCV's float HSV has H in degrees [0, 360), S and V in [0, 1]; grey pixels (S = 0)
    keep their value, as in torchvision. Both conversions are pixel-wise and run in place
    (a fresh 3-channel float array per conversion costs more than the conversion itself).
    """
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV, dst=image)  # [H, W, (h deg, s, v)]
    hue = hsv[..., 0]
    hue += np.float32(360.0 * shift)  # now in [-180, 540)
    # back into [0, 360) (a masked add: np.mod on this strided plane is ~20x slower)
    if shift > 0:
        np.subtract(hue, np.float32(360.0), out=hue, where=hue >= 360.0)
    elif shift < 0:
        np.add(hue, np.float32(360.0), out=hue, where=hue < 0.0)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB, dst=hsv)


def to_float(image: np.ndarray) -> np.ndarray:
    """``(H,W,3)`` uint8 -> float32 in [0, 1] (divided by 255, as torchvision's ``.div(255)``)."""
    return np.divide(image, np.float32(255.0), dtype=np.float32)


def to_uint8(image: np.ndarray) -> np.ndarray:
    """float32 [0, 1] -> uint8, rounded half to even once (as ``torch.round``), clamped.

    Overwrites ``image`` (the jitter's own working array) on the way.
    """
    np.multiply(image, np.float32(255.0), out=image)
    np.rint(image, out=image)
    return np.clip(image, 0.0, 255.0, out=image).astype(np.uint8)
