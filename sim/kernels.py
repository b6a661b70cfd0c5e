"""The randomised world's work per frame and per step, compiled (numba): the lens's and the
sensor's effects on whole frames, and the hash that a step's noise is drawn from.

numpy and OpenCV pay a pass over memory, a filter's set-up or a call's overhead per operation,
frame and robot, which made these few operations most of a randomised robot-step; one compiled
loop over each 50x30 frame keeps it in the cache. The blur is OpenCV's GaussianBlur with
BORDER_REPLICATE (its kernels come from ``cv2.getGaussianKernel``), equal to the level in all but
a few values in a million, where OpenCV's vector code rounds otherwise. The module is
imported, and compiled on a machine's first use (then cached in ``__pycache__``), only where a
world draws these effects.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, error_model="numpy")
def apply_frame_effects(images, robots, falloff, vignettes, kernels, radii, noise_std, noise_starts, noise_bank):
    """In place on ``images`` (K, H, W, C) uint8, frame k robot ``robots[k]``'s: times its
    vignette's gain 1 - ``vignettes[robot]`` x ``falloff`` (H, W, C), blurred by its
    ``kernels[robot]`` (centred, of half-width ``radii[robot]``, 0 for none) along rows then
    columns, plus ``noise_std[k]`` times ``noise_bank[noise_starts[k]:]``, rounded to the
    nearest level in 0..255."""
    count, h, w, c = images.shape
    row = w * c
    centre = kernels.shape[1] // 2
    pad = centre * c  # each row, to be blurred along, sits between copies of its edge pixels
    light = np.empty((h, row), np.float32)
    across = np.empty((h, row), np.float32)
    blurred = np.empty((h, row), np.float32)
    padded = np.empty(row + 2 * pad, np.float32)
    middle = padded[pad : pad + row]
    for k in range(count):
        robot = robots[k]
        frame, strength = images[k].reshape(h, row), vignettes[robot]
        for y in range(h):
            out, pixels, dimming = light[y], frame[y], falloff[y].reshape(row)
            for j in range(row):
                out[j] = pixels[j] * (np.float32(1.0) - strength * dimming[j])
        radius, kernel = radii[robot], kernels[robot]
        result = light
        if radius > 0:
            w0 = kernel[centre]
            for y in range(h):  # along the rows first, as OpenCV does, so that the two round alike
                here = light[y]
                for j in range(row):
                    middle[j] = here[j]
                for d in range(1, radius + 1):
                    for ch in range(c):
                        padded[pad - d * c + ch] = here[ch]
                        padded[pad + row + (d - 1) * c + ch] = here[row - c + ch]
                out = across[y]
                for j in range(row):
                    out[j] = w0 * middle[j]
                for d in range(1, radius + 1):
                    wd, left, right = kernel[centre + d], padded[pad - d * c : pad - d * c + row], padded[pad + d * c : pad + d * c + row]
                    for j in range(row):
                        out[j] += wd * (left[j] + right[j])
            for y in range(h):  # then down the columns
                out, here = blurred[y], across[y]
                for j in range(row):
                    out[j] = w0 * here[j]
                for d in range(1, radius + 1):
                    wd, above, below = kernel[centre + d], across[max(y - d, 0)], across[min(y + d, h - 1)]
                    for j in range(row):
                        out[j] += wd * (above[j] + below[j])
            result = blurred
        std, start = np.float32(noise_std[k]), noise_starts[k]
        for y in range(h):
            values, pixels, noise = result[y], frame[y], noise_bank[start + y * row : start + (y + 1) * row]
            for j in range(row):
                v = values[j] + std * noise[j]
                v = min(max(v, np.float32(0.0)), np.float32(255.0))
                pixels[j] = np.uint8(v + np.float32(0.5))


@njit(cache=True, nogil=True)
def hashed_uniforms(keys, steps, stream, streams, count):
    """(len(keys), count) uniform draws in [0, 1): splitmix64 of key + counter x golden ratio,
    the counter numbering the step, the stream (of ``streams``) and the draw."""
    out = np.empty((len(keys), count), np.float64)
    for k in range(len(keys)):
        base = (np.uint64(steps[k]) * np.uint64(streams) + np.uint64(stream)) << np.uint64(16)
        for j in range(count):
            z = keys[k] + (base + np.uint64(j)) * np.uint64(0x9E3779B97F4A7C15)
            z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
            z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
            z = z ^ (z >> np.uint64(31))
            out[k, j] = np.float64(z >> np.uint64(11)) * 2.0**-53
    return out
