"""Deterministic CT-like test volume for the renderer benchmarks.

numpy only (no bpy, no vtk) so every benchmark peer can load the same data.

    python bench/phantom.py OUT.npy [--n 256] [--seed 0]

The array is uint16, shape (n, n, n), indexed [i, j, k] = [x, y, z].
Rough values: air ~0, skin ~1100, soft tissue ~1040 (+ smooth variation),
organs ~1060, fat ~960, lungs ~250, bone 1800-2500 (marrow ~1250),
contrast-filled vessels ~3000.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _paint(vol: np.ndarray, mask: np.ndarray, value: float) -> None:
    # copyto(where=) avoids the gather/scatter of boolean fancy indexing.
    np.copyto(vol, np.float32(value), where=mask)


def make_phantom(n: int = 256, seed: int = 0) -> np.ndarray:
    """Return an (n, n, n) uint16 phantom; ``seed`` only drives the noise."""
    return _phantom_slab(n, 0, n, np.random.default_rng(seed))


def phantom_slabs(n: int = 256, seed: int = 0, slab: int = 32):
    """Yield (i0, uint16 array [i0:i0+slab, :, :]) of make_phantom(n, seed), in order.

    The same voxels as make_phantom (the formulas are evaluated on the slab's
    x values and the noise is drawn from one generator in the same order), with
    temporaries of one slab: what a 1024^3 phantom needs (make_phantom's
    float32 temporaries would take several times the volume's 2 GiB).
    """
    rng = np.random.default_rng(seed)
    for i0 in range(0, n, slab):
        yield i0, _phantom_slab(n, i0, min(n, i0 + slab), rng)


def save_phantom_npy(path: str, n: int = 256, seed: int = 0, slab: int = 32) -> None:
    """Write make_phantom(n, seed) as a uint16 .npy slab by slab (peak memory: one slab)."""
    out = np.lib.format.open_memmap(path, mode="w+", dtype=np.uint16, shape=(n, n, n))
    for i0, block in phantom_slabs(n, seed, slab):
        out[i0:i0 + block.shape[0]] = block
    out.flush()
    del out


def _phantom_slab(n: int, i0: int, i1: int, rng: np.random.Generator) -> np.ndarray:
    """Voxels [i0:i1, :, :] of the n^3 phantom; draws their noise from rng."""
    # Voxel centres in normalised [-1, 1] coordinates, as broadcastable axes:
    # every full-size temporary is then a single float32/bool array.
    c = ((np.arange(n, dtype=np.float32) + 0.5) / n) * 2.0 - 1.0
    x = c[i0:i1, None, None]
    y = c[None, :, None]
    z = c[None, None, :]
    x2, y2, z2 = x * x, y * y, z * z

    vol = np.zeros((i1 - i0, n, n), dtype=np.float32)

    # Body: ellipsoid, skin shell ~1100 on its outer 7%.
    r2 = x2 / 0.80**2 + y2 / 0.62**2 + z2 / 0.92**2
    _paint(vol, r2 <= 1.0, 1100.0)
    inner = r2 <= 0.93**2
    # Soft tissue with smooth low-frequency variation: the field is separable,
    # so the only full-size work is one broadcast add.
    tissue = (
        1040.0
        + 18.0 * np.cos(1.3 * np.pi * x) * np.cos(1.1 * np.pi * y + 0.3)
        + 12.0 * np.sin(0.9 * np.pi * z + 0.4)
    )
    np.copyto(vol, tissue, where=inner)
    del tissue
    # Subcutaneous fat layer just inside the skin.
    _paint(vol, inner & (r2 > 0.85**2), 960.0)
    del r2, inner

    # Organs and lungs (painted before bone so bone stays on top).
    def ellipsoid(cx, cy, cz, ax, ay, az):
        return ((x - cx) / ax) ** 2 + ((y - cy) / ay) ** 2 + ((z - cz) / az) ** 2 <= 1.0

    _paint(vol, ellipsoid(-0.22, 0.10, -0.15, 0.30, 0.22, 0.16), 1065.0)  # liver
    _paint(vol, ellipsoid(0.25, 0.05, -0.30, 0.10, 0.08, 0.14), 1055.0)  # kidney
    _paint(vol, ellipsoid(-0.28, 0.05, 0.18, 0.20, 0.28, 0.24), 250.0)  # lungs
    _paint(vol, ellipsoid(0.28, 0.05, 0.18, 0.20, 0.28, 0.24), 250.0)

    # Rib cage: an elliptic-cylinder shell cut into rings along z.
    cage = (x2 / 0.62**2 + y2 / 0.48**2)
    cage_shell = (cage >= 0.90**2) & (cage <= 1.0)
    rib_rows = (np.cos(np.float32(9.0 * np.pi) * z) > 0.45) & (z > -0.08) & (z < 0.45)
    _paint(vol, cage_shell & rib_rows, 1900.0)
    del cage, cage_shell, rib_rows

    # Spine: a rod of vertebrae (cortical shell + marrow) separated by discs.
    def rod(cx, cy, radius, z0, z1, cortex, marrow, wall=0.35, zmask=None):
        d2 = (x - cx) ** 2 + (y - cy) ** 2
        span = (z >= z0) & (z <= z1)
        if zmask is not None:
            span = span & zmask
        _paint(vol, (d2 <= radius**2) & span, cortex)
        _paint(vol, (d2 <= (radius * (1.0 - wall)) ** 2) & span, marrow)

    vertebrae = np.sin(np.float32(14.0 * np.pi) * z) > -0.55
    _paint(vol, ((x2 + (y + 0.40) ** 2) <= 0.09**2) & (z > -0.55) & (z < 0.40), 1080.0)
    rod(0.0, -0.40, 0.09, -0.55, 0.40, 2200.0, 1300.0, zmask=vertebrae)
    # Femur-like rods in the lower half.
    rod(-0.33, 0.0, 0.08, -0.75, -0.35, 2400.0, 1250.0)
    rod(0.33, 0.0, 0.08, -0.75, -0.35, 2400.0, 1250.0)

    # Skull-like spherical shell near the top.
    s2 = x2 + y2 + (z - 0.55) ** 2
    _paint(vol, (s2 <= 0.24**2) & (s2 >= 0.205**2), 2500.0)
    _paint(vol, s2 < 0.205**2, 1045.0)  # brain
    del s2

    # Bright contrast vessels: a straight "aorta" and a helix around it.
    _paint(vol, (((x - 0.10) ** 2 + (y + 0.20) ** 2) <= 0.035**2) & (z > -0.70) & (z < 0.35), 3000.0)
    t = np.float32(3.0 * np.pi) * z
    helix = ((x - 0.25 * np.cos(t)) ** 2 + (y - 0.05 - 0.25 * np.sin(t)) ** 2 <= 0.02**2) & (
        np.abs(z + 0.05) < 0.30
    )
    _paint(vol, helix, 3050.0)
    del helix

    # Mild acquisition noise; the seed makes it reproducible.
    noise = rng.standard_normal(vol.shape, dtype=np.float32)
    noise *= np.float32(12.0)
    vol += noise
    del noise

    np.clip(vol, 0.0, 65535.0, out=vol)
    np.rint(vol, out=vol)
    return vol.astype(np.uint16)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", help="output .npy path")
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    vol = make_phantom(args.n, args.seed)
    dt = time.perf_counter() - t0
    np.save(args.out, vol)
    print(f"phantom {vol.shape} {vol.dtype} min={vol.min()} max={vol.max()} in {dt:.2f}s -> {args.out}")


if __name__ == "__main__":
    main()
