"""The simulator's compiled loops (numba): a camera mount's rays and what the rays that rise see,
the lens's and the sensor's effects on whole frames, and the hash that a step's noise is drawn from.

numpy and OpenCV pay a pass over memory, a filter's set-up or a call's overhead per operation,
frame and robot, which made these few operations most of a randomised robot-step (a robot's own
camera mount is traced at each of its restarts); one compiled loop over each frame or mount
keeps it in the cache. The blur is OpenCV's GaussianBlur with BORDER_REPLICATE (its kernels
come from ``cv2.getGaussianKernel``), equal to the level in all but a few values in a million,
where OpenCV's vector code rounds otherwise. Every camera traces its rays here, so a process's
first camera imports numba; a machine's first use compiles each loop (then cached in
``__pycache__``).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(inline="always")
def _blur_along(out, source, start, span, step, kernel, centre, radius):
    """``out[:span]`` = ``source[start : start + span]`` blurred by the taps of ``kernel`` (centred,
    of half-width ``radius`` >= 1) between elements ``step`` apart: the centre's tap, then each
    pair of taps added in order (as a loop of ``+=`` would round), two pairs to a pass."""
    middle, w0 = source[start : start + span], kernel[centre]
    left, right, w1 = source[start - step : start - step + span], source[start + step : start + step + span], kernel[centre + 1]
    for q in range(span):
        out[q] = w0 * middle[q] + w1 * (left[q] + right[q])
    for d in range(2, radius + 1, 2):
        a = d * step
        left, right, wa = source[start - a : start - a + span], source[start + a : start + a + span], kernel[centre + d]
        if d == radius:
            for q in range(span):
                out[q] += wa * (left[q] + right[q])
        else:
            b = a + step
            far_left, far_right, wb = source[start - b : start - b + span], source[start + b : start + b + span], kernel[centre + d + 1]
            for q in range(span):
                out[q] = (out[q] + wa * (left[q] + right[q])) + wb * (far_left[q] + far_right[q])


@njit(cache=True, nogil=True, error_model="numpy")
def apply_frame_effects(images, robots, falloff, vignettes, kernels, radii, noise_std, noise_starts, noise_bank):
    """In place on ``images`` (K, H, W, C) uint8, frame k robot ``robots[k]``'s: times its
    vignette's gain 1 - ``vignettes[robot]`` x ``falloff`` (H, W, C), blurred by its
    ``kernels[robot]`` (centred, of half-width ``radii[robot]``, 0 for none) along rows then
    columns, plus ``noise_std[k]`` times ``noise_bank[noise_starts[k]:]``, rounded to the
    nearest level in 0..255."""
    count, h, w, c = images.shape
    row, n = w * c, h * w * c
    centre = kernels.shape[1] // 2
    widest = 0
    for k in range(count):
        widest = max(widest, radii[robots[k]])
    # Each pass is a few long loops over a whole frame, its rows one after another, each between
    # copies of its edge pixels as wide as the widest blur of the call; slices, never indices
    # computed per element (numba checks those for wrap-around, which stops its vector code).
    pad = widest * c
    stride = row + 2 * pad
    size = h * stride
    dimming = falloff.reshape(n)
    padded = np.zeros(size, np.float32)  # the vignetted frame (its pads start at zero: read, never kept, but finite)
    across = np.empty(size, np.float32)  # blurred along the rows
    across[:pad] = 0.0
    across[size - pad :] = 0.0
    blurred = np.empty(size, np.float32)  # and down the columns
    rows = 1 if pad == 0 else h  # without pads a frame is one long row
    length = n if pad == 0 else row
    for k in range(count):
        robot = robots[k]
        frame, strength, radius = images[k].reshape(n), vignettes[robot], radii[robot]
        for y in range(rows):
            out, pixels, dim = padded[y * stride + pad : y * stride + pad + length], frame[y * row : y * row + length], dimming[y * row : y * row + length]
            for j in range(length):
                out[j] = pixels[j] * (np.float32(1.0) - strength * dim[j])
        values = padded
        if radius > 0:
            kernel = kernels[robot]
            w0 = kernel[centre]
            for y in range(h):
                start = y * stride + pad
                for d in range(1, radius + 1):
                    for ch in range(c):
                        padded[start - d * c + ch] = padded[start + ch]
                        padded[start + row + (d - 1) * c + ch] = padded[start + row - c + ch]
            # along the rows first, as OpenCV does, so that the two round alike
            _blur_along(across[pad : size - pad], padded, pad, size - 2 * pad, c, kernel, centre, radius)
            # then down the columns; the rows within reach of the top or bottom edge repeat it
            top, bottom = min(radius, h), max(h - radius, min(radius, h))
            if bottom > top:
                _blur_along(blurred[top * stride : bottom * stride], across, top * stride, (bottom - top) * stride, stride, kernel, centre, radius)
            for y in range(h):
                if top <= y < bottom:
                    continue
                start = y * stride + pad
                out, middle = blurred[start : start + row], across[start : start + row]
                for j in range(row):
                    out[j] = w0 * middle[j]
                for d in range(1, radius + 1):
                    above, below = max(y - d, 0) * stride + pad, min(y + d, h - 1) * stride + pad
                    wd, up, down = kernel[centre + d], across[above : above + row], across[below : below + row]
                    for j in range(row):
                        out[j] += wd * (up[j] + down[j])
            values = blurred
        std, start = np.float32(noise_std[k]), noise_starts[k]
        for y in range(rows):
            pixels, noise, v_row = frame[y * row : y * row + length], noise_bank[start + y * row : start + y * row + length], values[y * stride + pad : y * stride + pad + length]
            for j in range(length):
                v = v_row[j] + std * noise[j]
                v = min(max(v, np.float32(0.0)), np.float32(255.0))
                pixels[j] = np.uint8(v + np.float32(0.5))


@njit(inline="always")
def _hashed_uniform(key, base, j):
    """Draw j of the counter block ``base``: splitmix64 of key + counter x golden ratio, in [0, 1)."""
    z = key + (base + np.uint64(j)) * np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return np.float64(z >> np.uint64(11)) * 2.0**-53


@njit(inline="always")
def _counter_block(step, stream, streams):
    """The first counter of a step's draws for one stream: 65,536 draws to each."""
    return (np.uint64(step) * np.uint64(streams) + np.uint64(stream)) << np.uint64(16)


@njit(cache=True, nogil=True)
def hashed_uniforms(keys, steps, stream, streams, count):
    """(len(keys), count) uniform draws in [0, 1): for each key its step's draws 0..count-1 of
    ``stream`` (of ``streams``)."""
    out = np.empty((len(keys), count), np.float64)
    for k in range(len(keys)):
        base = _counter_block(steps[k], stream, streams)
        for j in range(count):
            out[k, j] = _hashed_uniform(keys[k], base, j)
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def add_range_noise(ranges, robots, keys, steps, stream, streams, noise_m, dropout, min_m, max_m):
    """In place on ``ranges`` (K, n) metres, row k robot ``robots[k]``'s, with its key and step's
    draws of ``stream`` (those ``hashed_uniforms`` gives): reading j plus ``noise_m[robot]`` times
    a standard normal draw (Box-Muller of draws j and n + j), no nearer than ``min_m`` (inf stays
    inf), and inf where draw 2n + j falls under ``dropout[robot]`` or the reading is past ``max_m``."""
    count, n = ranges.shape
    for k in range(count):
        robot = robots[k]
        key, base, noise, drop = keys[robot], _counter_block(steps[robot], stream, streams), noise_m[robot], dropout[robot]
        for j in range(n):
            u1, u2, u3 = _hashed_uniform(key, base, j), _hashed_uniform(key, base, n + j), _hashed_uniform(key, base, 2 * n + j)
            normal = np.sqrt(-2.0 * np.log1p(-u1)) * np.cos(2.0 * np.pi * u2)
            reading = max(ranges[k, j] + noise * normal, min_m)
            ranges[k, j] = np.inf if u3 < drop or reading > max_m else reading


@njit(cache=True, nogil=True, error_model="numpy")
def camera_geometry(uu, vv, forward, left, up, cam_x, cam_h, body_height, body_radius, floor_local, floor_rho, is_body, rising, rising_slope):
    """A camera mount's rays, into the arrays of one Geometry (sim.camera): ``uu`` and ``vv``,
    arrays that broadcast to (2H, W) (a pinhole's are one row and one column), each sample's
    normalised image coordinates (right and down; the half-way rows and the pixel centres,
    bottom row first), ``forward``, ``left`` and ``up`` the camera's axes in the robot's frame,
    the camera ``cam_x`` forward of the robot's centre and ``cam_h`` high. Returns whether any
    ray rises."""
    samples, w = max(uu.shape[0], vv.shape[0]), max(uu.shape[1], vv.shape[1])
    u_row, u_col, v_row, v_col = uu.shape[0] > 1, uu.shape[1] > 1, vv.shape[0] > 1, vv.shape[1] > 1
    any_rising = False
    for j in range(w):
        floor_local[j, samples, 0] = 1e6  # past the last sample: far off the map, so wall
        floor_local[j, samples, 1] = 1e6
        floor_rho[j, samples] = np.inf
        for r in range(samples):
            u, v = uu[r * u_row, j * u_col], vv[r * v_row, j * v_col]
            dx = forward[0] - u * left[0] - v * up[0]
            dy = forward[1] - u * left[1] - v * up[1]
            dz = forward[2] - u * left[2] - v * up[2]
            descending = dz < -1e-9
            depth = max(-dz, 1e-9)
            t_floor = cam_h / depth if descending else 0.0
            horizontal = np.sqrt(dx * dx + dy * dy)
            floor_local[j, r, 0] = (cam_x + t_floor * dx) * (1.0 if descending else 0.0)
            floor_local[j, r, 1] = t_floor * dy
            floor_rho[j, r] = t_floor * horizontal if descending else np.inf
            if r % 2 == 1:  # a pixel centre: row (samples - 1 - r) / 2 of the image, top first
                y = (samples - 1 - r) // 2
                rising[y, j] = not descending
                rising_slope[y, j] = dz / horizontal
                any_rising |= not descending
                body = False
                if descending and cam_h > body_height:  # where the ray crosses the body's top: inside its outline?
                    t_body = (cam_h - body_height) / depth
                    body_x, body_y = cam_x + t_body * dx, t_body * dy
                    body = body_x * body_x + body_y * body_y <= body_radius * body_radius
                is_body[y, j] = body
    return any_rising


@njit(cache=True, nogil=True)
def paint_over_the_horizon(classes, blocked, mounts, any_rising, rising, floor_rho, rising_slope, wall_top, sky, wall):
    """In place on ``classes`` (K, H, W), image k's, seen through mount ``mounts[k]`` of the rays'
    fields stacked one per mount (Geometry's): a ray that never meets the floor sees ``sky`` if it
    clears the walls' top above the nearest wall sample of its column (``blocked`` (K, W, S)),
    else ``wall``."""
    count, h, w = classes.shape
    for k in range(count):
        m = mounts[k]
        if not any_rising[m]:
            continue
        for x in range(w):
            nearest = np.inf
            for s in range(blocked.shape[2]):
                if blocked[k, x, s]:
                    nearest = min(nearest, floor_rho[m, x, s])
            for y in range(h):
                if rising[m, y, x]:
                    classes[k, y, x] = wall if nearest * rising_slope[m, y, x] < wall_top[m] else sky
