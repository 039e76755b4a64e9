"""Plots of the benches' rows (read back from their CSV files): no measuring here."""

from __future__ import annotations

import pathlib

import numpy as np


def recon_plots(rows, solver_rows, out: pathlib.Path) -> list[pathlib.Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    written = []

    def sel(sc, study):
        return [r for r in rows if r["scene"] == sc and r["study"] == study]

    def panels(study, width=5.5, height=4.0):
        """A figure with one panel per scene that has rows of `study`: (fig, [(axis, scene), ...])."""
        have = [sc for sc in scenes if sel(sc, study)] or scenes[:1]
        fig, axes = plt.subplots(1, len(have), figsize=(width * len(have), height), squeeze=False)
        return fig, list(zip(axes[0], have))

    def mse_axes(ax, xlabel, title, legend=8):
        ax.set_xlabel(xlabel)
        ax.set_ylabel("per-pixel MSE (DN$^2$)")
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=legend)

    def save(fig, name):
        path = out / name
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    for study, title in (
        ("table51", "Table 5.1: variance methods (1 resample)"),
        ("table52", "Table 5.2: coherence methods (1 resample)"),
    ):
        fig, pairs = panels(study)
        for ax, sc in pairs:
            r = sel(sc, study)
            x = np.arange(len(r))
            ax.bar(x - 0.2, [v["mse_input"] for v in r], 0.4, label="MSE (input)")
            ax.bar(x + 0.2, [v["mse_all"] for v in r], 0.4, label="MSE (all)")
            ax.set_xticks(x, [v["label"] for v in r], rotation=15, fontsize=8)
            mse_axes(ax, "", f"{sc}: {title}")
        save(fig, f"{study}.png")

    fig, pairs = panels("fig511")
    for ax, sc in pairs:
        r = sel(sc, "fig511")
        steps = [v["resample_steps"] for v in r]
        ax.plot(steps, [v["mse_input"] for v in r], "o-", label="MSE (input)")
        ax.plot(steps, [v["mse_all"] for v in r], "s-", label="MSE (all)")
        mse_axes(ax, "number of resamples", f"{sc}: Figure 5.11, 5 cameras")
    save(fig, "fig511.png")

    fig, pairs = panels("fig512")
    for ax, sc in pairs:
        for method, style in (("blobs", "o-"), ("astra_sart", "s--")):
            r = [v for v in sel(sc, "fig512") if v["method"] == method]
            if r:
                ax.plot([v["cameras"] for v in r], [v["mse_all"] for v in r], style, label=f"{method}: MSE (all)")
                ax.plot(
                    [v["cameras"] for v in r],
                    [v["mse_input"] for v in r],
                    style,
                    alpha=0.5,
                    label=f"{method}: MSE (input)",
                )
        ax.set_yscale("log")
        mse_axes(ax, "number of input cameras", f"{sc}: Figure 5.12", legend=7)
    save(fig, "fig512.png")

    fig, pairs = panels("presets")
    for ax, sc in pairs:
        r = sel(sc, "presets") + sel(sc, "peers")
        x = np.arange(len(r))
        ax.bar(
            x,
            [v["heldout_rel_rmse"] for v in r],
            color=["C0"] * len(sel(sc, "presets")) + ["C1"] * len(sel(sc, "peers")),
        )
        floor = sel(sc, "reference")
        if floor:
            ax.axhline(
                floor[0]["heldout_rel_rmse"],
                color="k",
                lw=0.8,
                ls=":",
                label="truth on this grid" if sc.endswith("-2x") else "truth (noise floor)",
            )
            ax.legend(fontsize=8)
        ax.set_xticks(x, [f"{v['label']}\n{v['seconds']:.1f} s" for v in r], fontsize=7, rotation=30)
        ax.set_ylabel("held-out relative RMSE")
        ax.set_title(f"{sc}: presets vs peers, 5 cameras", fontsize=9)
    save(fig, "peers.png")

    fig, pairs = panels("pareto", 6.5, 5.0)
    for ax, sc in pairs:
        r = sel(sc, "pareto")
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
                    v["label"],
                    (v["seconds"], v["heldout_rel_rmse"]),
                    fontsize=6,
                    xytext=(3, 3),
                    textcoords="offset points",
                )
                last = here
        for v in sel(sc, "peers"):
            ax.scatter([v["seconds"]], [v["heldout_rel_rmse"]], marker="x", c="C1")
            ax.annotate(v["label"], (v["seconds"], v["heldout_rel_rmse"]), fontsize=6, color="C1")
        for v in sel(sc, "presets"):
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
    save(fig, "pareto.png")
    return written


def pipeline_plot(rows, png) -> None:
    """bench.pipeline's rows: timesteps/s per mode, and seconds per timestep as the take grows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scaling = [r for r in rows if r["kind"] == "scaling"]
    growth = [r for r in rows if r["kind"] == "growth"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    a.bar([r["mode"] for r in scaling], [r["rate_per_s"] for r in scaling], color="tab:orange", label="workers up")
    a.bar([r["mode"] for r in scaling], [r["end_to_end_per_s"] for r in scaling], color="tab:blue", label="end to end")
    a.set_ylabel("timesteps per second")
    a.legend()
    b.plot([r["take_framesets"] for r in growth], [r["s_per_timestep"] for r in growth], "o-")
    b.set_xlabel("take length, framesets")
    b.set_ylabel("seconds per timestep (2 workers)")
    b.set_ylim(bottom=0)
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)
