"""Plots of the benches' rows (read back from their CSV files): no measuring here."""

from __future__ import annotations

import pathlib

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _mse_axes(ax, xlabel, title, legend=8):
    ax.set_xlabel(xlabel)
    ax.set_ylabel("per-pixel MSE (DN$^2$)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=legend)


def _mse_bars(study: str, title: str):
    """Tables 5.1 / 5.2: MSE (input) and MSE (all) per labelled configuration."""

    def draw(ax, sc, of):
        r = of(study)
        x = np.arange(len(r))
        ax.bar(x - 0.2, [v["mse_input"] for v in r], 0.4, label="MSE (input)")
        ax.bar(x + 0.2, [v["mse_all"] for v in r], 0.4, label="MSE (all)")
        ax.set_xticks(x, [v["label"] for v in r], rotation=15, fontsize=8)
        _mse_axes(ax, "", f"{sc}: {title}")

    return draw


def _fig511(ax, sc, of):
    """Figure 5.11: MSE against the number of resamples."""
    r = of("fig511")
    steps = [v["resample_steps"] for v in r]
    ax.plot(steps, [v["mse_input"] for v in r], "o-", label="MSE (input)")
    ax.plot(steps, [v["mse_all"] for v in r], "s-", label="MSE (all)")
    _mse_axes(ax, "number of resamples", f"{sc}: Figure 5.11, 5 cameras")


def _fig512(ax, sc, of):
    """Figure 5.12: MSE against the number of input cameras, blobs and SART."""
    for method, style in (("blobs", "o-"), ("astra_sart", "s--")):
        r = [v for v in of("fig512") if v["method"] == method]
        if r:
            ax.plot([v["cameras"] for v in r], [v["mse_all"] for v in r], style, label=f"{method}: MSE (all)")
            ax.plot(
                [v["cameras"] for v in r], [v["mse_input"] for v in r], style, alpha=0.5, label=f"{method}: MSE (input)"
            )
    ax.set_yscale("log")
    _mse_axes(ax, "number of input cameras", f"{sc}: Figure 5.12", legend=7)


def _peers(ax, sc, of):
    """Held-out error of the presets and the peers, with the truth's own score as the floor."""
    r = of("presets") + of("peers")
    x = np.arange(len(r))
    ax.bar(x, [v["heldout_rel_rmse"] for v in r], color=["C0"] * len(of("presets")) + ["C1"] * len(of("peers")))
    floor = of("reference")
    if floor:
        label = "truth on this grid" if sc.endswith("-2x") else "truth (noise floor)"
        ax.axhline(floor[0]["heldout_rel_rmse"], color="k", lw=0.8, ls=":", label=label)
        ax.legend(fontsize=8)
    ax.set_xticks(x, [f"{v['label']}\n{v['seconds']:.1f} s" for v in r], fontsize=7, rotation=30)
    ax.set_ylabel("held-out relative RMSE")
    ax.set_title(f"{sc}: presets vs peers, 5 cameras", fontsize=9)


def _pareto(ax, sc, of):
    """Time against held-out error: the sweep, its non-dominated front, the peers and the presets."""
    r = of("pareto")
    t, e = np.array([v["seconds"] for v in r]), np.array([v["heldout_rel_rmse"] for v in r])
    front = np.array([v["pareto"] for v in r], bool)
    ax.scatter(t[~front], e[~front], c="0.6", s=18, label="configuration")
    o = np.argsort(t[front])
    ax.plot(t[front][o], e[front][o], "o-", c="C3", label="non-dominated front")
    last = None
    for v in np.array(r, dtype=object)[front][o]:  # label the front, skipping points crowding the last label
        here = np.log10([v["seconds"], v["heldout_rel_rmse"]])
        if last is None or np.abs((here - last) / [0.25, 0.03]).max() > 1:
            ax.annotate(
                v["label"], (v["seconds"], v["heldout_rel_rmse"]), fontsize=6, xytext=(3, 3), textcoords="offset points"
            )
            last = here
    for v in of("peers"):
        ax.scatter([v["seconds"]], [v["heldout_rel_rmse"]], marker="x", c="C1")
        ax.annotate(v["label"], (v["seconds"], v["heldout_rel_rmse"]), fontsize=6, color="C1")
    for v in of("presets"):
        ax.scatter([v["seconds"]], [v["heldout_rel_rmse"]], marker="*", s=90, c="C2")
        ax.annotate(
            v["label"],
            (v["seconds"], v["heldout_rel_rmse"]),
            fontsize=7,
            color="C2",
            xytext=(3, -9),
            textcoords="offset points",
        )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("reconstruction time (s, this run)")
    ax.set_ylabel("held-out relative RMSE")
    ax.set_title(f"{sc}: time vs held-out error, 5 cameras", fontsize=9)
    ax.legend(fontsize=7)


# (file name, the study whose scenes get a panel each, panel size in inches, the panel's drawer)
RECON_FIGURES = (
    ("table51.png", "table51", (5.5, 4.0), _mse_bars("table51", "Table 5.1: variance methods (1 resample)")),
    ("table52.png", "table52", (5.5, 4.0), _mse_bars("table52", "Table 5.2: coherence methods (1 resample)")),
    ("fig511.png", "fig511", (5.5, 4.0), _fig511),
    ("fig512.png", "fig512", (5.5, 4.0), _fig512),
    ("peers.png", "presets", (5.5, 4.0), _peers),
    ("pareto.png", "pareto", (6.5, 5.0), _pareto),
)


def recon_plots(rows, solver_rows, out: pathlib.Path) -> list[pathlib.Path]:
    """bench.recon's figures (RECON_FIGURES) from its rows, one panel per scene, into `out`; the PNG paths."""
    plt = _pyplot()
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    written = []
    for name, study, (width, height), draw in RECON_FIGURES:
        have = [sc for sc in scenes if any(r["scene"] == sc and r["study"] == study for r in rows)] or scenes[:1]
        fig, axes = plt.subplots(1, len(have), figsize=(width * len(have), height), squeeze=False)
        for ax, sc in zip(axes[0], have):
            draw(ax, sc, lambda st, sc=sc: [r for r in rows if r["scene"] == sc and r["study"] == st])
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        written.append(out / name)
    return written


def preset_front_plot(rows, png, targets: dict) -> None:
    """bench scale --presets: seconds per timestep against held-out error for every candidate, the
    non-dominated front, the presets as stars and their speed targets (preset -> s) as dotted lines."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    from .harness import pareto_front

    pts = [(v["seconds"], v["heldout_rel_rmse"], v["label"]) for v in rows]
    front = [p for p, on in zip(pts, pareto_front([p[0] for p in pts], [p[1] for p in pts])) if on]
    ax.scatter([p[0] for p in pts], [p[1] for p in pts], c="0.6", s=16, label="candidate")
    f = sorted(front)
    ax.plot([p[0] for p in f], [p[1] for p in f], "-", c="C3", lw=1, label="non-dominated front")
    for t, e, label in pts:
        if label.startswith("preset "):
            ax.scatter([t], [e], marker="*", s=110, c="C2", zorder=3)
            ax.annotate(label[7:], (t, e), fontsize=8, color="C2", xytext=(4, 3), textcoords="offset points")
    for k, (name, seconds) in enumerate(targets.items()):
        ax.axvline(seconds, ls=":", c=f"C{k % 10}", lw=1, label=f"{name} target ({seconds:.3g} s)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("seconds per timestep (one thread, caches warm)")
    ax.set_ylabel("held-out relative RMSE (4 cameras)")
    ax.set_title("sim rig plume, 5 cameras at 320x240, 96x64x64: presets on the front", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


def pipeline_plot(rows, png, machine=()) -> None:
    """bench.pipeline's rows: timesteps/s per mode (with `machine`'s rows, bench.ceiling's 2-process speedups,
    as lines), and seconds per timestep as the take grows."""
    plt = _pyplot()

    scaling = [r for r in rows if r["kind"] != "growth"]
    growth = [r for r in rows if r["kind"] == "growth"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    labels = [f"{r['kind']}\n{r['mode']}" for r in scaling]
    a.bar(labels, [r["speedup"] for r in scaling], color="tab:orange", label="steady rate (workers up)")
    a.bar(
        labels,
        [r["speedup"] * r["end_to_end_per_s"] / r["rate_per_s"] for r in scaling],
        color="tab:blue",
        label="end to end (plan and start-up included)",
    )
    for m, style in zip(machine, ("--", ":", "-.")):
        a.axhline(m["median_speedup"], color="gray", ls=style, lw=1, label=f"machine: {m['kernel']}, 2 processes")
    a.set_ylabel("timesteps per second / one local worker's")
    a.tick_params(axis="x", labelsize=7)
    a.legend(fontsize=8)
    b.plot([r["take_framesets"] for r in growth], [r["s_per_timestep"] for r in growth], "o-")
    b.set_xlabel("take length, framesets")
    b.set_ylabel("seconds per timestep (2 workers)")
    b.set_ylim(bottom=0)
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)
