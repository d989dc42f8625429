"""gmsh meshes of the continuum reference: one unit cell of the lattice as a solid.

The cell is the common frame of geometry.cell_nodes (s around, z along): every strut is a
rectangle of in-surface width b about its centre line, every node a disc of diameter b (the
joint: the smallest solid that closes the struts' square ends; a stated choice), clipped
to the cell's box [0, w] x [0, l] (so the cell owns half of each wall and of each bar end,
as a periodic cell must) and extruded through the radial thickness t. The mesh is linear
tetrahedra (gmsh, OpenCASCADE kernel); the solver adds the P2 mid-side nodes itself.
"""

from __future__ import annotations

import math

import numpy as np

from simulator.geometry import CELL_BEAMS, cell_nodes


def cell_struts(kind: str, w: float, l: float, g: float) -> tuple[dict, list[tuple[str, str]]]:
    """Node coordinates and strut list of one cell, walls on both box edges included."""
    nodes = cell_nodes(kind, w, l, g)
    struts = list(CELL_BEAMS) + [("c1", "c4"), ("c2", "c3")]
    return nodes, struts


def _gmsh():
    import gmsh  # imported here: only the continuum study needs it

    if not gmsh.isInitialized():
        gmsh.initialize(["-noenv"])
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.option.setNumber("General.NumThreads", 1)
    return gmsh


def cell_mesh(
    kind: str, w: float, l: float, g: float, b: float, t: float, h: float
) -> tuple[np.ndarray, np.ndarray]:
    """Tetrahedra of one cell's solid: points (3, N) in (s, z, r) mm, cells (4, ne).

    r runs from 0 to t through the thickness; h is the target element size in mm."""
    gmsh = _gmsh()
    gmsh.clear()
    gmsh.model.add(f"cell_{kind}")
    occ = gmsh.model.occ
    nodes, struts = cell_struts(kind, w, l, g)
    tags = []
    for a, c in struts:
        (x1, y1), (x2, y2) = nodes[a], nodes[c]
        L = math.hypot(x2 - x1, y2 - y1)
        ang = math.atan2(y2 - y1, x2 - x1)
        rect = occ.addRectangle(0.0, -b / 2, 0.0, L, b)
        occ.rotate([(2, rect)], 0, 0, 0, 0, 0, 1, ang)
        occ.translate([(2, rect)], x1, y1, 0)
        tags.append((2, rect))
    for x, y in nodes.values():
        tags.append((2, occ.addDisk(x, y, 0.0, b / 2, b / 2)))
    fused, _ = occ.fuse(tags[:1], tags[1:])
    box = occ.addRectangle(0.0, 0.0, 0.0, w, l)
    solid2d, _ = occ.intersect(fused, [(2, box)])
    occ.extrude(solid2d, 0, 0, t)
    occ.synchronize()
    return _tets(gmsh, h)


def _tets(gmsh, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Mesh the current model with linear tetrahedra of size about h: (3, N), (4, ne)."""
    gmsh.option.setNumber("Mesh.MeshSizeMax", h)
    gmsh.option.setNumber("Mesh.MeshSizeMin", h / 3)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
    gmsh.option.setNumber("Mesh.Algorithm3D", 1)  # Delaunay: robust, deterministic
    gmsh.model.mesh.generate(3)
    tag, xyz, _ = gmsh.model.mesh.getNodes()
    types, _, conn = gmsh.model.mesh.getElements(3)
    tets = conn[list(types).index(4)].reshape(-1, 4)
    index = np.zeros(int(tag.max()) + 1, np.int64)
    index[tag.astype(np.int64)] = np.arange(len(tag))
    pts = xyz.reshape(-1, 3).T.copy()
    cells = index[tets.astype(np.int64)].T.copy()
    used = np.unique(cells)  # drop gmsh's geometry-only points
    remap = -np.ones(pts.shape[1], np.int64)
    remap[used] = np.arange(len(used))
    return pts[:, used], remap[cells]


def box_mesh(w: float, l: float, t: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Tetrahedra of a plain box [0, w] x [0, l] x [0, t] (the solid the cell's box would
    be if it were full: a check whose effective properties are the material's own)."""
    gmsh = _gmsh()
    gmsh.clear()
    gmsh.model.add("box")
    gmsh.model.occ.addBox(0.0, 0.0, 0.0, w, l, t)
    gmsh.model.occ.synchronize()
    return _tets(gmsh, h)


def _tets_groups(gmsh, h: float, groups: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mesh the current model; tetrahedra tagged by group: {name: [volume tags]} in order.

    Returns points (3, N), tets (4, ne), group index (ne,) of each tet."""
    gmsh.option.setNumber("Mesh.MeshSizeMax", h)
    gmsh.option.setNumber("Mesh.MeshSizeMin", h / 3)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
    gmsh.option.setNumber("Mesh.Algorithm3D", 1)
    gmsh.model.mesh.generate(3)
    tag, xyz, _ = gmsh.model.mesh.getNodes()
    index = np.zeros(int(tag.max()) + 1, np.int64)
    index[tag.astype(np.int64)] = np.arange(len(tag))
    tets, gid = [], []
    for gi, vols in enumerate(groups.values()):
        for v in vols:
            types, _, conn = gmsh.model.mesh.getElements(3, v)
            for ty, cn in zip(types, conn):
                if ty == 4:
                    tt = index[cn.astype(np.int64)].reshape(-1, 4)
                    tets.append(tt)
                    gid.append(np.full(len(tt), gi))
    tets = np.vstack(tets).T
    pts = xyz.reshape(-1, 3).T.copy()
    used = np.unique(tets)
    remap = -np.ones(pts.shape[1], np.int64)
    remap[used] = np.arange(len(used))
    return pts[:, used], remap[tets], np.concatenate(gid)
