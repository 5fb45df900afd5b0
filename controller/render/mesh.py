"""Triangle-mesh primitives for the procedural pigeon, built once at start-up.

Every primitive is built in the local frame of one *bone* (a rigid transform
the renderer updates per frame) and returns a :class:`Mesh`: flat per-vertex
arrays plus a triangle index array. Colours come from a callable evaluated on
the local vertex positions, so feather patterns (wing bars, tail band) are
painted procedurally. Lengths are millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

#: colour function: local positions (N, 3) mm, unit normals (N, 3) -> RGB (N, 3) in [0, 1]
ColourFn = Callable[[np.ndarray, np.ndarray], np.ndarray]

# Material ids read by the fragment shader (specular strength, iridescence).
MATTE, IRIDESCENT, GLOSSY, SKIN = 0.0, 1.0, 2.0, 3.0


@dataclass
class Mesh:
    """An indexed triangle mesh.

    Attributes
    ----------
    positions_mm : ndarray of shape (N, 3)
        Vertex positions in the bone's local frame.
    normals : ndarray of shape (N, 3)
        Unit vertex normals, local frame.
    colours : ndarray of shape (N, 3)
        Linear RGB in [0, 1].
    material : ndarray of shape (N,)
        Material id per vertex (``MATTE``, ``IRIDESCENT``, ``GLOSSY``, ``SKIN``).
    bone : ndarray of shape (N,)
        Bone index per vertex.
    triangles : ndarray of shape (M, 3) int
        Vertex indices of each triangle.
    """

    positions_mm: np.ndarray
    normals: np.ndarray
    colours: np.ndarray
    material: np.ndarray
    bone: np.ndarray
    triangles: np.ndarray

    def interleaved(self) -> np.ndarray:
        """Return (N, 11) float32 rows: position 3, normal 3, colour 3, material, bone."""
        return np.column_stack(
            [self.positions_mm, self.normals, self.colours, self.material, self.bone]
        ).astype(np.float32)


def solid(rgb: Sequence[float]) -> ColourFn:
    """Return a colour function painting every vertex ``rgb``."""
    colour = np.asarray(rgb, dtype=float)
    return lambda p, n: np.broadcast_to(colour, p.shape).copy()


def orient_outwards(mesh: Mesh) -> Mesh:
    """Reorder triangle vertices so each winds counter-clockwise seen from outside.

    "Outside" is where the vertex normals point; consistent winding lets the
    renderer cull back faces (half the fragments of a closed surface).
    """
    p, t = mesh.positions_mm, mesh.triangles
    face = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    inward = np.einsum("ij,ij->i", face, mesh.normals[t].sum(axis=1)) < 0
    fixed = t.copy()
    fixed[inward] = t[inward][:, [0, 2, 1]]
    return Mesh(mesh.positions_mm, mesh.normals, mesh.colours, mesh.material, mesh.bone, fixed)


def merge(meshes: Sequence[Mesh]) -> Mesh:
    """Concatenate meshes into one (triangle indices are offset)."""
    offsets = np.cumsum([0] + [len(m.positions_mm) for m in meshes[:-1]])
    return Mesh(
        positions_mm=np.concatenate([m.positions_mm for m in meshes]),
        normals=np.concatenate([m.normals for m in meshes]),
        colours=np.concatenate([m.colours for m in meshes]),
        material=np.concatenate([m.material for m in meshes]),
        bone=np.concatenate([m.bone for m in meshes]),
        triangles=np.concatenate([m.triangles + o for m, o in zip(meshes, offsets)]),
    )


#: an :func:`ellipsoid` mesh of at least 8 rings × 12 around holds its solid shrunk by this
#: factor (its faces are at least cos(half ring step) · cos(half sector) ≈ 0.947 out)
INNER_SCALE = 0.93


@dataclass(frozen=True)
class Ellipsoid:
    """The solid an :func:`ellipsoid` mesh approximates, in its bone's frame (mm)."""

    centre_mm: tuple
    radii_mm: tuple
    rotation: np.ndarray | None = None

    def contains(self, points_mm: np.ndarray, scale: float = INNER_SCALE) -> np.ndarray:
        """(N,) bool: which points (N, 3) lie inside the solid shrunk by ``scale``."""
        R = np.eye(3) if self.rotation is None else np.asarray(self.rotation, dtype=float)
        local = (np.asarray(points_mm, float) - np.asarray(self.centre_mm, float)) @ R
        return np.sum((local / np.asarray(self.radii_mm, float)) ** 2, axis=1) < scale ** 2


def drop_hidden(parts: Sequence[tuple[Mesh, Ellipsoid | None]],
                scale: float = INNER_SCALE) -> list[Mesh]:
    """The part meshes without the triangles that lie wholly inside another part's solid.

    ``parts`` are (mesh, solid or None) pairs on one rigid bone. A triangle
    whose three vertices are inside a (shrunk, convex) solid lies inside the
    closed tessellated surface of that solid, so no viewpoint outside the
    parts sees it: every ray to it first crosses the union's surface, and the
    triangles on that surface are all kept (none lies inside another solid).
    The picture is the same; the renderer skips the hidden triangles' work.
    """
    bones = {float(b) for mesh, _ in parts for b in np.unique(mesh.bone)}
    if len(bones) > 1:
        raise ValueError(f"drop_hidden needs parts on one rigid bone, got bones {sorted(bones)}")
    kept = []
    for k, (mesh, _) in enumerate(parts):
        hidden = np.zeros(len(mesh.triangles), bool)
        for j, (_, solid) in enumerate(parts):
            if solid is not None and j != k:
                hidden |= solid.contains(mesh.positions_mm, scale)[mesh.triangles].all(axis=1)
        kept.append(Mesh(mesh.positions_mm, mesh.normals, mesh.colours, mesh.material, mesh.bone,
                         mesh.triangles[~hidden]))
    return kept


def drop_unused_vertices(mesh: Mesh) -> Mesh:
    """The mesh without the vertices no triangle uses (indices renumbered, order kept)."""
    used = np.zeros(len(mesh.positions_mm), bool)
    used[mesh.triangles.ravel()] = True
    renumber = np.cumsum(used) - 1
    return Mesh(mesh.positions_mm[used], mesh.normals[used], mesh.colours[used],
                mesh.material[used], mesh.bone[used], renumber[mesh.triangles].astype(np.int32))


def rot_x(deg: float) -> np.ndarray:
    """(3, 3) rotation about x by ``deg`` degrees (right-handed)."""
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(deg: float) -> np.ndarray:
    """(3, 3) rotation about y by ``deg`` degrees; negative tips +x upwards."""
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def rot_z(deg: float) -> np.ndarray:
    """(3, 3) rotation about z by ``deg`` degrees (x turns towards y)."""
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _grid_triangles(rows: int, cols: int, wrap: bool) -> np.ndarray:
    """Triangles of a (rows, cols) vertex grid; ``wrap`` closes each row.

    Returns
    -------
    ndarray of shape (M, 3) int
    """
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols if wrap else cols - 1), indexing="ij")
    a = r * cols + c
    b = r * cols + (c + 1) % cols
    d = a + cols
    e = b + cols
    quads = np.stack([a, b, e, d], axis=-1).reshape(-1, 4)
    return np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]).astype(np.int32)


def _finish(local_p: np.ndarray, local_n: np.ndarray, tris: np.ndarray, centre, rotation,
            colour: ColourFn, material: float, bone: int) -> Mesh:
    """Place a unit-frame primitive: rotate, translate, paint (colour sees bone-local coords)."""
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
    p = local_p @ R.T + np.asarray(centre, dtype=float)
    n = local_n @ R.T
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    count = len(p)
    return Mesh(p, n, np.clip(colour(p, n), 0.0, 1.0), np.full(count, material),
                np.full(count, float(bone)), tris)


def ellipsoid(centre, radii_mm, colour: ColourFn, *, bone: int, rotation=None,
              material: float = MATTE, n_lat: int = 14, n_lon: int = 24,
              theta: np.ndarray | None = None) -> Mesh:
    """A closed ellipsoid (UV sphere scaled by ``radii_mm`` (3,), then rotated, then moved).

    The rings lie at polar angles ``theta`` (R,) rad, from the +x pole (0) to
    the -x pole (π); by default ``n_lat + 1`` evenly spaced ones.
    """
    if theta is None:
        theta = np.linspace(0.0, np.pi, n_lat + 1)
    phi = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    t, f = np.meshgrid(theta, phi, indexing="ij")
    unit = np.stack([np.cos(t), np.sin(t) * np.cos(f), np.sin(t) * np.sin(f)], -1).reshape(-1, 3)
    radii = np.asarray(radii_mm, dtype=float)
    normal = unit / radii
    return _finish(unit * radii, normal, _grid_triangles(len(theta), n_lon, True), centre,
                   rotation, colour, material, bone)


def pattern_rings(centre, radii_mm, colour: ColourFn, *, rotation=None, n_lat: int = 64,
                  n_lon: int = 32, shape_step: int = 4) -> np.ndarray:
    """Ring angles (R,) rad for a patterned ellipsoid: a subset of ``n_lat + 1`` even rings.

    Kept are every ``shape_step``-th ring (the shape) and both rings on each
    side of every place where the painted colour changes. Between two kept
    rings the colour is then constant, so the ellipsoid built on these rings
    shows exactly the fine one's pattern (same rings, same colours at the
    edges) with far fewer triangles.
    """
    fine = ellipsoid(centre, radii_mm, colour, bone=0, rotation=rotation, n_lat=n_lat,
                     n_lon=n_lon)
    ring_rgb = fine.colours.reshape(n_lat + 1, n_lon, 3)
    changes = np.any(ring_rgb[1:] != ring_rgb[:-1], axis=(1, 2))     # (n_lat,) ring i vs i + 1
    keep = np.zeros(n_lat + 1, bool)
    keep[::shape_step] = True
    keep[[0, -1]] = True
    keep[:-1] |= changes
    keep[1:] |= changes
    return np.linspace(0.0, np.pi, n_lat + 1)[keep]


def tube(length_mm: float, radii_mm: Sequence[float], colour: ColourFn, *, bone: int,
         start=(0.0, 0.0, 0.0), rotation=None, material: float = MATTE, n_around: int = 12,
         flatten: float = 1.0) -> Mesh:
    """A tapered tube along local +x from ``start``, capped with a point at each end.

    ``radii_mm`` (K,) are the radii at K evenly spaced stations from 0 to
    ``length_mm``; ``flatten`` scales the z radius (1 = round).
    """
    radii = np.asarray(radii_mm, dtype=float)
    xs = np.linspace(0.0, length_mm, len(radii))
    phi = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    x, f = np.meshgrid(xs, phi, indexing="ij")
    r = np.repeat(radii[:, None], n_around, axis=1)
    ring = np.stack([x, r * np.cos(f), flatten * r * np.sin(f)], -1).reshape(-1, 3)
    slope = -np.gradient(radii, xs) if len(radii) > 1 else np.zeros(1)
    n = np.stack([np.repeat(slope[:, None], n_around, 1), np.cos(f), np.sin(f) / flatten], -1)
    tris = _grid_triangles(len(radii), n_around, True)
    ends = np.array([[0.0, 0, 0], [length_mm, 0, 0]])
    base = len(ring)
    last = base - n_around
    cap = [[base, (i + 1) % n_around, i] for i in range(n_around)]
    cap += [[base + 1, last + i, last + (i + 1) % n_around] for i in range(n_around)]
    p = np.concatenate([ring, ends])
    nn = np.concatenate([n.reshape(-1, 3), [[-1.0, 0, 0], [1.0, 0, 0]]])
    return _finish(p, nn, np.concatenate([tris, np.array(cap, np.int32)]), start, rotation,
                   colour, material, bone)


def ring_chain(ring_radii_mm: Sequence[float], colour: ColourFn, *, first_bone: int,
               material: float = MATTE, n_around: int = 16) -> Mesh:
    """A skinned tube: ring ``i`` lies in the y-z plane of bone ``first_bone + i``.

    Each ring's bone is placed per frame along a curve (the neck), so the tube
    bends and stretches with it. Colours see (ring index, y, z) as positions.
    """
    radii = np.asarray(ring_radii_mm, dtype=float)
    phi = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    i, f = np.meshgrid(np.arange(len(radii)), phi, indexing="ij")
    r = radii[i]
    p = np.stack([np.zeros_like(r), r * np.cos(f), r * np.sin(f)], -1).reshape(-1, 3)
    n = np.stack([np.zeros_like(r), np.cos(f), np.sin(f)], -1).reshape(-1, 3)
    painted = colour(np.column_stack([i.ravel().astype(float), p[:, 1], p[:, 2]]), n)
    bones = (first_bone + i.ravel()).astype(float)
    return Mesh(p, n, np.clip(painted, 0, 1), np.full(len(p), material), bones,
                _grid_triangles(len(radii), n_around, True))
