"""Predict the futures of the pedestrians of one file at one frame.

    python bin/predict.py --weights social-stgcnn:zara1 --file tracks.txt --frame 8400 \\
        --samples 20 --out pred.json --plot pred.png
    python bin/predict.py --run results/runs/hotel-base-a0-s1 --file tracks.txt --frame 8400
    python bin/predict.py --weights kagt:hotel --file scenes.ndjson --trajnet-out pred.ndjson
    python bin/predict.py --weights kagt_plus:zara1 --file tracks.txt --all-frames --out preds.csv

The pedestrians present in all 8 frame ids ending at --frame (with --min-seen 2, also those
seen at 2 or more of them up to --frame: newcomers, padded backwards) are predicted 12 frame
ids ahead (0.4 s apart for the shipped models); the others of those frames are named with
the reason they are left out. pred.json holds the frames, pedestrian ids,
observed positions, the samples [K][N][12][2], the mean trajectory, the per-step Gaussians of
the displacements (mu, sigma, rho) and the ground truth where the file has it (else null).

--all-frames predicts every frame of the file at which some pedestrian has 8 observed frame ids,
and --out (.csv or .ndjson) gets one row per frame, pedestrian, sample and future step
(frame, pedestrian, sample, step, x, y; sample -1 is the mean track) or one JSON line per frame.

A TrajNet++ file (.ndjson) with --trajnet-out: every scene is predicted (its last 8 observed
frames; kagt_jax.data.trajnet) and written as TrajNet++ prediction records (the scene, then
for each sample a track per pedestrian and future frame with prediction_number and scene_id).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from kagt_jax.commands.options import add_conversion, conversion


def _weights_help() -> str:
    """The ``--weights`` help, from the model registry."""
    from kagt_jax.pretrained import PRETRAINED

    named = ", ".join(f"{n}:SCENE" for n in PRETRAINED)
    return ("one model: social-stgcnn:SCENE (the released weights) or a model trained here, "
            f"{named} (SCENE: the ETH/UCY scene its run held out; zara1 for data of your own "
            "is a fair default)")


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--run", metavar="DIR", help="a training run or results/runs/<name> folder")
    g.add_argument("--weights", metavar="SPEC", help=_weights_help())
    p.add_argument("--weights-dir", default=None)
    p.add_argument("--file", required=True, help="a trajectory file (frame ped_id x y)")
    w = p.add_mutually_exclusive_group()
    w.add_argument("--frame", type=float, default=None,
                   help="the last observed frame id (a frame id of the file); one of --frame, "
                        "--all-frames or --trajnet-out is required")
    w.add_argument("--all-frames", action="store_true",
                   help="predict at every frame with 8 observed frame ids (needs --out .csv "
                        "or .ndjson)")
    p.add_argument("--trajnet-out", default=None, metavar="PATH",
                   help="with a TrajNet++ --file (.ndjson): predict every scene and write "
                        "TrajNet++ prediction records here")
    p.add_argument("--samples", type=int, default=20)
    p.add_argument("--min-seen", type=int, default=None, metavar="K",
                   help="keep pedestrians seen at K or more of the 8 observed frames "
                        "(default 8; 2 forecasts newcomers; Predictor.predict pads them)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar over the frames of --all-frames (shown on a terminal)")
    p.add_argument("--out", default=None, metavar="PATH", help="write the prediction as JSON")
    p.add_argument("--plot", default=None, metavar="PNG", help="draw it (needs matplotlib)")
    p.add_argument("--no-compile-cache", action="store_true")
    add_conversion(p)
    return p.parse_args(argv)


def main(argv=None) -> int:
    a = parse_args(argv)
    if a.samples < 1 or a.seed < 0:
        print(f"error: --samples must be >= 1 and --seed >= 0 (got {a.samples}, {a.seed})",
              file=sys.stderr)
        return 2
    if a.trajnet_out and not a.file.lower().endswith(".ndjson"):
        print("error: --trajnet-out needs a TrajNet++ --file (.ndjson)", file=sys.stderr)
        return 2
    if a.frame is None and not a.trajnet_out and not a.all_frames:
        print("error: give --frame (the last observed frame id), --all-frames, or "
              "--trajnet-out with a TrajNet++ .ndjson --file", file=sys.stderr)
        return 2
    if a.all_frames and not (a.out or "").lower().endswith((".csv", ".ndjson")):
        print("error: --all-frames writes --out as .csv or .ndjson (got "
              f"{a.out or 'no --out'})", file=sys.stderr)
        return 2
    if a.plot:  # before any work: the figure needs matplotlib
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            print("error: --plot needs matplotlib: pip install matplotlib (or the package's "
                  "'plots' extra)", file=sys.stderr)
            return 2
    from kagt_jax.runtime import configure

    configure(cache=not a.no_compile_cache)
    import jax
    import numpy as np

    from kagt_jax.errors import UserError
    from kagt_jax.evaluation.predict import Predictor, scene_moment

    if a.trajnet_out:
        from kagt_jax.data.trajnet import prediction_records

        try:
            pred = Predictor.from_spec(a.weights or a.run, a.weights_dir)
            key = jax.random.PRNGKey(a.seed)
            lines = prediction_records(
                a.file, lambda obs, k: pred.predict(obs, a.samples, key, window_id=k).samples,
                pred.obs_len, pred.pred_len, report=lambda m: print(m, file=sys.stderr))
        except (UserError, FileNotFoundError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        Path(a.trajnet_out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.trajnet_out).write_text("\n".join(lines) + "\n")
        n = sum(1 for x in lines if x.startswith('{"scene"'))
        print(f"{pred.name}: {n} scene(s) of {a.file}, {a.samples} samples -> {a.trajnet_out}")
        return 0
    try:
        rows = _rows(a)
    except (UserError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if a.all_frames:
        try:
            pred = Predictor.from_spec(a.weights or a.run, a.weights_dir)
        except (UserError, FileNotFoundError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        n = write_all_frames(pred, rows, a.file, a.out, a.samples, a.seed, a.min_seen,
                             a.quiet)
        print(f"{pred.name}: {n} frame(s) of {a.file}, {a.samples} samples -> {a.out}")
        return 0
    try:
        pred = Predictor.from_spec(a.weights or a.run, a.weights_dir)
        m = scene_moment(rows, a.frame, pred.obs_len, pred.pred_len, name=a.file,
                         min_seen=a.min_seen)
    except (UserError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for pid, why in m.dropped.items():
        print(f"note: pedestrian {pid:g} left out ({why})", file=sys.stderr)
    steps = np.unique(np.diff(m.obs_frames))
    if len(steps) > 1:
        print(f"warning: the observed frame ids {m.obs_frames[0]:g}..{m.obs_frames[-1]:g} are "
              f"not evenly spaced (steps {', '.join(f'{s:g}' for s in steps)})", file=sys.stderr)
    out = pred.predict(m.observed, a.samples, jax.random.PRNGKey(a.seed))
    for pid, st in zip(m.ids, out.status, strict=True):
        if st not in ("ok", "padded"):
            print(f"note: pedestrian {pid:g} not forecast ({st})", file=sys.stderr)
    known = np.isfinite(m.ground_truth).all(axis=(1, 2)) & np.isfinite(out.mean).all((1, 2))
    ade = None
    if known.any():
        err = np.linalg.norm(out.samples[:, known] - m.ground_truth[None, known], axis=-1)
        ade = {"ade": float(err.mean(-1).min(0).mean()), "fde": float(err[..., -1].min(0).mean()),
               "pedestrians": int(known.sum())}
    print(f"{pred.name}: {len(m.ids)} pedestrian(s) at frame {a.frame:g} of {a.file}, "
          f"{a.samples} samples" + (f"; best-of-{a.samples} ADE/FDE {ade['ade']:.3f}/"
                                    f"{ade['fde']:.3f} m over the {ade['pedestrians']} with "
                                    "ground truth" if ade else "; no ground truth in the file"))
    if a.out:
        r = lambda x: np.round(np.asarray(x, np.float64), 4).tolist()
        doc = {"model": pred.name, "file": str(a.file), "frame": a.frame,
               "observed_frames": r(m.obs_frames), "future_frames": r(m.future_frames),
               "pedestrians": r(m.ids), "observed": r(m.observed), "samples_k": a.samples,
               "seed": a.seed, **out.to_dict(),
               "ground_truth": [r(g) if k else None for g, k in zip(m.ground_truth, known,
                                                                    strict=True)],
               "best_of_k": ade,
               "dropped": {f"{k:g}": v for k, v in m.dropped.items()}}
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(_nulls(doc), allow_nan=False))
        print(f"wrote {a.out}")
    if a.plot:
        from kagt_jax.evaluation.plots import plot_moment

        try:
            plot_moment(a.plot, m.observed, out.samples, m.ground_truth,
                        f"{pred.name}: {Path(a.file).name}, frame {a.frame:g}")
        except ImportError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(f"wrote {a.plot}")
    return 0



def _rows(a):
    """The file's rows in metres at 0.4 s a step (``--homography``/``--scale``, ``--fps``/
    ``--frame-step``), with a warning when their speeds say the rate is likely not that."""
    from kagt_jax.config import DataConfig
    from kagt_jax.data import read_trajectory_file
    from kagt_jax.data.convert import convert_rows
    from kagt_jax.data.report import rate_hint, row_steps

    rows = convert_rows(read_trajectory_file(a.file), DataConfig(**conversion(a)), a.file)
    if a.fps is None and a.frame_step is None:
        hint = rate_hint(row_steps(rows), a.file)
        if hint:
            print(f"warning: {hint}", file=sys.stderr)
    return rows


def _nulls(x):
    """``x`` with every NaN float as None (JSON's null: a position not seen or a pedestrian
    not forecast)."""
    if isinstance(x, dict):
        return {k: _nulls(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_nulls(v) for v in x]
    return None if isinstance(x, float) and x != x else x


def write_all_frames(pred, rows, name, out, samples: int, seed: int,
                     min_seen: int | None = None, quiet: bool = False) -> int:
    """Predict at every frame of ``rows`` where some pedestrian has ``obs_len`` observed frame
    ids (``scene_moment``) and write ``out`` (.csv rows or .ndjson lines, see the module
    docstring); the noise of frame number ``i`` is the stream of window ``i``. Returns the
    number of frames predicted. A progress bar over the frames on a terminal (not ``quiet``)."""
    import jax
    import numpy as np

    from kagt_jax.commands.options import ProgressBar
    from kagt_jax.errors import UserError
    from kagt_jax.evaluation.predict import scene_moment

    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    frames = np.unique(rows[:, 0])
    # each frame's moment reads only its obs_len + pred_len frame ids, not the whole file
    lo = np.searchsorted(rows[:, 0], frames, side="left")
    hi = np.searchsorted(rows[:, 0], frames, side="right")
    span = pred.obs_len + pred.pred_len
    key = jax.random.PRNGKey(seed)
    csv = out.lower().endswith(".csv")
    lines = ["frame,pedestrian,sample,step,x,y"] if csv else []
    done = 0
    bar = ProgressBar(max(len(frames) - pred.obs_len + 1, 0), "predicting", quiet, unit="frame")
    for i in range(pred.obs_len - 1, len(frames)):
        bar.step(f"frame {frames[i]:g}")
        near = rows[lo[i - pred.obs_len + 1]: hi[min(i - pred.obs_len + span, len(frames) - 1)]]
        try:
            m = scene_moment(near, frames[i], pred.obs_len, pred.pred_len, name=name,
                             min_seen=min_seen)
        except UserError:  # nobody present in enough of the observed frames
            continue
        p = pred.predict(m.observed, samples, key, window_id=i)
        done += 1
        f = f"{frames[i]:g}"
        if not csv:
            lines.append(json.dumps(_nulls({"frame": frames[i], "pedestrians": m.ids.tolist(),
                                            "samples": np.round(p.samples, 4).tolist(),
                                            "mean": np.round(p.mean, 4).tolist(),
                                            "status": [str(x) for x in p.status]}),
                                    allow_nan=False))
            continue
        for j, pid in enumerate(m.ids):
            if not np.isfinite(p.mean[j]).all():  # not forecast (a gap, lost): no rows
                continue
            for k, track in [(-1, p.mean[j]), *enumerate(p.samples[:, j])]:
                lines.extend(f"{f},{pid:g},{k},{t + 1},{x:.4f},{y:.4f}"
                             for t, (x, y) in enumerate(track))
    bar.close()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text("\n".join(lines) + "\n")
    return done


def cli() -> int:
    """The ``kagt-predict`` entry point (and ``bin/predict.py``)."""
    from kagt_jax.cli import run_cli

    return run_cli(main)


if __name__ == "__main__":
    sys.exit(cli())
