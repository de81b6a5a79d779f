"""The paper's two-branch edge detector (section II.A, equations 1-4).

One branch takes the zero crossings of a Laplacian of Gaussian as candidate edges; the
other estimates each candidate's contrast with a Gaussian first-derivative gradient
magnitude. Candidates whose contrast exceeds a threshold are the edge map E of eq. (4).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from shared.errors import BadImage

# OpenCV returns loosely typed arrays; float32 in practice.
FloatImage = npt.NDArray[Any]
BoolImage = npt.NDArray[np.bool_]

# Immerkaer's noise operator: a difference of two Laplacians that cancels smooth image
# structure, so what is left is mostly sensor noise. Its L2 norm is 6.
_NOISE_KERNEL = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], dtype=np.float32)


class EdgeParams(BaseModel):
    """Parameters of the edge detector.

    ``contrast_threshold`` is in gray levels per pixel (0-255 scale); ``None`` derives it
    from the image's noise level: ``noise_factor`` standard deviations of the gradient
    magnitude that noise alone would produce, but never below ``min_contrast``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    sigma: float = Field(1.5, gt=0.3, le=10.0, description="Gaussian scale sigma, pixels")
    contrast_threshold: float | None = Field(None, ge=0.0)
    noise_factor: float = Field(5.0, gt=0.0)
    min_contrast: float = Field(4.0, ge=0.0)


def to_gray(image: npt.NDArray[Any]) -> FloatImage:
    """A float32 gray image (0-255 scale) from a gray, BGR or BGRA array."""
    if image.ndim == 3 and image.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        image = cv2.cvtColor(image, code)
    if image.ndim != 2 or image.size == 0:
        raise BadImage(f"expected a gray or colour image, got an array of shape {image.shape}")
    gray = image.astype(np.float32)
    if image.dtype == np.uint16:
        gray /= 257.0
    return gray


def estimate_noise_sigma(gray: FloatImage) -> float:
    """Standard deviation of additive pixel noise, by a robust Immerkaer estimate.

    The median (not the mean) of the noise operator's response keeps strong edges from
    inflating the estimate.
    """
    if min(gray.shape) < 3:
        return 0.0
    response = cv2.filter2D(gray, cv2.CV_32F, _NOISE_KERNEL)[1:-1, 1:-1]
    return float(1.4826 * np.median(np.abs(response)) / 6.0)


@lru_cache(maxsize=32)
def _gradient_noise_gain(sigma: float) -> float:
    """How much the smoothed-gradient branch amplifies unit white noise (per axis)."""
    size = 2 * int(np.ceil(4 * sigma)) + 7
    impulse = np.zeros((size, size), np.float32)
    impulse[size // 2, size // 2] = 1.0
    gx = _gradient_x(cv2.GaussianBlur(impulse, (0, 0), sigma))
    return float(np.sqrt(np.sum(gx.astype(np.float64) ** 2)))


def _gradient_x(smoothed: FloatImage) -> FloatImage:
    # Sobel / 8 is a unit-gain central difference with cross smoothing: gray levels per px.
    return cv2.Sobel(smoothed, cv2.CV_32F, 1, 0, ksize=3) / 8.0


def _gradient_y(smoothed: FloatImage) -> FloatImage:
    return cv2.Sobel(smoothed, cv2.CV_32F, 0, 1, ksize=3) / 8.0


def auto_threshold(gray: FloatImage, params: EdgeParams) -> float:
    """The contrast threshold used when ``params.contrast_threshold`` is ``None``."""
    if params.contrast_threshold is not None:
        return params.contrast_threshold
    noise = estimate_noise_sigma(gray) * _gradient_noise_gain(params.sigma)
    return max(params.noise_factor * noise, params.min_contrast)


def zero_crossings(log_response: FloatImage) -> BoolImage:
    """Candidate edges: where the LoG response changes sign between 4-neighbours.

    Of each pair of opposite-sign neighbours, the one nearer the zero is marked, so
    every 4-connected path between regions of opposite sign meets a marked pixel.
    """
    out = np.zeros(log_response.shape, dtype=bool)
    a = np.abs(log_response)
    for axis in (0, 1):
        first = [slice(None), slice(None)]
        second = [slice(None), slice(None)]
        first[axis], second[axis] = slice(None, -1), slice(1, None)
        f, s = tuple(first), tuple(second)
        change = (log_response[f] * log_response[s]) < 0
        pick_first = change & (a[f] <= a[s])
        out[f] |= pick_first
        out[s] |= change & ~pick_first
    return out


def detect_edges(image: npt.NDArray[Any], params: EdgeParams | None = None) -> BoolImage:
    """The binary edge map E of eq. (4): True on obstacle boundary pixels.

    Branch one: zero crossings of the Laplacian of Gaussian (eq. 3). Branch two: the
    Gaussian first-derivative gradient magnitude (eqs. 1-2) as each candidate's contrast.
    """
    params = params or EdgeParams()
    gray = to_gray(image)
    smoothed = cv2.GaussianBlur(gray, (0, 0), params.sigma, borderType=cv2.BORDER_REPLICATE)
    log_response = cv2.Laplacian(smoothed, cv2.CV_32F, ksize=3, borderType=cv2.BORDER_REPLICATE)
    candidates = zero_crossings(log_response)
    contrast = cv2.magnitude(_gradient_x(smoothed), _gradient_y(smoothed))
    return candidates & (contrast > auto_threshold(gray, params))
