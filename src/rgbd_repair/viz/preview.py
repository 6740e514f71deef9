"""Preview images: colour-mapped depth with a colour bar in metres, raw beside repaired, the
filled pixels tinted, and for super-resolution the low-resolution input beside the output."""

from __future__ import annotations

import cv2
import numpy as np

_FONT = cv2.FONT_HERSHEY_SIMPLEX


def depth_range(*depths: np.ndarray) -> tuple[float, float]:
    vals = np.concatenate([d[d > 0].ravel() for d in depths if (d > 0).any()] or [np.array([0.5, 5.0])])
    lo, hi = np.percentile(vals, [1, 99])
    return float(lo), float(max(hi, lo + 1e-3))


def colorize(depth: np.ndarray, vmin: float, vmax: float, cmap: int = cv2.COLORMAP_TURBO) -> np.ndarray:
    """HxW metres -> HxWx3 uint8 RGB; missing (0) pixels are black."""
    t = np.clip((depth - vmin) / max(vmax - vmin, 1e-9), 0, 1)
    img = cv2.applyColorMap((t * 255).astype(np.uint8), cmap)[:, :, ::-1].copy()
    img[depth <= 0] = 0
    return img


def colorbar(height: int, vmin: float, vmax: float, unit: str = "m", cmap: int = cv2.COLORMAP_TURBO) -> np.ndarray:
    """A vertical colour bar with five labelled ticks."""
    w = 70
    bar = np.zeros((height, w, 3), np.uint8) + 255
    ramp = np.linspace(1, 0, height - 20)[:, None]
    col = cv2.applyColorMap((ramp * 255).astype(np.uint8), cmap)[:, :, ::-1]
    bar[10 : height - 10, 4:20] = np.repeat(col, 16, axis=1)
    for i in range(5):
        f = i / 4
        y = int(10 + (1 - f) * (height - 21))
        cv2.putText(bar, f"{vmin + f * (vmax - vmin):.2f}", (22, y + 4), _FONT, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(bar, unit, (22, height - 1), _FONT, 0.35, (0, 0, 0), 1, cv2.LINE_AA)
    return bar


def _titled(img: np.ndarray, title: str) -> np.ndarray:
    out = np.full((img.shape[0] + 22, img.shape[1], 3), 255, np.uint8)
    out[22:] = img
    cv2.putText(out, title, (4, 16), _FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return out


def _fit_height(img: np.ndarray, h: int) -> np.ndarray:
    if img.shape[0] == h:
        return img
    w = int(round(img.shape[1] * h / img.shape[0]))
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_NEAREST)


def tint(img: np.ndarray, mask: np.ndarray, amount: float = 0.45) -> np.ndarray:
    """Blend the masked pixels towards white by ``amount``: the depth colour stays readable
    and a sparse mask (a grid of tiny holes) reads as a lighter texture, not as a web of lines."""
    out = img.copy()
    out[mask] = np.rint(img[mask] * (1 - amount) + 255 * amount).astype(np.uint8)
    return out


def depth_panel(rgb: np.ndarray | None, raw: np.ndarray, repaired: np.ndarray, filled: np.ndarray | None = None,
                raw_title: str = "raw depth", out_title: str = "repaired", error: np.ndarray | None = None) -> np.ndarray:
    """RGB | raw depth | repaired depth (filled pixels tinted) | colour bar, at the output's height,
    and with ``error`` (the expected absolute error of each fill, metres) a second row: the
    error map on a 0..20 cm scale with its colour bar. A smaller ``raw`` (super-resolution
    input) is shown enlarged by pixel repetition."""
    top = _depth_row(rgb, raw, repaired, filled, raw_title, out_title)
    if error is None:
        return top
    shown = np.where(error > 0, np.minimum(error, 0.2), np.nan)  # measured pixels carry no error: black
    row = error_panel([("expected error of each fill", shown)], 0.2)
    width = max(top.shape[1], row.shape[1])
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in (top, row)]
    return np.concatenate(rows, 0)


def _depth_row(rgb, raw, repaired, filled, raw_title: str, out_title: str) -> np.ndarray:
    vmin, vmax = depth_range(raw, repaired)
    h = repaired.shape[0]
    tiles = []
    if rgb is not None:
        tiles.append(_titled(_fit_height(rgb, h), "colour"))
    tiles.append(_titled(_fit_height(colorize(raw, vmin, vmax), h), raw_title))
    rep = colorize(repaired, vmin, vmax)
    if filled is not None and filled.any():
        rep = tint(rep, filled)
        out_title += " (filled: lighter)"
    tiles.append(_titled(rep, out_title))
    tiles.append(_titled(colorbar(h, vmin, vmax), ""))
    return np.concatenate(tiles, axis=1)


def error_panel(tiles: list[tuple[str, np.ndarray]], vmax: float) -> np.ndarray:
    """Absolute-error maps (metres) on one shared colour scale 0..vmax, with its colour bar."""
    h = tiles[0][1].shape[0]
    imgs = [_titled(colorize(np.where(np.isfinite(e), e, 0) + 1e-9 * (e == 0), 0.0, vmax, cv2.COLORMAP_INFERNO), t)
            for t, e in tiles]
    imgs.append(_titled(colorbar(h, 0.0, vmax, "m err", cv2.COLORMAP_INFERNO), ""))
    return np.concatenate(imgs, axis=1)
