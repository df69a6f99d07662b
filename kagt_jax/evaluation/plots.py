"""Pictures of predictions (matplotlib, an optional extra: ``pip install -e ".[plots]"``).

``plot_moment`` draws one scene moment in the style of the paper's Figure 3: the observed
tracks, the ground truth where known, and the sampled futures as a density, one density
per pedestrian (each normalised to its own peak, so a spread-out pedestrian stays visible).
Headless: the Agg backend, files only.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from kagt_jax.evaluation.predict import Predictor


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise ImportError("plots need matplotlib: pip install -e \".[plots]\" (or pip install "
                          "matplotlib)") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _density(points: np.ndarray, extent, bins: int, blur: float) -> np.ndarray:
    """A blurred 2-D histogram ``[ny, bins]`` (row = y, square cells) of ``points [P, 2]``,
    peak 1."""
    (x0, x1), (y0, y1) = extent
    ny = max(8, int(round(bins * (y1 - y0) / (x1 - x0))))  # square cells
    h, _, _ = np.histogram2d(points[:, 1], points[:, 0], bins=(ny, bins),
                             range=[[y0, y1], [x0, x1]])
    r = max(1, int(3 * blur))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / blur) ** 2)
    k /= k.sum()
    h = np.apply_along_axis(lambda v: np.convolve(v, k, mode="same"), 0, h)
    h = np.apply_along_axis(lambda v: np.convolve(v, k, mode="same"), 1, h)
    return h / h.max() if h.max() > 0 else h


def scene_extent(observed, samples, ground_truth=None):
    """``((x0, x1), (y0, y1))`` holding every observed and true point and 98% of samples."""
    obs = np.asarray(observed, np.float64)
    known = [obs.reshape(-1, 2)]  # always inside the picture; far outlying samples need not be
    gt = None if ground_truth is None else np.asarray(ground_truth, np.float64)
    if gt is not None and np.isfinite(gt).any():
        known.append(gt[np.isfinite(gt).all(-1)])
    known = np.concatenate(known)
    flat = np.asarray(samples, np.float64).reshape(-1, 2)
    lo = np.minimum(known.min(0), np.percentile(flat, 1, axis=0))
    hi = np.maximum(known.max(0), np.percentile(flat, 99, axis=0))
    c, half = (lo + hi) / 2, np.maximum((hi - lo) / 2 * 1.1, 1.0)
    return ((c[0] - half[0], c[0] + half[0]), (c[1] - half[1], c[1] + half[1]))


def draw_moment(ax, observed, samples, ground_truth=None, title: str | None = None,
                extent=None, bins: int = 200, blur: float = 3.0, legend: bool = True):
    """Draw one scene moment into a matplotlib axis (see ``plot_moment``)."""
    import matplotlib.pyplot as plt

    obs = np.asarray(observed, np.float64)
    smp = np.asarray(samples, np.float64)
    gt = None if ground_truth is None else np.asarray(ground_truth, np.float64)
    extent = extent or scene_extent(obs, smp, gt)
    cmap = plt.get_cmap("tab10")
    for j in range(obs.shape[0]):
        col = cmap(j % 10)
        d = _density(smp[:, j].reshape(-1, 2), extent, bins, blur)
        rgba = np.zeros(d.shape + (4,))
        rgba[..., :3] = col[:3]
        rgba[..., 3] = 0.75 * d ** 0.6
        ax.imshow(rgba, origin="lower", extent=(*extent[0], *extent[1]), interpolation="bilinear",
                  zorder=1)
        ax.plot(obs[j, :, 0], obs[j, :, 1], "-o", color=col, ms=2.5, lw=1.6, zorder=3)
        ax.plot(obs[j, -1, 0], obs[j, -1, 1], "o", color=col, ms=6, mec="black", mew=0.8,
                zorder=5)
        if gt is not None and np.isfinite(gt[j]).all():
            g = np.concatenate([obs[j, -1:], gt[j]])
            ax.plot(g[:, 0], g[:, 1], "--", color="black", lw=1.1, zorder=4)
    ax.set_xlim(*extent[0])
    ax.set_ylim(*extent[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if legend:
        ax.plot([], [], "-o", color="gray", ms=2.5, label="observed")
        if gt is not None and np.isfinite(gt).any():
            ax.plot([], [], "--", color="black", label="ground truth")
        ax.fill_between([], [], color="gray", alpha=0.5,
                        label=f"{smp.shape[0]} samples (density)")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=3, fontsize=8,
                  frameon=False)
    if title:
        ax.set_title(title, fontsize=9)


def plot_moment(path: str | os.PathLike, observed, samples, ground_truth=None,
                title: str | None = None, bins: int = 200, blur: float = 3.0) -> Path:
    """Save a PNG of one scene moment.

    ``observed [N, 8, 2]``, ``samples [K, N, 12, 2]`` (metres), ``ground_truth
    [N, 12, 2]`` or None (NaN rows: unknown). Returns the path written.
    """
    plt = _pyplot()
    extent = scene_extent(observed, samples, ground_truth)
    half = np.array([extent[0][1] - extent[0][0], extent[1][1] - extent[1][0]]) / 2
    aspect = float(np.clip(half[1] / half[0], 0.25, 1.6))
    fig, ax = plt.subplots(figsize=(7, 1.9 + 6.0 * aspect), dpi=110)
    draw_moment(ax, observed, samples, ground_truth, title, extent, bins, blur)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_windows(predictor, split, windows, out_dir, samples: int = 20, key=None,
                 prefix: str = "") -> list[Path]:
    """Plot test windows ``windows`` (indices into ``split``) of one model: the observed 8
    frames, the 12 true future frames and the samples, one PNG per window, sampled as the
    evaluation samples them (the same key gives the same futures as ``bin/eval.py``)."""
    import jax

    key = jax.random.PRNGKey(0) if key is None else key
    out = []
    for w in windows:
        pos = split.world(w).transpose(1, 0, 2)  # [N, T, 2] where the file puts them
        obs_len = predictor.obs_len
        pred = predictor.predict(pos[:, :obs_len], samples, key, window_id=int(w))
        name = f"{prefix}{split.name.replace('/', '-')}-w{int(w):04d}.png"
        title = (f"{predictor.name} on {split.name}, window {int(w)} "
                 f"({split.files[split.file_index[w]]}, frame index {split.start_frame[w]})")
        out.append(plot_moment(Path(out_dir) / name, pos[:, :obs_len], pred.samples,
                               pos[:, obs_len:], title))
    return out


def plot_models(sources, splits, out_dir, n_windows: int, samples: int, data_cfg,
                scene_key_of) -> list:
    """``bin/eval.py --plot-dir``: ``n_windows`` evenly spread test windows per scene of each
    model of ``sources`` (the baselines are not drawn), sampled with ``scene_key_of(scene)``
    as the evaluation draws them. Returns the files written."""
    written = []
    for name, source in sources.items():
        if not callable(source):  # the baselines are not models
            continue
        for scene, split in splits.items():
            got = source(scene)
            if got is None:
                continue
            model_cfg, variables = got
            pred = Predictor(model_cfg, variables, name=name, obs_len=data_cfg.obs_len,
                             pred_len=data_cfg.pred_len)
            k = min(n_windows, split.num_windows)
            windows = np.unique(np.linspace(0, split.num_windows - 1, k).round().astype(int))
            safe = name.replace(":", "-").replace("/", "-")
            written += plot_windows(pred, split, windows, out_dir, samples, scene_key_of(scene),
                                    prefix=f"{safe}-")
    return written
