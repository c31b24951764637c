"""Generate the irregular catalog objects' meshes: UO1 (decorative apple), UO2 (orange).

Run once from anywhere (``python handctl/data/meshes/make_meshes.py``); the OBJ files are
committed, so handctl never runs this at import time. Output is deterministic.

Each mesh is a star-shaped surface r(theta, phi) around the origin sampled on a latitude /
longitude grid with one vertex at each pole: closed and watertight by construction (every
edge is shared by exactly two triangles), triangles wound counter-clockwise seen from
outside. It is then moved and scaled per axis so that its bounding box is centred at the
origin and measures exactly the catalog's D_o x D_o x L_o (metres, z up).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
CATALOG = HERE.parent / "objects.csv"
INCH_M = 0.0254

N_LAT = 34  # rings from pole to pole (incl. poles: N_LAT + 1 latitudes)
N_LON = 60  # vertices per ring; 2 * N_LON * (N_LAT - 1) triangles (3960)


def grid() -> tuple[np.ndarray, np.ndarray]:
    """Polar angle theta (0 at +z) and azimuth phi of every vertex: N pole, rings, S pole."""
    theta = [0.0]
    phi = [0.0]
    for i in range(1, N_LAT):
        for j in range(N_LON):
            theta.append(np.pi * i / N_LAT)
            phi.append(2.0 * np.pi * j / N_LON)
    theta.append(np.pi)
    phi.append(0.0)
    return np.array(theta), np.array(phi)


def faces() -> np.ndarray:
    """Triangles (0-based) over :func:`grid`, counter-clockwise seen from outside."""
    north, south = 0, 1 + (N_LAT - 1) * N_LON

    def ring(i: int, j: int) -> int:  # i = 0 .. N_LAT - 2
        return 1 + i * N_LON + j % N_LON

    tris = []
    for j in range(N_LON):
        tris.append((north, ring(0, j), ring(0, j + 1)))
    for i in range(N_LAT - 2):
        for j in range(N_LON):
            a, b = ring(i, j), ring(i, j + 1)
            c, d = ring(i + 1, j), ring(i + 1, j + 1)
            tris.append((a, c, d))
            tris.append((a, d, b))
    for j in range(N_LON):
        tris.append((south, ring(N_LAT - 2, j + 1), ring(N_LAT - 2, j)))
    return np.array(tris, dtype=int)


def apple_radius(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """An apple: broad shoulders, narrower base with five lobes, stem and calyx dimples."""
    u = np.cos(theta)  # +1 at the stem, -1 at the calyx
    s = np.sin(theta)
    r = 1.0 + 0.10 * u - 0.07 * u**2  # widest above the middle, tapering to the base
    lobe_weight = s**2 * (1.0 - u) / 2.0  # the five calyx lobes fade towards the shoulders
    r *= 1.0 + 0.06 * np.cos(5.0 * phi) * lobe_weight
    r *= 1.0 + 0.02 * s * np.cos(phi - 0.7)  # no apple is symmetric
    r *= 1.0 - 0.30 * np.exp(-((theta / 0.42) ** 2))  # stem cavity
    r *= 1.0 - 0.16 * np.exp(-(((np.pi - theta) / 0.36) ** 2))  # calyx basin
    return r


def orange_radius(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """An orange: a bumpy peel (random smooth pits and bumps) with a navel and a stem scar."""
    rng = np.random.default_rng(2018)
    n = 160
    centres = rng.normal(size=(n, 3))
    centres /= np.linalg.norm(centres, axis=1, keepdims=True)
    amps = rng.uniform(-1.0, 1.0, size=n)
    p = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1)
    angle = np.arccos(np.clip(p @ centres.T, -1.0, 1.0))
    bumps = (np.exp(-((angle / 0.16) ** 2)) * amps).sum(axis=1)
    r = 1.0 + 0.012 * bumps / np.abs(bumps).max()
    r *= 1.0 - 0.05 * np.exp(-((theta / 0.22) ** 2))  # stem scar
    r *= 1.0 - 0.07 * np.exp(-(((np.pi - theta) / 0.25) ** 2))  # navel
    return r


def build(radius, diameter_m: float, length_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (m) and faces of the surface, fitted to a D x D x L box centred at 0."""
    theta, phi = grid()
    r = radius(theta, phi)
    assert (r > 0).all(), "radius must stay positive for a star-shaped surface"
    v = np.stack(
        [r * np.sin(theta) * np.cos(phi), r * np.sin(theta) * np.sin(phi), r * np.cos(theta)], 1
    )
    lo, hi = v.min(axis=0), v.max(axis=0)
    target = np.array([diameter_m, diameter_m, length_m])
    v = (v - (lo + hi) / 2.0) * (target / (hi - lo))
    f = faces()
    assert signed_volume(v, f) > 0, "faces must wind outwards"
    return v, f


def signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    """Volume enclosed (m^3); positive when normals point outwards."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def write_obj(path: Path, v: np.ndarray, f: np.ndarray, header: str) -> None:
    lines = [f"# {line}" for line in header.splitlines()]
    lines += [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in v]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    rows = [
        r
        for r in csv.DictReader(
            line for line in CATALOG.read_text().splitlines() if not line.startswith("#")
        )
    ]
    dims = {
        r["id"]: (float(r["diameter_in"]), float(r["length_in"]), r["description"]) for r in rows
    }
    for oid, radius in (("UO1", apple_radius), ("UO2", orange_radius)):
        d_in, l_in, desc = dims[oid]
        v, f = build(radius, d_in * INCH_M, l_in * INCH_M)
        header = (
            f"{oid}: {desc}. Generated by make_meshes.py; do not edit.\n"
            f"Metres, z up, bounding box centred at the origin: "
            f"{d_in} x {d_in} x {l_in} in (D_o x D_o x L_o).\n"
            f"{len(v)} vertices, {len(f)} triangles, closed, outward normals."
        )
        write_obj(HERE / f"{oid}.obj", v, f, header)
        print(f"{oid}: {len(v)} vertices, {len(f)} triangles, volume {signed_volume(v, f):.3e} m^3")


if __name__ == "__main__":
    main()
