"""A streaming loop as a robot runs one: detections arrive at 2.5 Hz in the robot's own moving
frame, pedestrians come and go, a track is lost for a while, and at every tick everyone
visible gets 20 forecast tracks (issue 54; docs/guide.md, "Predicting").

    python examples/stream.py                      # 75 ticks (30 s) of zara1's test file
    python examples/stream.py --weights kagt:zara1 --ticks 20

The detections are the rows of an ETH/UCY file (zara1 test, the shipped data), shifted into
the frame of a robot driving along x at 0.5 m/s; one pedestrian's detections are dropped for
six ticks (an occlusion). The loop keeps the last 8 positions of each id (NaN where it was
not seen), converts them to the world frame with the robot's pose, and calls
``Predictor.predict`` with the ids (each pedestrian keeps its random stream), a new key per
tick and a radius (far groups are scenes of their own). It prints one line per tick and at
the end whether every pedestrian seen at 2 or more ticks in a row up to now got a forecast.
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

import jax
import numpy as np

from kagt_jax import Predictor
from kagt_jax.data import read_trajectory_file, resolve_data_root

OBS = 8


def robot_pose(tick: int) -> np.ndarray:
    """The robot's position in the world at ``tick`` (0.4 s a tick, 0.5 m/s along x)."""
    return np.array([0.2 * tick, 0.0])


def detections(rows, frames, tick: int, occluded: float) -> dict:
    """``{id: position in the robot's frame}`` seen at ``tick`` (the occluded id hidden for
    ticks 10-15)."""
    at = rows[rows[:, 0] == frames[tick]]
    out = {int(p): np.array([x, y]) - robot_pose(tick) for _, p, x, y in at}
    if 10 <= tick < 16:
        out.pop(int(occluded), None)
    return out


def main(argv=None) -> int:
    a = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)
    a.add_argument("--weights", default="kagt_plus:zara1")
    a.add_argument("--ticks", type=int, default=75)
    a.add_argument("--radius", type=float, default=15.0)
    args = a.parse_args(argv)
    rows = read_trajectory_file(resolve_data_root() / "zara1" / "test" / "crowds_zara01.txt")
    frames = np.unique(rows[:, 0])[200:]  # a busy stretch of the file
    occluded = rows[rows[:, 0] == frames[10], 1][0]
    pred = Predictor.from_spec(args.weights)
    pred.warmup(32)
    history: dict[int, list] = defaultdict(list)  # id -> [(tick, world position)]
    key = jax.random.key(0)
    missed = total = 0
    for tick in range(min(args.ticks, len(frames))):
        seen = detections(rows, frames, tick, occluded)
        for pid, rel in seen.items():  # to the world frame with the robot's pose
            history[pid].append((tick, rel + robot_pose(tick)))
        ids = sorted(seen)
        obs = np.full((len(ids), OBS, 2), np.nan)
        for j, pid in enumerate(ids):
            for t, pos in history[pid]:
                if tick - t < OBS:
                    obs[j, OBS - 1 - (tick - t)] = pos
        t0 = time.perf_counter()
        out = pred.predict(obs, samples=20, key=jax.random.fold_in(key, tick), ids=ids,
                           radius=args.radius) if ids else None
        ms = 1e3 * (time.perf_counter() - t0)
        if out is None:
            continue
        # the positions of each track since it was last out of sight (a track back from an
        # occlusion with one position has a hole and no forecast: histories' "gap")
        seen_now = np.isfinite(obs[..., 0])
        run = np.argmin(np.concatenate([seen_now[:, ::-1], np.zeros((len(ids), 1), bool)], 1), 1)
        forecast = np.isfinite(out.mean).all((1, 2))
        # what the robot plans with: the forecasts back in its own frame, [K, N, 12, 2]
        local = out.samples - robot_pose(tick)
        want = run >= 2
        missed += int((want & ~forecast).sum())
        total += int(want.sum())
        counts = {str(s): int((out.status == s).sum()) for s in np.unique(out.status)}
        ends = np.linalg.norm(local[:, forecast, -1], axis=-1)  # [K, forecast ones]
        near = f"{ends.min():.1f} m from the robot" if ends.size else "none yet"
        print(f"tick {tick:3d}: {len(ids):2d} visible, {int(forecast.sum()):2d} forecast "
              f"{counts}, {ms:5.1f} ms, nearest forecast end {near}")
    print(f"every pedestrian seen 2+ ticks in a row forecast: {missed == 0} ({total - missed} of "
          f"{total} pedestrian-ticks)")
    return 0 if missed == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
