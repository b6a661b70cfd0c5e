"""How closely `dqnbot fit-world` finds a camera's mount, and how long it takes.

Frames of a known world (another robot's colours, a textured floor, its camera 1.5 cm lower,
pitched 3.5 deg less, yawed 2, rolled 1.5, a 64 deg lens instead of 70), blurred and noisy,
from places on the figure-8; the fit starts from the paper's mount. The poses it is given are
exact, or off by gaussian errors as a tape measure leaves them. Prints one JSON line: per
case, the median and largest error of each fitted value over the trials, and the seconds a fit takes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from machine import describe  # noqa: E402

WORLD = {
    "appearance": {"floor_rgb": [120, 100, 80], "line_rgb": [235, 225, 180], "wall_rgb": [40, 40, 45], "texture": 8.0},
    "cameras": [{"height_m": 0.185, "pitch_deg": 26.5, "yaw_deg": 2.0, "roll_deg": 1.5, "hfov_deg": 64.0, "capture_width": 320, "capture_height": 192}],
}
PLACES = (0, 120, 240, 360, 480, 600)  # centre-line points, facing along the road


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trials", type=int, default=4, help="pose errors drawn per case (default 4)")
    parser.add_argument("--position-error-m", type=float, default=0.02, help="standard deviation of a measured position (default 0.02)")
    parser.add_argument("--heading-error-deg", type=float, default=2.0, help="standard deviation of a measured heading (default 2)")
    args = parser.parse_args()

    from robot_bridge.tomlconfig import from_dict
    from sim.config import SimConfig
    from sim.fitting import centre_line_poses, fit_world, simulated_frames

    world = from_dict(SimConfig, WORLD)
    start = from_dict(SimConfig, {"cameras": [{"capture_width": 320, "capture_height": 192}]})
    truth = {k: v for k, v in WORLD["cameras"][0].items() if k in ("height_m", "pitch_deg", "yaw_deg", "roll_deg", "hfov_deg")}
    poses = centre_line_poses(world, PLACES)
    frames = simulated_frames(world, poses)
    rng = np.random.default_rng(0)
    cases = []
    for frames_used in (3, 6):
        for noisy in (False, True):
            errors, seconds = {k: [] for k in truth}, []
            for _ in range(args.trials if noisy else 1):
                given = poses[:frames_used].copy()
                if noisy:
                    given[:, :2] += rng.normal(0.0, args.position_error_m, (frames_used, 2))
                    given[:, 2] += np.radians(rng.normal(0.0, args.heading_error_deg, frames_used))
                started = time.perf_counter()
                fit = fit_world(start, frames[:frames_used], given)
                seconds.append(time.perf_counter() - started)
                for k, value in truth.items():
                    errors[k].append(abs(fit.mount[k] - value) * (100 if k == "height_m" else 1))
            cases.append({
                "frames": frames_used,
                "pose_errors": f"{100 * args.position_error_m:g} cm, {args.heading_error_deg:g} deg" if noisy else "none",
                "trials": len(seconds),
                **{f"{k.replace('_m', '_cm')}_error_median_max": [round(float(np.median(e)), 2), round(max(e), 2)] for k, e in errors.items()},
                "seconds_median": round(float(np.median(seconds)), 1),
            })  # fmt: skip
    print(json.dumps({"bench": "fit_world", **describe(), "cases": cases}))


if __name__ == "__main__":
    main()
