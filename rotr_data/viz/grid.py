"""The grid of an event's raster channels (``rotr-data show --channels``): T rows (frames) x 20 columns
(channels), followed by two composed colour tiles per frame: D (channels 14-16 as one RGB image) and R (17-19)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless and deterministic; must precede pyplot

import matplotlib.pyplot as plt
import numpy as np

from rotr_data.raster.spec import channel_table

PNG_METADATA = {"Software": None}
"""No matplotlib version in the PNG, so the same inputs give the same bytes across installs."""


def render_channel_grid(tensor: np.ndarray, out_path: Path, *, channel_names: list[str] | None = None,
                        frame_labels: list[str] | None = None, title: str = "", tile_px: int = 140) -> list[list[str]]:
    """Draw a ``(T, 20, H, W)`` tensor as T rows (frames, oldest first) x 20 columns (channels) of tiles.

    Row 0 of each tile is the top of the raster (+y up, as in ``rotr_data.raster.spec``), so tiles overlay the
    scene drawn by :func:`render_event` with ``align`` unchanged. State channels (0-13) use a diverging map
    symmetric about 0 with one scale per channel across frames; the RGB channels (14-19) use grey on [0, 1].
    Each tile's title is ``"<index> <name>"`` and its value range. Two more tiles per row compose channels
    14-16 (D) and 17-19 (R) as RGB images, as the paper shows them. Returns the channel tile titles, shape (T, 20).
    """
    x = np.asarray(tensor, dtype=np.float32)
    if x.ndim != 4 or x.shape[1] != 20:
        raise ValueError(f"expected a (T, 20, H, W) tensor, got shape {x.shape}")
    t_n = x.shape[0]
    names = channel_names or [c.name for c in channel_table()]  # the spec's names (no manifest given)
    if len(names) != 20:
        raise ValueError(f"expected 20 channel names, got {len(names)}")
    labels = frame_labels or [f"frame {i}" for i in range(t_n)]
    dpi = 100
    tile_in = tile_px / dpi
    n_cols = 20 + 2  # the 20 channels, then D and R composed as RGB
    fig = plt.figure(figsize=(n_cols * tile_in + 0.9, t_n * (tile_in + 0.32) + 0.8), dpi=dpi)
    gs = fig.add_gridspec(t_n, n_cols, left=0.6 / fig.get_figwidth(), right=0.995, bottom=0.01,
                          top=1 - 0.75 / fig.get_figheight(), wspace=0.04, hspace=0.32,
                          width_ratios=[1.0] * 20 + [1.0, 1.0])
    titles: list[list[str]] = []
    for t in range(t_n):
        row_titles = []
        for c in range(20):
            ax = fig.add_subplot(gs[t, c])
            img = x[t, c]
            finite = np.isfinite(x[:, c])
            if c < 14:
                vmax = float(np.abs(x[:, c][finite]).max()) if finite.any() else 0.0
                vmax = vmax or 1.0
                ax.imshow(img, cmap="RdBu_r", vmin=-vmax, vmax=vmax, interpolation="nearest")
                # State values sit on single centre pixels: ring the non-zero ones so they can be found at
                # a glance (the pixels themselves are drawn unchanged).
                rr, cc = np.nonzero(np.nan_to_num(img))
                if 0 < len(rr) <= 200:
                    ax.scatter(cc, rr, s=40, facecolors="none", edgecolors="#222222", linewidths=0.6)
                    ax.set_xlim(-0.5, img.shape[1] - 0.5)
                    ax.set_ylim(img.shape[0] - 0.5, -0.5)
                rng = f"±{vmax:.3g}  nz {len(rr)}"
            else:
                ax.imshow(img, cmap="gray", vmin=0.0, vmax=1.0, interpolation="nearest")
                rng = f"max {float(np.nanmax(img)) if np.isfinite(img).any() else 0:.2f}"
            name = f"{c} {names[c]}"
            ax.set_title(f"{name}\n{rng}", fontsize=5.5, pad=1.5)
            ax.set_xticks([])
            ax.set_yticks([])
            if c == 0:
                ax.set_ylabel(labels[t], fontsize=6.5)
            row_titles.append(name)
        for k, (lo, label) in enumerate(((14, "D = 14-16 as RGB"), (17, "R = 17-19 as RGB"))):
            ax = fig.add_subplot(gs[t, 20 + k])
            rgb = np.clip(np.nan_to_num(x[t, lo:lo + 3]).transpose(1, 2, 0), 0.0, 1.0)
            ax.imshow(rgb, interpolation="nearest")
            ax.set_title(label, fontsize=5.5, pad=1.5, fontweight="bold")
            ax.set_xticks([])
            ax.set_yticks([])
            for sp in ax.spines.values():
                sp.set_edgecolor("#444444")
                sp.set_linewidth(1.2)
        titles.append(row_titles)
    if title:
        fig.suptitle(title, fontsize=10, y=1 - 0.2 / fig.get_figheight())
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=dpi, metadata=PNG_METADATA)
    plt.close(fig)
    return titles


def frame_labels(n_frames: int, history_s: float = 2.5) -> list[str]:
    """Row labels of the channel grid: frame offsets from t0 (s), oldest first."""
    if n_frames == 1:
        return ["t0"]
    step = history_s / (n_frames - 1)
    return [f"t0{-(n_frames - 1 - i) * step:+.1f} s" if i < n_frames - 1 else "t0" for i in range(n_frames)]
