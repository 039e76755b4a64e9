"""Pictures with scale, shared by `render`, `inspect --slices`, `evaluate` and `report`.

- annotated_frame: a rendered view (H, W) in DN beside a colour bar in DN (the recording's scale), with the
  box's outline and a caption (timestep, time, camera or angle); grey_frame: the bare image, pixel = DN.
- box_edges_px: the reconstruction box's 12 edges projected through an mrcal model (lens distortion kept);
  axis_triad_px and scale_bar: the world's x, y, z axes from the box's corner and a bar in metres at the box
  centre, drawn on annotated frames.
- slices_figure: orthogonal slices and maximum projections of a density (Z, Y, X) with metre axes, beside
  the simulator's truth where there is one.

Matplotlib only (Agg); every function returns arrays or figures, nothing global.
"""

from __future__ import annotations

import io

import numpy as np

from recon.errors import OptionError
from recon.geometry import Volume, project

DN_LABEL = "intensity (DN, the recording's scale)"
RHO_LABEL = "density rho (dimensionless; sigma_t * rho in 1/m)"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def check_cmap(name: str) -> str:
    """A matplotlib colour-map name ('grey' accepted for 'gray'); ValueError naming the choices otherwise."""
    from matplotlib import colormaps

    name = {"grey": "gray", "greys": "Greys"}.get(name, name)
    if name not in colormaps:
        raise OptionError(f"--cmap {name!r}: not a matplotlib colour map (e.g. inferno, magma, viridis, gray)")
    return name


def box_edges_px(model, volume: Volume, samples: int = 16) -> list[np.ndarray]:
    """The box's 12 edges as (samples, 2) pixel polylines through `model` (curved where the lens distorts)."""
    lo, hi = np.asarray(volume.lo, float), np.asarray(volume.hi, float)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    s = np.linspace(0, 1, samples)[:, None]
    edges = []
    for i in range(8):
        for j in range(i + 1, 8):
            if np.count_nonzero(corners[i] != corners[j]) == 1:  # differ along one axis: an edge
                edges.append(project(model, corners[i] + s * (corners[j] - corners[i])))
    return edges


def axis_triad_px(model, volume: Volume, frac: float = 0.3) -> dict[str, np.ndarray]:
    """'x', 'y', 'z' -> (2, 2) pixels: from the box's lower corner (x0, y0, z0) along that world axis, `frac`
    of the box's shortest side long, projected through `model`."""
    lo, hi = np.asarray(volume.lo, float), np.asarray(volume.hi, float)
    length = frac * float(np.min(hi - lo))
    return {a: project(model, np.array([lo, lo + length * np.eye(3)[i]])) for i, a in enumerate("xyz")}


def scale_bar(model, volume: Volume, width_px: float) -> tuple[float, float]:
    """(length m, length px) of a bar at the box centre, across the view: a 1-2-5 length near a fifth of
    `width_px` (the image's width)."""
    import mrcal

    centre = (np.asarray(volume.lo, float) + np.asarray(volume.hi, float)) / 2
    right = mrcal.R_from_r(model.extrinsics_rt_fromref()[:3])[0]  # the camera's x axis in the world frame
    step = 0.01 * float(np.min(np.asarray(volume.hi) - np.asarray(volume.lo)))
    p0, p1 = project(model, np.array([centre, centre + step * right]))
    px_per_m = float(np.linalg.norm(p1 - p0)) / step
    want = width_px / 5 / px_per_m
    exp = 10 ** np.floor(np.log10(want))
    length = max(m * exp for m in (1, 2, 5) if m * exp <= want)
    return float(length), float(length * px_per_m)


def _draw_view_scale(ax, model, volume: Volume, W: int, H: int) -> None:
    """The axis triad (x red, y green, z blue) and the scale bar (bottom left) onto an image's axes."""
    for (name, seg), colour in zip(axis_triad_px(model, volume).items(), ("#ef5350", "#66bb6a", "#42a5f5")):
        ax.annotate("", xy=seg[1], xytext=seg[0], arrowprops=dict(arrowstyle="->", color=colour, lw=1.2))
        ax.text(*seg[1], name, color=colour, fontsize=7, ha="center", va="center")
    metres, px = scale_bar(model, volume, W)
    x0, y0 = 6.0, H - 6.0
    ax.plot([x0, x0 + px], [y0, y0], color="white", lw=2, solid_capstyle="butt")
    ax.text(x0, y0 - 3, f"{metres:g} m", color="white", fontsize=7, ha="left", va="bottom")


def _figure_to_rgb(fig) -> np.ndarray:
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    _plt().close(fig)
    return rgb


def annotated_frame(
    image,
    vmax: float,
    cmap: str = "inferno",
    caption: str = "",
    edges=None,
    vmin: float = 0.0,
    label: str = DN_LABEL,
    view: tuple | None = None,
) -> np.ndarray:
    """(H, W) image in DN -> RGB uint8 frame: the image at its own pixel size, the box outline, a caption
    above and a colour bar (vmin..vmax DN) to the right. The frame is larger than the image.
    view: (mrcal model, Volume) of the image: the world's axes and a scale bar in metres drawn on it."""
    plt = _plt()
    H, W = image.shape[:2]
    dpi, top, right = 100, 34, 92
    fig = plt.figure(figsize=((W + right) / dpi, (H + top) / dpi), dpi=dpi)
    ax = fig.add_axes((0, 0, W / (W + right), H / (H + top)))
    if np.ndim(image) == 3:  # colour: the channels scaled together; the bar gives the scale of each
        ax.imshow(np.clip((np.asarray(image) - vmin) / (vmax - vmin), 0, 1), interpolation="nearest")
        art = plt.cm.ScalarMappable(plt.Normalize(vmin, vmax), "gray")
        label = "intensity per channel (DN)" if label == DN_LABEL else label
    else:
        art = ax.imshow(image, cmap=cmap, vmin=vmin, vmax=vmax, interpolation="nearest")
    for e in edges or ():
        ax.plot(e[:, 0], e[:, 1], color="#4fc3f7", lw=0.8, alpha=0.9)
    if view is not None:
        _draw_view_scale(ax, view[0], view[1], W, H)
    ax.set_xlim(-0.5, W - 0.5)
    ax.set_ylim(H - 0.5, -0.5)
    ax.axis("off")
    cax = fig.add_axes(((W + 8) / (W + right), 0.06 * H / (H + top), 12 / (W + right), 0.88 * H / (H + top)))
    bar = fig.colorbar(art, cax=cax)
    bar.set_label("intensity (DN)" if label == DN_LABEL else label, fontsize=8)  # colour: per channel
    bar.ax.tick_params(labelsize=7)
    fig.text(0.01, 1 - 4 / (H + top), caption, va="top", ha="left", fontsize=8, family="monospace")
    return _figure_to_rgb(fig)


def grey_frame(image, full_scale: float) -> np.ndarray:
    """(H, W) image in DN -> the bare grey image: uint8 with pixel = DN (rounded, clipped) for 8-bit
    recordings (full_scale <= 255), else uint16 with pixel = DN."""
    dtype = np.uint8 if full_scale <= 255 else np.uint16
    return np.clip(np.rint(image), 0, np.iinfo(dtype).max).astype(dtype)


def _centre_of_mass(rho) -> tuple[int, int, int]:
    w = np.clip(np.nan_to_num(rho), 0, None)
    if w.sum() <= 0:
        i, j, k = (n // 2 for n in rho.shape)
        return i, j, k
    idx = np.indices(rho.shape).reshape(3, -1)
    i, j, k = (round(float((ix * w.ravel()).sum() / w.sum())) for ix in idx)
    return i, j, k


def slices_figure(rho, volume: Volume, truth=None, title: str = "", velocity=None):
    """Figure: rows (reconstruction[, truth]) x (slices through the reconstruction's centre of mass, maximum
    projections); columns z (top view, x-y), y (front, x-z) and x (side, y-z), axes in metres.
    rho: (Z, Y, X); truth: (Z', Y', X') over the same box, or None. Both rows share each colour scale.
    velocity: (Z, Y, X, 3) m/s (x, y, z) or None: its in-plane components as arrows on the reconstruction's
    slices, where the density is above 5 % of its peak."""
    plt = _plt()
    (x0, y0, z0), (x1, y1, z1) = volume.lo, volume.hi
    kz, ky, kx = _centre_of_mass(rho)
    ax_z, ax_y, ax_x = volume.axis("z"), volume.axis("y"), volume.axis("x")
    fields = [("reconstruction", np.asarray(rho, float))] + (
        [("truth", np.asarray(truth, float))] if truth is not None else []
    )

    def views(a):
        """(slice z, slice y, slice x), (mip z, mip y, mip x) of a (Z, Y, X) array at the same metres."""
        iz, iy, ix = (round(k * (n - 1) / max(m - 1, 1)) for k, n, m in zip((kz, ky, kx), a.shape, rho.shape))
        return (a[iz], a[:, iy], a[:, :, ix]), (a.max(axis=0), a.max(axis=1), a.max(axis=2))

    per = [(name, *views(a)) for name, a in fields]
    vs = max(float(np.nanmax(s)) for _, sl, _ in per for s in sl) or 1.0
    vm = max(float(np.nanmax(m)) for _, _, mp in per for m in mp) or 1.0
    extents = ((x0, x1, y0, y1), (x0, x1, z0, z1), (y0, y1, z0, z1))
    labels = (("x (m)", "y (m)"), ("x (m)", "z (m)"), ("y (m)", "z (m)"))
    where = (f"slice z = {ax_z[kz]:.3f} m", f"slice y = {ax_y[ky]:.3f} m", f"slice x = {ax_x[kx]:.3f} m")
    mips = ("max along z (top)", "max along y (front)", "max along x (side)")
    nrows = 2 * len(per)
    fig, axes = plt.subplots(
        nrows,
        3,
        figsize=(9.5, 3.0 * nrows),
        squeeze=False,
        layout="constrained",
        gridspec_kw={"width_ratios": [x1 - x0, x1 - x0, y1 - y0]},
    )
    for r, (name, sl, mp) in enumerate(per):
        for kind, images, vmax, heads in (("slices", sl, vs, where), ("projections", mp, vm, mips)):
            row = axes[2 * r + (kind == "projections")]
            for view, (ax, im, ext, (xl, yl), head) in enumerate(zip(row, images, extents, labels, heads)):
                art = ax.imshow(
                    im,
                    origin="lower",
                    extent=ext,
                    cmap="inferno",
                    vmin=0,
                    vmax=vmax,
                    interpolation="nearest",
                    aspect="equal",
                )
                if velocity is not None and name == "reconstruction" and kind == "slices":
                    _arrows(ax, velocity, rho, (kz, ky, kx), view, ext)
                ax.set_title(f"{name}: {head}", fontsize=9)
                ax.set_xlabel(xl, fontsize=8)
                ax.set_ylabel(yl, fontsize=8)
                ax.tick_params(labelsize=7)
            fig.colorbar(art, ax=list(row), shrink=0.9).set_label(
                RHO_LABEL if kind == "slices" else "max of rho along the axis", fontsize=8
            )
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def _arrows(ax, velocity, rho, centre, view: int, ext, every: int = 4) -> None:
    """Quiver of the in-plane velocity on slice `view` (0: z, 1: y, 2: x) through `centre` (voxel indices)."""
    v, r = np.asarray(velocity, float), np.asarray(rho, float)
    k = centre[view]
    plane = [slice(None)] * 3
    plane[view] = k
    vp, rp = v[tuple(plane)], r[tuple(plane)]
    comps = {0: (0, 1), 1: (0, 2), 2: (1, 2)}[view]  # (horizontal, vertical) components of the picture
    H, W = rp.shape
    ys, xs = np.mgrid[0:H:every, 0:W:every]
    keep = rp[ys, xs] > 0.05 * max(float(r.max()), 1e-30)
    if not keep.any():
        return
    px = ext[0] + (xs + 0.5) * (ext[1] - ext[0]) / W
    py = ext[2] + (ys + 0.5) * (ext[3] - ext[2]) / H
    u, w = vp[ys, xs, comps[0]], vp[ys, xs, comps[1]]
    ax.quiver(px[keep], py[keep], u[keep], w[keep], color="cyan", angles="xy", width=0.004, alpha=0.8)


def save(fig, out) -> None:
    """Write a matplotlib figure as PNG to a path or a binary file object, and close it."""
    fig.savefig(out, dpi=90, format="png")
    _plt().close(fig)


def png_bytes(fig) -> bytes:
    buf = io.BytesIO()
    save(fig, buf)
    return buf.getvalue()
