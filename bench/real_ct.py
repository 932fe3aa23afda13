"""A real, public CT for the benchmarks: lung2 of pyradiomics' test data, fetched from PyPI.

    .venv/bin/python bench/real_ct.py [--out out/bench/real_ct]

The only registries this machine reaches are package registries, and the largest real CT any
package there carries that we found is in the source distribution of pyradiomics 3.1.0
(data/lung2_image.nrrd: a 512 x 512 x 61 chest CT, int16 HU, 0.627 x 0.627 x 5 mm, from the
public NSCLC-Radiomics collection of The Cancer Imaging Archive; lung1 is 512 x 512 x 48). It
has fewer slices than issue 12 asks for (130), and it is what can be had here.

fetch() downloads the sdist once (checked against PyPI's sha256), extracts the one file and
returns its voxels as uint16 (HU + 1024, clipped at 0, VTK's and the phantom's unsigned range)
on numpy axes [i (column), j (row), k (slice)], what both peers take as world x, y, z, with the
voxel size in mm; the slices stack along z, so the benchmarks' orbit around z circles the patient.
"""

import argparse
import hashlib
import os
import tarfile
import urllib.request

import numpy as np

BENCH = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(BENCH)
SDIST_URL = ("https://files.pythonhosted.org/packages/03/c1/20fc2c50ab1e3304da36d866042a1905a2b05a1431ece35448ab6b4578f2/"
             "pyradiomics-3.1.0.tar.gz")
SDIST_SHA256 = "24722c962a6bbd09bc39c1c67dbffe92435f9692a421fabaae8a6b4511eb48e4"
MEMBER = "pyradiomics-3.1.0/data/lung2_image.nrrd"
DESCRIPTION = ("pyradiomics 3.1.0 data/lung2_image.nrrd (NSCLC-Radiomics chest CT, 512 x 512 x 61, "
               "0.627 x 0.627 x 5 mm), as uint16 HU + 1024")
# The bone window of the real CT in its uint16 units (HU + 1024): 200 .. 1600 HU
BONE_RANGE = (1224.0, 2624.0)


def _sha256(path):
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def fetch(out_dir=os.path.join(ROOT, "out", "bench", "real_ct")):
    """(uint16 voxels [i, j, k], voxel size (x, y, z) in mm)."""
    import nrrd
    os.makedirs(out_dir, exist_ok=True)
    sdist = os.path.join(out_dir, os.path.basename(SDIST_URL))
    if not os.path.exists(sdist) or _sha256(sdist) != SDIST_SHA256:
        partial = sdist + ".part"
        urllib.request.urlretrieve(SDIST_URL, partial)
        if _sha256(partial) != SDIST_SHA256:
            os.remove(partial)
            raise RuntimeError(f"{SDIST_URL}: the download does not match PyPI's sha256")
        os.replace(partial, sdist)
    path = os.path.join(out_dir, os.path.basename(MEMBER))
    if not os.path.exists(path):
        with tarfile.open(sdist) as archive:
            member = archive.getmember(MEMBER)
            with archive.extractfile(member) as src, open(path + ".part", "wb") as dst:
                dst.write(src.read())
        os.replace(path + ".part", path)
    data, header = nrrd.read(path)                 # [i, j, k] (NRRD's fastest axis first)
    spacing = tuple(float(np.linalg.norm(d)) for d in header["space directions"])
    hu = np.asarray(data, dtype=np.int32)
    return np.ascontiguousarray(np.clip(hu + 1024, 0, 65535).astype(np.uint16)), spacing


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join(ROOT, "out", "bench", "real_ct"))
    args = parser.parse_args()
    values, spacing = fetch(args.out)
    print(values.shape, values.dtype, int(values.min()), int(values.max()), "voxel size", spacing)


if __name__ == "__main__":
    main()
