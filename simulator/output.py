"""Deformed meshes as VTU (ParaView, via meshio) and a PNG rendering (matplotlib)."""

from __future__ import annotations

import pathlib

import numpy as np


def write_vtu(result, directory: str | pathlib.Path) -> list[pathlib.Path]:
    """One VTU per converged point: tube triangles and beam lines, displacement field."""
    import meshio

    out = pathlib.Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    m = result.model
    paths = []
    for i, (pt, x) in enumerate(zip(result.points, result.positions)):
        mesh = meshio.Mesh(
            points=x,
            cells=[("triangle", m.tris), ("line", m.beams)],
            point_data={"displacement_mm": x - m.X},
            cell_data={
                "part": [np.zeros(len(m.tris), np.int32), np.ones(len(m.beams), np.int32)],
                "cell_is_npr": [
                    np.zeros(len(m.tris), np.int32),
                    (m.beam_kind == "N").astype(np.int32),
                ],
            },
        )
        p = out / f"point{i:02d}_{pt.pressure_kPa:g}kPa.vtu"
        mesh.write(p)
        paths.append(p)
    return paths


def render_png(result, path: str | pathlib.Path, indices: list[int] | None = None) -> pathlib.Path:
    """Side view (y-z plane, the bending plane) of the lattice at the chosen points."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    m = result.model
    if indices is None:
        indices = list(range(len(result.points)))
    fig, ax = plt.subplots(figsize=(6, 6), dpi=110)
    cmap = plt.get_cmap("viridis")
    for c, i in enumerate(indices):
        x = result.positions[i]
        seg = x[m.beams][:, :, [1, 2]]
        col = cmap(c / max(1, len(indices) - 1))
        lw = 0.4 if i != indices[-1] else 0.7
        ax.add_collection(LineCollection(seg, colors=[col], linewidths=lw, alpha=0.8))
        cl = result.centerline_mm(i)
        ax.plot(
            cl[:, 1],
            cl[:, 2],
            "-",
            color=col,
            lw=1.5,
            label=f"{result.points[i].pressure_kPa:g} kPa: {result.points[i].angle_deg:.1f} deg",
        )
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("y (mm)  (PPR side is -y)")
    ax.set_ylabel("z (mm)")
    d = result.design
    ax.set_title(
        f"n = {d.n}, E = {d.E_MPa:g} MPa, layout {d.layout if isinstance(d.layout, str) else 'map'}"
    )
    ax.legend(fontsize=7, loc="upper right")
    if not result.converged:
        ax.text(
            0.02,
            0.02,
            f"not converged: {result.reason}"[:110],
            transform=ax.transAxes,
            fontsize=6,
            color="red",
        )
    p = pathlib.Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p)
    plt.close(fig)
    return p
